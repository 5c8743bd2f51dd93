"""The one owner of the sizes: the trajectory horizon, the plan graph, the semantic crop and the plan raster.

Every config that holds one of these sizes takes its default from ``GEOMETRY`` (the authors' NominalScenes
geometry): the model (``ModelConfig``, its graph encoder and CVAE), the loader (``LoaderConfig``), a dataset's
conventions (``meta.json``), the generator's samples, the baselines and the online runtime. A model and a
dataset each report their geometry (``ModelConfig.geometry``, ``Conventions.geometry``), and ``check_same``
refuses a dataset or a sample whose geometry differs from the model's, naming both values.
"""

from __future__ import annotations

from dataclasses import dataclass

from tridentnet.config import bounded, check_ranges
from tridentnet.errors import TridentError


@dataclass(frozen=True)
class Geometry:
    horizon: int = bounded(10, 1, 100)  # H waypoints of a trajectory
    spacing: float = bounded(3.0, 0, 100, lo_open=True)  # metres between waypoints (H x spacing = 30 m ahead)
    traversed: int = bounded(20, 1, 256)  # P plan nodes behind the ego, oldest first
    planned: int = bounded(20, 1, 256)  # F plan nodes ahead, nearest first
    crop_size: int = bounded(400, 8, 4096)  # the semantic crop, pixels a side, the ego at its centre
    resolution: float = bounded(0.2, 0, 100, lo_open=True)  # the semantic crop, metres per pixel (80 m a side)
    raster_size: int = bounded(200, 8, 4096)  # the rasterized plan (TridentNet), pixels a side
    raster_resolution: float = bounded(0.5, 0, 100, lo_open=True)  # the rasterized plan, metres per pixel

    def __post_init__(self) -> None:
        check_ranges(self, "geometry")

    @property
    def nodes(self) -> int:
        """N = P + F plan nodes."""
        return self.traversed + self.planned

    @property
    def horizon_m(self) -> float:
        """How far ahead a trajectory reaches, metres."""
        return self.horizon * self.spacing


GEOMETRY = Geometry()  # the authors' (and every default's)

# what a dataset fixes (its files' sizes); the horizon and the spacing are the loader's, made from the poses
DATASET_FIELDS = ("traversed", "planned", "crop_size", "resolution", "raster_size", "raster_resolution")


def check_same(model: Geometry, other: Geometry, *, model_name: str, other_name: str,
               fields: tuple[str, ...] = DATASET_FIELDS) -> None:
    """Refuse ``other`` (a dataset's, a sample's) where it differs from the model's geometry, in one line that
    names both values."""
    differ = [f"{name} {getattr(other, name)} (the model's: {getattr(model, name)})" for name in fields
              if getattr(model, name) != getattr(other, name)]
    if differ:
        raise TridentError(f"{other_name}: its geometry is not {model_name}'s: " + ", ".join(differ))

