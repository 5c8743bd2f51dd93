"""A dataset's conventions: read from ``meta.json`` at its root, else the authors' (docs/design.md §3)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from tridentnet.config import from_dict, to_dict
from tridentnet.errors import TridentError
from tridentnet.files import read_json
from tridentnet.geometry import GEOMETRY, Geometry, check_same

META_FILE = "meta.json"


@dataclass(frozen=True)
class Conventions:
    """How a dataset stores its frames and images. The defaults are the authors' NominalScenes1.0 layout."""

    # The crop's forward axis is the pose's yaw minus this offset (the authors' PNGs: 3 degrees).
    heading_offset_deg: float = 3.0
    # Frame of road_network node positions: 'negated' = (-forward, -left) as the authors store them,
    # 'ego' = (forward, left).
    node_frame: Literal["negated", "ego"] = "negated"
    channel_order: Literal["RGB", "BGR"] = "BGR"  # of semantic/ and routed/ PNGs
    resolution: float = GEOMETRY.resolution  # semantic crop, m/px
    raster_resolution: float = GEOMETRY.raster_resolution  # routed/ raster, m/px
    crop_size: int = GEOMETRY.crop_size  # semantic/ PNGs are crop_size x crop_size
    raster_size: int = GEOMETRY.raster_size  # routed/ PNGs are raster_size x raster_size

    def __post_init__(self) -> None:
        for name in ("heading_offset_deg", "resolution", "raster_resolution"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise TridentError(f"conventions.{name}: expected a number, got {value!r}")
        for name in ("resolution", "raster_resolution"):
            if getattr(self, name) <= 0:
                raise TridentError(f"conventions.{name}: expected metres per pixel > 0, got {getattr(self, name)!r}")
        for name in ("crop_size", "raster_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 2 <= value <= 8192:
                raise TridentError(f"conventions.{name}: expected a whole number of pixels in 2..8192, got {value!r}")
        if self.node_frame not in ("negated", "ego") or self.channel_order not in ("RGB", "BGR"):
            raise TridentError("conventions: node_frame must be negated|ego and channel_order RGB|BGR")


INCOMPLETE_MARK = ".generating"  # written first by the generator, removed when the dataset is complete


def refuse_unfinished(root: Path) -> None:
    """Every reader refuses a dataset whose writer (``generate``, ``dataset fixture``) did not finish."""
    if (Path(root) / INCOMPLETE_MARK).exists():
        raise TridentError(f"{root}: its generation did not finish (killed?); delete the folder and generate it "
                           "again")


@dataclass(frozen=True)
class DatasetMeta:
    conventions: Conventions = field(default_factory=Conventions)
    provenance: dict[str, Any] = field(default_factory=dict)  # everything else in meta.json, kept verbatim
    has_meta_file: bool = False

    @classmethod
    def load(cls, root: Path) -> DatasetMeta:
        path = Path(root) / META_FILE
        refuse_unfinished(root)
        if not path.exists() and not path.is_symlink():
            return cls()
        data = read_json(path, "meta.json")
        if not isinstance(data, dict):
            raise TridentError(f"{path}: expected a JSON object")
        try:
            conventions = from_dict(Conventions, data.get("conventions", {}))
        except TridentError as err:
            raise TridentError(f"{path}: {err}") from err
        rest = {k: v for k, v in data.items() if k != "conventions"}
        meta = cls(conventions=conventions, provenance=rest, has_meta_file=True)
        try:
            meta.geometry  # noqa: B018  (checked: a recorded geometry agrees with the conventions)
        except TridentError as err:
            raise TridentError(f"{path}: {err}") from err
        return meta

    def to_json(self) -> dict[str, Any]:
        return {**self.provenance, "conventions": to_dict(self.conventions)}

    @property
    def geometry(self) -> Geometry:
        """The dataset's sizes: its crops' and rasters' (the conventions), its plan graphs' (the ``geometry`` the
        generator records in meta.json; the authors' where none is recorded)."""
        c = self.conventions
        files = {"crop_size": c.crop_size, "resolution": c.resolution, "raster_size": c.raster_size,
                 "raster_resolution": c.raster_resolution}
        recorded = self.provenance.get("geometry")
        if recorded is None:
            return Geometry(**files)  # type: ignore[arg-type]
        geometry = from_dict(Geometry, recorded, "geometry")
        differ = [f"{k} {getattr(geometry, k)} vs {v}" for k, v in files.items() if getattr(geometry, k) != v]
        if differ:
            raise TridentError("geometry and conventions disagree: " + ", ".join(differ))
        return geometry


def check_geometry(meta: DatasetMeta, model: Geometry, fields: tuple[str, ...], *, model_name: str,
                   data_name: str) -> None:
    """Refuse a dataset whose sizes differ from a model's, naming both values (tridentnet.geometry)."""
    check_same(model, meta.geometry, model_name=model_name, other_name=data_name, fields=fields)
