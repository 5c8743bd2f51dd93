"""Batched datasets over a split's cache: one sample a row, the plan in the variant's features, and their collation."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from tridentnet.data.cache import build_cache, default_cache_dir
from tridentnet.data.config import LoaderConfig
from tridentnet.data.layout import find_splits
from tridentnet.data.meta import DatasetMeta
from tridentnet.data.plan import plan_features
from tridentnet.errors import TridentError

Batch = dict[str, torch.Tensor]


class SplitCache:
    """The memory-mapped arrays of one cached split."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.info: dict[str, Any] = json.loads((self.path / "info.json").read_text())
        self.arrays = self._open()

    def _open(self) -> dict[str, np.ndarray]:
        names = ["semantic", "target", "history", "plan_xy", "plan_flags", "pose"]
        if self.info["has_raster"]:
            names.append("raster")
        if self.info.get("has_true_semantic"):
            names.append("semantic_true")
        return {name: np.load(self.path / f"{name}.npy", mmap_mode="r", allow_pickle=False) for name in names}

    def __getstate__(self) -> dict[str, Any]:  # data-loader workers reopen the maps instead of copying them
        return {"path": self.path, "info": self.info}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.path, self.info = state["path"], state["info"]
        self.arrays = self._open()

    def __len__(self) -> int:
        return int(self.info["samples"])

    @property
    def resolution(self) -> float:
        return float(self.info["meta"]["conventions"]["resolution"])

    def why_empty(self) -> str:
        """Why this split gives no samples, for an error message: its frames and what was skipped."""
        info = self.info
        return (f"no samples with a full horizon ({len(info['segments'])} segment(s); "
                f"{info['skipped_short']} frame(s) too near a segment's end for the horizon, "
                f"{info['skipped_slow']} too slow)")


class TrajectoryDataset(Dataset):
    """Samples of a cached split, fetched a batch at a time (``__getitems__``): no per-sample Python work.

    A batch holds
        semantic    (B, S, S) uint8 class ids
        plan        (B, P + F, 3) float32 (px, py, feature code of ``variant``)
        plan_xy     (B, P + F, 2) float32, plan_flags (B, P + F) uint8
        target      (B, H, 2) float32 ego frame, metres
        history     (B, 2) float32: the ego's position 3 m back along its drive (NaN at a segment start)
        raster      (B, 3, R, R) uint8 (when the split has routed/ images)
        semantic_true (B, S, S) uint8: the true crops, where ``semantic`` is a perceived one (DAC is scored on
                    them: ``scoring_semantic``)
        index       (B,) int64 row in the split
    """

    def __init__(self, cache: SplitCache, variant: str = "stpf", indices: np.ndarray | None = None) -> None:
        self.cache = cache
        self.variant = variant
        self.indices = np.arange(len(cache)) if indices is None else np.asarray(indices, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitems__(self, positions: list[int]) -> Batch:
        rows = self.indices[np.asarray(positions, dtype=np.int64)]
        batch = {name: torch.from_numpy(np.ascontiguousarray(array[rows])) for name, array in self.cache.arrays.items()}
        batch["plan"] = plan_features(batch["plan_xy"], batch["plan_flags"], self.variant)
        batch["index"] = torch.from_numpy(rows)
        del batch["pose"]
        return batch

    def __getitem__(self, position: int) -> Batch:
        return {k: v[0] for k, v in self.__getitems__([position]).items()}


def scoring_semantic(batch: Batch) -> torch.Tensor:
    """The crops DAC is scored on: the true world's (``semantic_true``) where the model read perceived ones,
    else the crops themselves (perception perfect: they are the true world's)."""
    return batch.get("semantic_true", batch["semantic"])


def collate_batch(batch: Batch) -> Batch:
    """The batch is made whole by ``__getitems__``; nothing to collate."""
    return batch


def split_tail(cache: SplitCache, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows of (head, tail): the last ``fraction`` of each segment's samples, in drive order, is the tail."""
    segment = np.asarray(cache.info["segment"], dtype=np.int64)
    head, tail = [], []
    for seg in np.unique(segment):
        rows = np.flatnonzero(segment == seg)
        cut = len(rows) - round(len(rows) * fraction)
        head.append(rows[:cut])
        tail.append(rows[cut:])
    if not head:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(head), np.concatenate(tail)


def split_validation(cache: SplitCache, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows of (train, val) when a dataset has no val split: whole drives (segments) held out, spread evenly
    over the segment order, about ``fraction`` of them; with fewer than 3 segments, the tail of each."""
    segment = np.asarray(cache.info["segment"], dtype=np.int64)
    segments = np.unique(segment)
    if len(segments) < 3:
        return split_tail(cache, fraction)
    count = min(len(segments) - 1, max(1, round(len(segments) * fraction)))
    step = len(segments) / count
    held = segments[(np.arange(count) * step + step / 2).astype(np.int64)]
    is_val = np.isin(segment, held)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def open_split(root: Path, split: str, config: LoaderConfig, cache_dir: Path | None = None,
               workers: int = 0) -> SplitCache:
    """The cache of ``split`` in the dataset at ``root``, built first if needed."""
    splits = find_splits(Path(root))
    if split not in splits:
        raise TridentError(f"{root}: no split '{split}' (found: {', '.join(sorted(splits))})")
    meta = DatasetMeta.load(Path(root))
    cache_dir = Path(cache_dir or default_cache_dir())
    if cache_dir.exists() and not cache_dir.is_dir():
        raise TridentError(f"{cache_dir}: the cache folder is a file; choose a folder for the cache")
    path = build_cache(Path(root), split, splits[split], meta, config, cache_dir, workers)
    return SplitCache(path)
