"""The data component's config: how samples and targets are built from a dataset."""

from __future__ import annotations

from dataclasses import dataclass

from tridentnet.config import bounded, check_ranges
from tridentnet.errors import TridentError
from tridentnet.geometry import GEOMETRY


@dataclass(frozen=True)
class LoaderConfig:
    horizon: int = bounded(GEOMETRY.horizon, 1, 100)  # H waypoints
    spacing: float = bounded(GEOMETRY.spacing, 0, 100, lo_open=True)  # metres between waypoints
    densify: float = bounded(0.2, 0, 10, lo_open=True)  # metres between interpolated poses
    min_speed: float = bounded(0.2, 0, 100)  # m/s; slower samples are skipped
    traversed: int = bounded(GEOMETRY.traversed, 1, 256)  # P plan nodes behind
    planned: int = bounded(GEOMETRY.planned, 1, 256)  # F plan nodes ahead
    # without a val split: this fraction of the train drives, held out whole
    val_fraction: float = bounded(0.1, 0, 1, lo_open=True)

    def __post_init__(self) -> None:
        check_ranges(self, "loader")
        if self.densify > self.spacing:
            raise TridentError(f"loader.densify {self.densify} exceeds loader.spacing {self.spacing}")

    @property
    def nodes(self) -> int:
        return self.traversed + self.planned
