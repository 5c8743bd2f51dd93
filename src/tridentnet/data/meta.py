"""A dataset's conventions: read from ``meta.json`` at its root, else the authors' (docs/design.md §3)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from tridentnet.config import from_dict, to_dict
from tridentnet.errors import TridentError
from tridentnet.files import read_json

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
    resolution: float = 0.2  # semantic crop, m/px
    raster_resolution: float = 0.5  # routed/ raster, m/px
    crop_size: int = 400  # semantic/ PNGs are crop_size x crop_size
    raster_size: int = 200  # routed/ PNGs are raster_size x raster_size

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
        return cls(conventions=conventions, provenance=rest, has_meta_file=True)

    def to_json(self) -> dict[str, Any]:
        return {**self.provenance, "conventions": to_dict(self.conventions)}
