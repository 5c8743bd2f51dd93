"""The authors' dataset layout (DESIGN §3): ``<root>/<split>/<segment>/{graphs,semantic,routed}/<j>.*``."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from tridentnet import TridentError
from tridentnet.semantic import colors_to_ids

GRAPHS, SEMANTIC, ROUTED = "graphs", "semantic", "routed"


@dataclass(frozen=True)
class Segment:
    """One drive segment: samples j = 0..n-1 in drive order."""

    path: Path
    indices: tuple[int, ...]  # the j of every graphs/<j>.json, sorted

    @property
    def name(self) -> str:
        return self.path.name

    def graph_path(self, j: int) -> Path:
        return self.path / GRAPHS / f"{j}.json"

    def semantic_path(self, j: int) -> Path:
        return self.path / SEMANTIC / f"{j}.png"

    def routed_path(self, j: int) -> Path:
        return self.path / ROUTED / f"{j}.png"

    @property
    def has_routed(self) -> bool:
        return (self.path / ROUTED).is_dir()


def _is_segment(path: Path) -> bool:
    return (path / GRAPHS).is_dir()


def find_segments(split_dir: Path, names: list[str] | None = None) -> list[Segment]:
    """Segments of a split (or just those ``names``), sorted by name; each must have graphs/ and semantic/."""
    segments = []
    candidates = [split_dir / n for n in names] if names is not None else list(split_dir.iterdir())
    for path in sorted(p for p in candidates if p.is_dir() and _is_segment(p)):
        if not (path / SEMANTIC).is_dir():
            raise TridentError(f"{path}: has graphs/ but no semantic/ folder")
        indices = []
        for f in (path / GRAPHS).glob("*.json"):
            if f.stem.isdigit():
                indices.append(int(f.stem))
        segments.append(Segment(path=path, indices=tuple(sorted(indices))))
    return segments


def find_splits(root: Path) -> dict[str, list[Segment]]:
    """Split name -> its segments. A root that holds segments itself is one split named after it."""
    root = Path(root)
    if not root.exists():
        raise TridentError(f"{root}: no such dataset folder")
    if not root.is_dir():
        raise TridentError(f"{root}: not a folder")
    if any(_is_segment(p) for p in root.iterdir() if p.is_dir()):
        return {root.name: find_segments(root)}
    splits = {}
    for split_dir in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        segments = find_segments(split_dir)
        if segments:
            splits[split_dir.name] = segments
    if not splits:
        raise TridentError(
            f"{root}: no dataset found; expected <split>/<segment>/graphs/<j>.json and semantic/<j>.png"
        )
    return splits


def read_graph(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise TridentError(f"{path}: not readable JSON ({err})") from err
    if not isinstance(data, dict) or "pose" not in data:
        raise TridentError(f"{path}: a sample needs at least a 'pose' key")
    return data


def read_semantic(path: Path, channel_order: str) -> np.ndarray:
    """Class-id crop (S, S) uint8 of a semantic PNG."""
    return colors_to_ids(_read_rgb(path), channel_order)


def read_routed(path: Path, channel_order: str) -> np.ndarray:
    """Rasterized plan (3, R, R) uint8, RGB."""
    rgb = _read_rgb(path)
    if channel_order.upper() == "BGR":
        rgb = rgb[..., ::-1]
    return np.ascontiguousarray(rgb.transpose(2, 0, 1))


def _read_rgb(path: Path) -> np.ndarray:
    try:
        with Image.open(path) as image:
            return np.asarray(image.convert("RGB"))
    except (OSError, ValueError) as err:
        raise TridentError(f"{path}: not a readable image ({err})") from err
