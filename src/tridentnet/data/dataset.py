"""Batched datasets over a split's cache, and the Lightning DataModule for training and evaluation."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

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


def collate_batch(batch: Batch) -> Batch:
    """The batch is made whole by ``__getitems__``; nothing to collate."""
    return batch


def split_tail(cache: SplitCache, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows of (head, tail): the last ``fraction`` of each segment's samples, in drive order, is the tail."""
    segment = np.asarray(cache.info["segment"], dtype=np.int64)
    head, tail = [], []
    for seg in np.unique(segment):
        rows = np.flatnonzero(segment == seg)
        cut = len(rows) - int(round(len(rows) * fraction))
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
    count = min(len(segments) - 1, max(1, int(round(len(segments) * fraction))))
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
        raise TridentError(f"{cache_dir}: the cache folder is a file; choose a folder (--cache-dir)")
    path = build_cache(Path(root), split, splits[split], meta, config, cache_dir, workers)
    return SplitCache(path)


class TrajectoryDataModule(L.LightningDataModule):
    """Train / val / test loaders over a dataset in the authors' layout.

    Without a ``val`` split, validation holds out whole train drives (``split_validation``), so no validation
    sample is a near copy of a training sample.
    """

    def __init__(
        self,
        root: str | Path,
        variant: str = "stpf",
        batch_size: int = 32,
        num_workers: int = 0,
        config: LoaderConfig | None = None,
        cache_dir: str | Path | None = None,
        train_split: str = "train",
        val_split: str = "val",
        test_split: str = "test",
        need_raster: bool = False,
    ) -> None:
        super().__init__()
        self.root = Path(root)
        self.variant = variant
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.config = config or LoaderConfig()
        self.cache_dir = Path(cache_dir) if cache_dir else default_cache_dir()
        self.train_split, self.val_split, self.test_split = train_split, val_split, test_split
        self.need_raster = need_raster
        self.datasets: dict[str, TrajectoryDataset] = {}
        self._caches: dict[str, SplitCache] = {}

    def _cache(self, split: str) -> SplitCache:
        """A split's cache, opened (and built, the first time) once per process."""
        if split not in self._caches:
            self._caches[split] = open_split(self.root, split, self.config, self.cache_dir)
        return self._caches[split]

    def _splits(self) -> list[str]:
        available = find_splits(self.root)
        wanted = [s for s in (self.train_split, self.val_split, self.test_split) if s in available]
        if not wanted:
            raise TridentError(f"{self.root}: none of the splits {self.train_split}/{self.val_split}/"
                               f"{self.test_split} exist (found: {', '.join(sorted(available))})")
        return wanted

    def prepare_data(self) -> None:
        """Build every split's cache (once per node) and check it suits the model."""
        for split in self._splits():
            self._check(split, self._cache(split))

    def _check(self, split: str, cache: SplitCache) -> None:
        if self.need_raster and not cache.info["has_raster"]:
            raise TridentError(f"{self.root}/{split}: the raster baseline needs routed/<j>.png in every segment")

    def _dataset(self, split: str, indices: np.ndarray | None = None) -> TrajectoryDataset:
        cache = self._cache(split)
        self._check(split, cache)
        return TrajectoryDataset(cache, self.variant, indices)

    def setup(self, stage: str | None = None) -> None:
        available = set(find_splits(self.root))
        if stage in ("fit", "validate", None):
            if self.train_split not in available:
                raise TridentError(f"{self.root}: no '{self.train_split}' split to train on")
            if self.val_split in available:
                self.datasets["train"] = self._dataset(self.train_split)
                self.datasets["val"] = self._dataset(self.val_split)
            else:
                head, tail = split_validation(self._cache(self.train_split), self.config.val_fraction)
                self.datasets["train"] = self._dataset(self.train_split, head)
                self.datasets["val"] = self._dataset(self.train_split, tail)
        if stage in ("test", None):
            if self.test_split not in available:
                raise TridentError(f"{self.root}: no '{self.test_split}' split to evaluate")
            self.datasets["test"] = self._dataset(self.test_split)

    def _loader(self, name: str, shuffle: bool) -> DataLoader:
        dataset = self.datasets[name]
        if len(dataset) == 0:
            raise TridentError(f"{self.root}: the {name} set has {dataset.cache.why_empty()}")
        return DataLoader(
            dataset,
            batch_size=self.batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            collate_fn=collate_batch,  # type: ignore[arg-type]  # __getitems__ hands it one batched dict
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
