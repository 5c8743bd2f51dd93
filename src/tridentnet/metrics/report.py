"""What a result table needs beyond the batch means: per-sample values, breakdowns by label, drive-level
bootstrap confidence intervals, the prior's entropy and mode use, and the wrong-side rate on turns."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import torch

from tridentnet.metrics.functional import displacement_errors, drivable_area_compliance

PER_SAMPLE = ("ade_full", "ade_half", "fde", "mde", "dac_full", "dac_half")
TURNS = ("left_turn", "right_turn", "sharp_left_turn", "sharp_right_turn")
WRONG_SIDE_MIN_M = 2.0  # a turn counts for the wrong-side rate when the truth ends this far to one side


def per_sample(pred: torch.Tensor, gt: torch.Tensor, semantic: torch.Tensor,
               resolution: float) -> dict[str, np.ndarray]:
    """ade_full, ade_half, fde, mde (metres), dac_full and dac_half (0/1) per sample, (B,) each; non-finite
    predictions fail all."""
    finite = torch.isfinite(pred).all(-1).all(-1)
    errors = displacement_errors(torch.where(torch.isfinite(pred), pred, torch.zeros_like(pred)), gt)
    dac, dac_half = drivable_area_compliance(pred, semantic, resolution)
    out = {k: torch.where(finite, errors[k], torch.full_like(errors[k], math.inf)).cpu().numpy()
           for k in ("ade_full", "ade_half", "fde", "mde")}
    out["dac_full"] = (dac & finite).cpu().double().numpy()
    out["dac_half"] = (dac_half & finite).cpu().double().numpy()
    out["final_y"] = pred[:, -1, 1].cpu().double().numpy()  # lateral end point, for the wrong-side rate
    return out


def entropy(probabilities: torch.Tensor) -> np.ndarray:
    """Entropy (nats) of each sample's mode distribution (B, K) -> (B,)."""
    p = probabilities.cpu().double().clamp_min(1e-300)
    return (-(p * p.log()).sum(-1)).cpu().numpy()


def wrong_side_rate(final_y: np.ndarray, gt_final_y: np.ndarray, maneuver: np.ndarray) -> tuple[float, int]:
    """Of the turning samples (left/right, sharp or not) whose truth ends >= 2 m to one side, the fraction
    whose prediction ends on the other side; and how many such samples there are."""
    turning = np.isin(maneuver, TURNS) & (np.abs(gt_final_y) >= WRONG_SIDE_MIN_M)
    if not turning.any():
        return math.nan, 0
    wrong = np.sign(final_y[turning]) != np.sign(gt_final_y[turning])
    return float(wrong.mean()), int(turning.sum())


def bootstrap_ci(values: np.ndarray, groups: np.ndarray, draws: int = 1000, level: float = 0.95,
                 seed: int = 0) -> tuple[float, float]:
    """Confidence interval of the mean of ``values`` resampling whole groups (drives) with replacement:
    samples of one drive are not independent, so resampling samples would understate the spread."""
    ids, inverse = np.unique(groups, return_inverse=True)
    sums = np.bincount(inverse, weights=values, minlength=len(ids))
    counts = np.bincount(inverse, minlength=len(ids)).astype(float)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(ids), size=(draws, len(ids)))
    means = sums[picks].sum(1) / counts[picks].sum(1)
    tail = (1.0 - level) / 2
    return float(np.quantile(means, tail)), float(np.quantile(means, 1 - tail))


def turn_fraction(final_y: np.ndarray, gt_final_y: np.ndarray, maneuver: np.ndarray) -> float:
    """On the same turning samples as the wrong-side rate, the median of the prediction's lateral end offset as a
    fraction of the truth's: 1 turns as far as the truth, 0.5 half as far (under-turning), above 1 over-turning."""
    turning = np.isin(maneuver, TURNS) & (np.abs(gt_final_y) >= WRONG_SIDE_MIN_M)
    if not turning.any():
        return math.nan
    return float(np.median(final_y[turning] / gt_final_y[turning]))


def breakdown(values: dict[str, np.ndarray], labels: np.ndarray) -> dict[str, dict[str, float]]:
    """Mean of every per-sample metric within each label, with the label's sample count."""
    rows: dict[str, dict[str, float]] = defaultdict(dict)
    for label in sorted(set(labels.tolist())):
        mask = labels == label
        rows[label]["samples"] = int(mask.sum())
        for name in PER_SAMPLE:
            rows[label][name] = float(values[name][mask].mean())
    return dict(rows)
