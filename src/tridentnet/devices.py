"""What a torch device can do: float64 everywhere but on Apple's MPS.

Metrics and pixel lookups prefer float64; on a device without it they compute per-sample values in float32 and
the metric classes sum them in float64 on the CPU (``metrics.classes``)."""

from __future__ import annotations

import torch


def has_float64(device: torch.device) -> bool:
    """Whether tensors on ``device`` can be float64 (every device but Apple's MPS)."""
    return device.type != "mps"


def wide(x: torch.Tensor) -> torch.Tensor:
    """``x`` as float64 where its device has float64, else as float32."""
    return x.double() if has_float64(x.device) else x.float()
