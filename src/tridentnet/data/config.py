"""The data component's config: how samples and targets are built from a dataset."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class LoaderConfig:
    horizon: int = 10  # H waypoints
    spacing: float = 3.0  # metres between waypoints
    densify: float = 0.2  # metres between interpolated poses
    min_speed: float = 0.2  # m/s; slower samples are skipped
    traversed: int = 20  # P plan nodes behind
    planned: int = 20  # F plan nodes ahead
    val_fraction: float = 0.1  # without a val split: this fraction of the train drives, held out whole

    @property
    def nodes(self) -> int:
        return self.traversed + self.planned
