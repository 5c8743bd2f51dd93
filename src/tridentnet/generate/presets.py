"""The generator's presets: the sizes of the paper's two data sets (no heavy imports: the command line reads it)."""

from __future__ import annotations

from typing import Literal

Preset = Literal["nominal", "intersection"]
PRESETS = {"nominal": (6128, 2864), "intersection": (2924, 1506)}  # (train, test) samples, the paper's sets
