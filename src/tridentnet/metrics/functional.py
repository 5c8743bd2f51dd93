"""Pure, batched metric functions (docs/design.md §5). Every function returns per-sample values in float64, or in
float32 on a device that has no float64 (Apple's MPS; ``devices.wide``); the metric classes sum them in float64.

Shapes: B samples, K modes, H waypoints; trajectories are in metres in the ego frame.
"""

from __future__ import annotations

import math

import torch

from tridentnet.compliance import off_road
from tridentnet.devices import has_float64, wide
from tridentnet.geometry import GEOMETRY


def gaussian_log_prob(y: torch.Tensor, mean: torch.Tensor, cov: torch.Tensor) -> torch.Tensor:
    """log N(y; mean, cov) of bivariate Gaussians; y, mean (..., 2), cov (..., 2, 2) -> (...)."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    det = a * c - b * b
    dx, dy = (y - mean).unbind(-1)
    maha = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
    return -math.log(2.0 * math.pi) - 0.5 * torch.log(det) - 0.5 * maha


def half_horizon(horizon: int) -> int:
    """Waypoints in the 'half' metrics: ceil(H / 2) (5 of 10)."""
    return math.ceil(horizon / 2)


def _check_trajectories(pred: torch.Tensor, gt: torch.Tensor) -> None:
    if pred.shape != gt.shape or pred.dim() != 3 or pred.shape[-1] != 2:
        raise ValueError(f"expected pred and gt of shape (B, H, 2), got {tuple(pred.shape)} and {tuple(gt.shape)}")


def displacement_errors(pred: torch.Tensor, gt: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per-sample ade_full, ade_half, fde, mde (B,) of pred, gt (B, H, 2)."""
    _check_trajectories(pred, gt)
    dist = (wide(pred) - wide(gt)).norm(dim=-1)  # (B, H)
    half = half_horizon(dist.shape[1])
    return {
        "ade_full": dist.mean(-1),
        "ade_half": dist[:, :half].mean(-1),
        "fde": dist[:, -1],
        "mde": dist.amax(-1),
    }


def drivable_area_compliance(
    pred: torch.Tensor, semantic: torch.Tensor, resolution: float = GEOMETRY.resolution
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample compliance (full, half), bool (B,), of pred (B, H, 2) on class-id crops semantic (B, S, S).

    A trajectory is non-compliant when any of its waypoints falls on a sidewalk or vegetation cell of its
    own crop; unknown cells and points outside the crop are not violations. A non-finite waypoint is a
    violation (a NaN lies in no cell, but it is no drivable trajectory either).
    """
    if pred.dim() != 3 or semantic.dim() != 3 or pred.shape[0] != semantic.shape[0]:
        raise ValueError(f"expected pred (B, H, 2) and semantic (B, S, S), got {tuple(pred.shape)}, "
                         f"{tuple(semantic.shape)}")
    violation = off_road(pred, semantic, resolution)  # (B, H)
    half = half_horizon(pred.shape[1])
    return ~violation.any(-1), ~violation[:, :half].any(-1)


def modes_by_probability(probabilities: torch.Tensor) -> torch.Tensor:
    """Mode indices (B, K), most likely first; ties keep the lower index first."""
    return torch.sort(probabilities, dim=-1, descending=True, stable=True).indices


def min_k_errors(
    means: torch.Tensor, probabilities: torch.Tensor, gt: torch.Tensor, k: int
) -> dict[str, torch.Tensor]:
    """minADE_k and minFDE_k (B,) over the k most likely modes; means (B, K, H, 2), probabilities (B, K)."""
    order = modes_by_probability(probabilities)[:, :k]  # (B, k)
    chosen = wide(means).gather(1, order[..., None, None].expand(-1, -1, *means.shape[2:]))  # (B, k, H, 2)
    dist = (chosen - wide(gt)[:, None]).norm(dim=-1)  # (B, k, H)
    return {"min_ade": dist.mean(-1).amin(-1), "min_fde": dist[..., -1].amin(-1)}


def mixture_nll(
    means: torch.Tensor, covariances: torch.Tensor, probabilities: torch.Tensor, gt: torch.Tensor
) -> torch.Tensor:
    """-log p(y | m) (B,) of the whole trajectory under the K-mode mixture, nats:
    -logsumexp_z [log p(z | m) + sum_t log N(y_t; mu_zt, Sigma_zt)]."""
    log_n = gaussian_log_prob(wide(gt)[:, None], wide(means), wide(covariances))  # (B, K, H)
    tiny = 1e-300 if has_float64(probabilities.device) else 1e-38
    log_p = wide(probabilities).clamp_min(tiny).log()  # (B, K)
    return -torch.logsumexp(log_p + log_n.sum(-1), dim=-1)
