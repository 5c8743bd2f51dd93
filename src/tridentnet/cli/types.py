"""Checked option types: a count that could exhaust the machine has a ceiling, a seed fits NumPy and torch."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, TypeAlias

from jsonargparse.typing import ClosedUnitInterval, restricted_number_type

from tridentnet.errors import TridentError
from tridentnet.training.config import MAX_SEED

_TYPES: dict[tuple[Any, ...], Any] = {}


def whole(lo: int, hi: int) -> Any:
    """The type of a whole number in lo..hi."""
    key = (int, lo, hi)
    if key not in _TYPES:
        _TYPES[key] = restricted_number_type(f"whole number in {lo}..{hi:,}", int, [(">=", lo), ("<=", hi)])
    return _TYPES[key]


def at_least(lo: float) -> Any:
    """The type of a finite number >= lo."""
    key = (float, lo)
    if key not in _TYPES:
        _TYPES[key] = restricted_number_type(f"number >= {lo}", float, [(">=", lo), ("<", math.inf)])
    return _TYPES[key]


MAX_TOWN_BLOCKS = 40  # a 40 x 40 town is ~5 km across and takes seconds; beyond, a real OSM map is the tool

if TYPE_CHECKING:  # to the type checker they are the numbers they hold
    Seed: TypeAlias = int
    Workers: TypeAlias = int
    BatchSize: TypeAlias = int
    SampleCount: TypeAlias = int
    SampleEvery: TypeAlias = int
    Warps: TypeAlias = int
    TownBlocks: TypeAlias = int
    Segments: TypeAlias = int
    Index: TypeAlias = int
    Threads: TypeAlias = int
    Window: TypeAlias = int
    Seeds: TypeAlias = int
    Jobs: TypeAlias = int
    NonNegative: TypeAlias = float
    Share: TypeAlias = float
else:
    Seed = whole(0, MAX_SEED)
    Workers = whole(0, 256)
    BatchSize = whole(1, 65_536)
    SampleCount = whole(1, 10_000_000)
    SampleEvery = whole(1, 1000)
    Warps = whole(0, 64)
    TownBlocks = whole(1, MAX_TOWN_BLOCKS)
    Segments = whole(1, 1000)
    Index = whole(0, 100_000_000)
    Threads = whole(0, 1024)
    Window = whole(1, 100_000)
    Seeds = whole(1, 20)
    Jobs = whole(1, 64)
    NonNegative = at_least(0.0)
    Share = ClosedUnitInterval  # a number in 0..1


def latlon_or_node(text: str) -> int | tuple[float, float]:
    """'lat,lon' in degrees, or an OSM node id."""
    try:
        if "," in text:
            lat, lon = (float(v) for v in text.split(",", 1))
            if math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180:
                return (lat, lon)
        else:
            return int(text)
    except ValueError:
        pass
    raise TridentError(f"expected lat,lon in degrees (-90..90, -180..180) or an OSM node id, got {text!r}")
