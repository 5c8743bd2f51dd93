"""An off-road penalty for training: how far each decoded waypoint lies inside sidewalk or vegetation (the
cells the DAC metric counts as violations), read from the sample's own crop, differentiable in the waypoints."""

from __future__ import annotations

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from tridentnet.semantic import NON_COMPLIANT


def offroad_field(semantic: torch.Tensor, resolution: float, margin: float = 0.0) -> torch.Tensor:
    """(B, S, S) class ids -> (B, 1, S, S) penalty field, metres: inside a violating cell its distance to the
    nearest compliant one plus ``margin``; on a compliant cell (road, markings, crosswalks, unknown) ``margin``
    less its distance to the nearest violating cell, never below 0. ``margin`` 0 is the depth inside sidewalk or
    vegetation alone; a margin keeps a gradient on the road near the kerb, where a small error becomes a violation.
    OpenCV's 5x5-mask approximation of the Euclidean distance: ~10x faster than the exact one, within 2 %."""
    ids = semantic.detach().cpu().numpy()
    bad = np.isin(ids, [int(c) for c in NON_COMPLIANT]).astype(np.uint8)
    fields = []
    for b in bad:  # (S, S) each
        depth = cv2.distanceTransform(b, cv2.DIST_L2, 5) * resolution  # metres into the violating region
        if margin > 0:
            near = cv2.distanceTransform(1 - b, cv2.DIST_L2, 5) * resolution  # metres from it, on compliant cells
            depth = np.where(b > 0, depth + margin, np.maximum(margin - near, 0.0))
        fields.append(depth)
    return torch.from_numpy(np.stack(fields)).to(semantic.device, torch.float32)[:, None]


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
