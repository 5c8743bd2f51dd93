"""An off-road penalty for training: how far each decoded waypoint lies inside sidewalk or vegetation (the
cells the DAC metric counts as violations), read from the sample's own crop, differentiable in the waypoints."""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from tridentnet.semantic import NON_COMPLIANT


def offroad_field(semantic: torch.Tensor, resolution: float) -> torch.Tensor:
    """(B, S, S) class ids -> (B, 1, S, S) metres from each violating cell to the nearest compliant one (0 on road,
    markings, crosswalks and unknown cells): OpenCV's 5x5-mask approximation of the Euclidean distance, ~10x
    faster than the exact transform and within 2 % of it."""
    ids = semantic.detach().cpu().numpy()
    bad = np.isin(ids, [int(c) for c in NON_COMPLIANT]).astype(np.uint8)
    field = np.stack([cv2.distanceTransform(b, cv2.DIST_L2, 5) for b in bad])  # (B, S, S) px
    return torch.from_numpy(field * resolution).to(semantic.device, torch.float32)[:, None]


def offroad_penalty(means: torch.Tensor, field: torch.Tensor, resolution: float) -> torch.Tensor:
    """Mean depth (metres) inside non-drivable cells of waypoints means (B, K, H, 2), ego frame -> (B,).

    The field is sampled bilinearly at each waypoint through the crop's pixel transform (row = S/2 - x/r,
    col = S/2 - y/r): in grid_sample's normalised coordinates, horizontal = -y / (S r / 2), vertical = -x / (S r / 2).
    Points outside the crop cost nothing, as in DAC.
    """
    half = field.shape[-1] * resolution / 2.0
    grid = torch.stack([-means[..., 1], -means[..., 0]], -1) / half  # (B, K, H, 2)
    depth = F.grid_sample(field, grid.to(field.dtype), mode="bilinear", padding_mode="zeros", align_corners=False)
    return depth[:, 0].mean((-2, -1))  # (B,)
