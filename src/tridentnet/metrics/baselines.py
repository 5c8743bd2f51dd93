"""Reference baselines scored with the same metrics (docs/design.md §5): constant velocity and follow the plan."""

from __future__ import annotations

import torch

from tridentnet.data.plan import PRESENT
from tridentnet.devices import wide


def _arc_waypoints(horizon: int, spacing: float, like: torch.Tensor) -> torch.Tensor:
    return spacing * torch.arange(1, horizon + 1, dtype=like.dtype, device=like.device)  # (H,)


def constant_velocity(history: torch.Tensor, horizon: int = 10, spacing: float = 3.0) -> torch.Tensor:
    """Continue the last ``spacing`` metres of motion: history (B, 2) is the ego-frame point that far back
    (NaN at a segment start: straight ahead). Returns (B, H, 2)."""
    direction = -history
    norm = direction.norm(dim=-1, keepdim=True)
    ahead = torch.tensor([1.0, 0.0], dtype=history.dtype, device=history.device).expand_as(direction)
    direction = torch.where(torch.isfinite(norm) & (norm > 1e-6), direction / norm, ahead)  # (B, 2)
    return _arc_waypoints(horizon, spacing, history)[None, :, None] * direction[:, None, :]


def follow_plan(plan_xy: torch.Tensor, plan_flags: torch.Tensor, traversed: int, horizon: int = 10,
                spacing: float = 3.0) -> torch.Tensor:
    """Drive the planned nodes: the polyline ego -> planned nodes resampled every ``spacing`` metres, extended
    straight past its last node. plan_xy (B, P + F, 2), plan_flags (B, P + F). Returns (B, H, 2)."""
    xy = wide(plan_xy[:, traversed:])  # (B, F, 2) float64 where the device has it
    present = (plan_flags[:, traversed:].long() & PRESENT) > 0  # (B, F)
    batch = xy.shape[0]
    # empty slots repeat the last present node (or the ego): zero-length pieces of the polyline
    points = torch.cat([xy.new_zeros(batch, 1, 2), xy], 1)  # (B, F + 1, 2)
    keep = torch.cat([present.new_ones(batch, 1), present], 1)
    index = torch.where(keep, torch.arange(points.shape[1], device=xy.device), 0).cummax(1).values
    points = points.gather(1, index[..., None].expand(-1, -1, 2))
    last, before = points[:, -1], points.gather(1, (index[:, -1:] - 1).clamp_min(0)[..., None].expand(-1, -1, 2))[:, 0]
    tail = last - before
    tail_norm = tail.norm(dim=-1, keepdim=True)
    ahead = torch.tensor([1.0, 0.0], dtype=xy.dtype, device=xy.device).expand_as(tail)
    tail = torch.where(tail_norm > 1e-6, tail / tail_norm.clamp_min(1e-6), ahead)
    points = torch.cat([points, (last + 1e3 * tail)[:, None]], 1)  # (B, F + 2, 2)
    arc = torch.cat([xy.new_zeros(batch, 1), (points[:, 1:] - points[:, :-1]).norm(dim=-1).cumsum(1)], 1)
    wanted = _arc_waypoints(horizon, spacing, xy).expand(batch, horizon).contiguous()  # (B, H)
    hi = torch.searchsorted(arc, wanted).clamp(1, arc.shape[1] - 1)  # (B, H)
    lo = hi - 1
    a0, a1 = arc.gather(1, lo), arc.gather(1, hi)
    t = ((wanted - a0) / (a1 - a0).clamp_min(1e-9)).clamp(0, 1)[..., None]
    p0 = points.gather(1, lo[..., None].expand(-1, -1, 2))
    p1 = points.gather(1, hi[..., None].expand(-1, -1, 2))
    return (p0 + t * (p1 - p0)).to(plan_xy.dtype)
