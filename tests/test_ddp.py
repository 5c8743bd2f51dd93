"""DDP on two CPU processes (gloo): identical weights after training, metrics reduced across processes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any, cast

import pytest
import torch
from torch.utils.data import DataLoader

from tridentnet.data.config import LoaderConfig
from tridentnet.data.dataset import TrajectoryDataset, collate_batch, open_split, split_validation
from tridentnet.metrics import TrajectoryMetrics
from tridentnet.training.module import load_checkpoint


@pytest.fixture(scope="module")
def ddp_run(fixture_dataset: Path, shared_cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ddp")
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [sys.executable, str(Path(__file__).with_name("ddp_worker.py")), str(fixture_dataset), str(out),
         str(shared_cache)],
        capture_output=True, text=True, timeout=400, env=env,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    return out


def test_both_processes_hold_identical_weights(ddp_run: Path) -> None:
    states = [torch.load(ddp_run / f"rank{r}.pt", weights_only=False) for r in (0, 1)]
    assert [s["world_size"] for s in states] == [2, 2]
    torch.testing.assert_close(states[0]["params"], states[1]["params"], rtol=0, atol=0)
    module = load_checkpoint(ddp_run / "checkpoints" / "last.ckpt")
    saved = torch.cat([p.detach().flatten() for p in module.net.parameters()])  # what the checkpoint holds
    torch.testing.assert_close(saved, states[0]["params"], rtol=0, atol=0)


def test_metrics_reduce_across_processes(ddp_run: Path) -> None:
    states = [torch.load(ddp_run / f"rank{r}.pt", weights_only=False) for r in (0, 1)]
    pred, gt, semantic = (torch.cat([s["local"][i] for s in states]) for i in range(3))
    whole = TrajectoryMetrics(0.2)
    whole.update(pred, gt, semantic)
    want = whole.compute()
    for state in states:
        for key, value in want.items():
            assert abs(state["synced"][key] - value) < 1e-9, key


def test_validation_metrics_cover_the_whole_val_set(ddp_run: Path, fixture_dataset: Path,
                                                    shared_cache: Path) -> None:
    """The val metrics logged under DDP equal one process's metrics over the whole val set (as the
    DistributedSampler pads it)."""
    states = [torch.load(ddp_run / f"rank{r}.pt", weights_only=False) for r in (0, 1)]
    module = load_checkpoint(ddp_run / "checkpoints" / "last.ckpt")
    cache = open_split(fixture_dataset, "train", LoaderConfig(), shared_cache)
    _, tail = split_validation(cache, LoaderConfig().val_fraction)
    padded = list(range(len(tail))) + list(range(len(tail) % 2))
    dataset = TrajectoryDataset(cache, "stpf", tail[padded])
    metrics = TrajectoryMetrics(0.2)
    for batch in DataLoader(dataset, batch_size=16, collate_fn=cast(Any, collate_batch)):
        gen = module.net.generate(batch)
        metrics.update(gen.trajectory, batch["target"], batch["semantic"], gen.means, gen.covariances,
                       gen.probabilities)
    want = metrics.compute()
    for state in states:
        for key in ("ade_full", "fde", "dac_full", "min_ade_12", "nll"):
            assert abs(state["logged"][f"val/{key}"] - want[key]) < 1e-3 * max(1.0, abs(want[key])), key
