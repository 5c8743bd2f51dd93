"""Run by test_ddp.py: ``python ddp_worker.py DATA OUT CACHE``. Trains for a few steps with DDP on two CPU
processes (gloo); Lightning re-runs this script for the second process. Each process writes what it holds."""

from __future__ import annotations

import sys
from pathlib import Path

import lightning as L
import numpy as np
import torch

from tridentnet.metrics import TrajectoryMetrics
from tridentnet.models import ModelConfig
from tridentnet.training.config import OptimConfig, TrainConfig
from tridentnet.training.train import train


class DumpState(L.Callback):
    def __init__(self, out: Path) -> None:
        self.out = out

    def on_train_end(self, trainer: L.Trainer, module: L.LightningModule) -> None:
        rank = trainer.global_rank
        # metrics over rank-specific data must reduce to the metric of all data
        g = torch.Generator().manual_seed(100 + rank)
        pred, gt = torch.randn(7 + rank, 10, 2, generator=g) * 4, torch.randn(7 + rank, 10, 2, generator=g) * 4
        semantic = torch.randint(0, 6, (7 + rank, 50, 50), generator=g, dtype=torch.uint8)
        metric = TrajectoryMetrics(0.2)
        metric.update(pred, gt, semantic)
        torch.save({
            "rank": rank,
            "world_size": trainer.world_size,
            "params": torch.cat([p.detach().flatten() for p in module.parameters()]),
            "logged": {k: float(v) for k, v in trainer.callback_metrics.items()},
            "synced": metric.compute(),
            "local": (pred, gt, semantic),
        }, self.out / f"rank{rank}.pt")


def main() -> None:
    data, out, cache = (Path(a) for a in sys.argv[1:4])
    out.mkdir(parents=True, exist_ok=True)
    config = TrainConfig(epochs=1, batch_size=8, accelerator="cpu", devices="2", strategy="ddp",
                         limit_train_batches=3, checkpoint_every=1, seed=7)
    train(data, out, ModelConfig(), OptimConfig(), config, cache_dir=cache, extra_callbacks=[DumpState(out)])


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
