"""Training-time augmentation: each sample turned about the ego by a small random angle, crop, plan, raster
and target together, so that the scene stays consistent and the model sees more headings than the drives."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass(frozen=True)
class AugmentConfig:
    rotation_deg: float = 0.0  # each training sample is turned by a uniform angle in +-this (0: off)


def rotate_points(xy: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Ego-frame points (B, ..., 2) turned counter-clockwise by angle (B,) radians about the ego."""
    c, s = angle.cos(), angle.sin()
    shape = (-1,) + (1,) * (xy.dim() - 2)
    c, s = c.view(shape).to(xy.dtype), s.view(shape).to(xy.dtype)
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], -1)


def rotate_images(images: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Ego-centric images (B, C, S, S) (forward up, left to the left, ego at the centre) turned with the scene:
    a point p of the input lands at R(angle) p. Nearest sampling keeps class ids and palette colours exact;
    what comes from outside the image is 0 (unknown)."""
    c, s = angle.cos(), angle.sin()
    zero = torch.zeros_like(c)
    # output grid (x_n, y_n) = (-y, -x) / half samples the input at R(-angle) p; see docs/decisions.md
    theta = torch.stack([torch.stack([c, -s, zero], -1), torch.stack([s, c, zero], -1)], -2)  # (B, 2, 3)
    grid = F.affine_grid(theta.float(), list(images.shape), align_corners=False)
    return F.grid_sample(images.float(), grid, mode="nearest", padding_mode="zeros",
                         align_corners=False).round().to(images.dtype)


def augment_batch(batch: dict[str, torch.Tensor], config: AugmentConfig,
                  generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """A copy of a training batch with every sample turned by its own random angle."""
    if config.rotation_deg <= 0:
        return batch
    size = batch["target"].shape[0]
    limit = math.radians(config.rotation_deg)
    angle = (torch.rand(size, generator=generator) * 2 - 1).to(batch["target"].device) * limit  # (B,)
    out = dict(batch)
    out["semantic"] = rotate_images(batch["semantic"][:, None], angle)[:, 0]
    out["target"] = rotate_points(batch["target"], angle)
    for key in ("plan_xy", "history"):
        if key in batch:
            out[key] = rotate_points(batch[key], angle)
    if "plan" in batch:  # positions turn, feature codes stay; padding (0, 0) stays at 0
        out["plan"] = torch.cat([rotate_points(batch["plan"][..., :2], angle), batch["plan"][..., 2:]], -1)
    if "raster" in batch:
        out["raster"] = rotate_images(batch["raster"], angle)
    return out
