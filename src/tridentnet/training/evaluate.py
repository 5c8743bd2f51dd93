"""``tridentnet evaluate``: the paper's Table 1 columns and ours, for a checkpoint and two reference baselines."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from tridentnet import TridentError
from tridentnet.data.config import LoaderConfig
from tridentnet.data.dataset import TrajectoryDataset, collate_batch, open_split
from tridentnet.metrics import TrajectoryMetrics
from tridentnet.models.baselines import constant_velocity, follow_plan
from tridentnet.training.module import load_checkpoint, loader_for

PAPER_COLUMNS = ("ade_full", "ade_half", "fde", "mde", "dac_full", "dac_half")
OUR_COLUMNS = ("min_ade_1", "min_ade_3", "min_ade_12", "min_fde_1", "min_fde_3", "min_fde_12",
               "miss_rate_1", "miss_rate_12", "nll")


def evaluate(checkpoint: Path, data: Path, split: str = "test", batch_size: int = 64, device: str = "cpu",
             cache_dir: Path | None = None, loader: LoaderConfig | None = None) -> dict[str, Any]:
    module = load_checkpoint(checkpoint, device)
    config = module.model_config
    loader = loader_for(config, loader)
    cache = open_split(data, split, loader, cache_dir)
    if config.model == "tridentnet" and not cache.info["has_raster"]:
        raise TridentError(f"{data}/{split}: the raster baseline needs routed/<j>.png in every segment")
    dataset = TrajectoryDataset(cache, config.variant)
    if len(dataset) == 0:
        raise TridentError(f"{data}/{split}: no samples with a full horizon")
    resolution = cache.resolution
    metrics = {name: TrajectoryMetrics(resolution).to(device)
               for name in (config.name, "follow the plan", "constant velocity")}
    loader_ = DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate_batch)
    with torch.inference_mode():
        for batch in tqdm(loader_, desc=f"evaluate {split}", unit="batch", disable=None):
            batch = {k: v.to(device) for k, v in batch.items()}
            gen = module.net.generate(batch)
            target, semantic = batch["target"], batch["semantic"]
            metrics[config.name].update(gen.trajectory, target, semantic, gen.means, gen.covariances,
                                        gen.probabilities)
            plan = follow_plan(batch["plan_xy"], batch["plan_flags"], loader.traversed, loader.horizon,
                               loader.spacing)
            metrics["follow the plan"].update(plan, target, semantic)
            metrics["constant velocity"].update(constant_velocity(batch["history"], loader.horizon,
                                                                  loader.spacing), target, semantic)
    return {
        "checkpoint": str(checkpoint),
        "data": str(data),
        "split": split,
        "samples": len(dataset),
        "model": config.to_dict(),
        "results": {name: m.compute() for name, m in metrics.items()},
    }


def format_table(results: dict[str, dict[str, float]], columns: tuple[str, ...]) -> str:
    """An aligned text table: one row per method, the given metric columns ('-' where absent)."""
    width = max(len(name) for name in results) + 2
    cell = {c: max(12, len(c) + 2) for c in columns}
    lines = ["Method".ljust(width) + "".join(c.upper().rjust(cell[c]) for c in columns)]
    for name, values in results.items():
        cells = "".join((f"{values[c]:.6f}" if c in values else "-").rjust(cell[c]) for c in columns)
        lines.append(name.ljust(width) + cells)
    return "\n".join(lines)


def write_json(path: Path, payload: dict[str, Any]) -> None:
    """Write JSON atomically: a reader never sees a half-written file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    tmp.replace(path)
