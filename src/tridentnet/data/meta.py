"""A dataset's conventions: read from ``meta.json`` at its root, else the authors' (DESIGN §3)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from tridentnet import TridentError
from tridentnet.config import from_dict, to_dict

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


INCOMPLETE_MARK = ".generating"  # written first by the generator, removed when the dataset is complete


@dataclass(frozen=True)
class DatasetMeta:
    conventions: Conventions = field(default_factory=Conventions)
    provenance: dict[str, Any] = field(default_factory=dict)  # everything else in meta.json, kept verbatim
    has_meta_file: bool = False

    @classmethod
    def load(cls, root: Path) -> DatasetMeta:
        path = Path(root) / META_FILE
        if (Path(root) / INCOMPLETE_MARK).exists():
            raise TridentError(f"{root}: its generation did not finish (killed?); delete the folder and generate "
                               "it again")
        if not path.exists():
            return cls()
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise TridentError(f"{path}: not readable JSON ({err})") from err
        if not isinstance(data, dict):
            raise TridentError(f"{path}: expected a JSON object")
        conventions = from_dict(Conventions, data.get("conventions", {}))
        if conventions.node_frame not in ("negated", "ego") or conventions.channel_order not in ("RGB", "BGR"):
            raise TridentError(f"{path}: node_frame must be negated|ego and channel_order RGB|BGR")
        rest = {k: v for k, v in data.items() if k != "conventions"}
        return cls(conventions=conventions, provenance=rest, has_meta_file=True)

    def to_json(self) -> dict[str, Any]:
        return {**self.provenance, "conventions": to_dict(self.conventions)}
