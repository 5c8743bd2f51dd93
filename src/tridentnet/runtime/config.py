"""The runtime's option sets, without torch (the command line is made from them)."""

from __future__ import annotations

from typing import Literal, get_args

ExportFormat = Literal["onnx", "torchscript"]
FORMATS: tuple[str, ...] = get_args(ExportFormat)
