"""The Lightning DataModule: train / val / test loaders over a dataset in the authors' layout. It lives with the
training code so that reading data (``tridentnet.data``) never imports Lightning (~5 s a process)."""

from __future__ import annotations

from pathlib import Path

import lightning as L
import numpy as np
from torch.utils.data import DataLoader

from tridentnet.data.cache import default_cache_dir
from tridentnet.data.config import LoaderConfig
from tridentnet.data.dataset import SplitCache, TrajectoryDataset, collate_batch, open_split, split_validation
from tridentnet.data.layout import find_splits
from tridentnet.errors import TridentError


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
