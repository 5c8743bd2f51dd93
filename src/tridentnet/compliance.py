"""Drivable-area compliance of points on a class-id crop: the one definition the DAC metric
(tridentnet.metrics.functional) and the drivable mode selection (tridentnet.models.selection) share.

Kept out of tridentnet.semantic on purpose: that module's source is part of every dataset cache's key
(tridentnet.data.cache), and this one is not what a cache holds."""

from __future__ import annotations

import torch

from tridentnet.frames import ego_to_pixel, inside_crop
from tridentnet.semantic import NON_COMPLIANT


def off_road(points: torch.Tensor, semantic: torch.Tensor, resolution: float) -> torch.Tensor:
    """Which ego-frame points (B, ..., 2) violate drivable-area compliance on their own class-id crop
    semantic (B, S, S): (B, ...) bool. A point violates where it lies on a sidewalk or vegetation cell, or is
    not finite; unknown cells and points outside the crop do not. The one definition the DAC metric and the
    drivable mode selection (tridentnet.models.selection) share; plain gathers, so it exports to ONNX."""
    batch, size = semantic.shape[0], semantic.shape[-1]
    flat = points.reshape(batch, -1, 2)  # (B, N, 2)
    rows, cols = ego_to_pixel(flat, size, resolution)  # (B, N) each
    inside = inside_crop(rows, cols, size)
    cells = rows.clamp(0, size - 1) * size + cols.clamp(0, size - 1)  # (B, N) flat pixel index
    classes = semantic.reshape(batch, -1).gather(1, cells)  # (B, N), the crop's dtype (no copy of the crop)
    violates = torch.zeros_like(classes, dtype=torch.bool)
    for c in NON_COMPLIANT:  # two classes: two comparisons (traces, compiles and exports as plain ops)
        violates = violates | (classes == int(c))
    bad = (inside & violates) | ~torch.isfinite(flat).all(-1)
    return bad.reshape(points.shape[:-1])
