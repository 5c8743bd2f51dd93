"""Ground-truth waypoints from a segment's poses (docs/design.md §3): densify at 0.2 m, keep points >= 3 m apart."""

from __future__ import annotations

import numpy as np

from tridentnet.frames import map_to_ego

_EPS = 1e-6
_WINDOW = 512


def densify(positions: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 2) at most ``step`` apart along the polyline of positions (N, 2), and the index (N,) in
    them of every original position."""
    if len(positions) == 1:
        return positions.copy(), np.zeros(1, dtype=np.int64)
    seg = np.diff(positions, axis=0)  # (N-1, 2)
    counts = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / step - 1e-6).astype(np.int64))  # (N-1,)
    starts = np.concatenate([[0], np.cumsum(counts)])  # (N,)
    owner = np.repeat(np.arange(len(seg)), counts)  # (M-1,)
    frac = (np.arange(starts[-1]) - starts[owner]) / counts[owner]
    points = positions[owner] + seg[owner] * frac[:, None]
    return np.concatenate([points, positions[-1:]]), starts


def _next_far_point(points: np.ndarray, start: int, anchor: np.ndarray, spacing: float, step: int) -> int:
    """First index after ``start`` (stepping by +1 or -1) whose point is >= spacing from anchor; -1 if none."""
    i = start
    while True:
        lo, hi = (i + 1, min(len(points), i + 1 + _WINDOW)) if step > 0 else (max(0, i - _WINDOW), i)
        if lo >= hi:
            return -1
        window = points[lo:hi] if step > 0 else points[lo:hi][::-1]
        far = np.linalg.norm(window - anchor, axis=1) >= spacing - _EPS
        if far.any():
            k = int(far.argmax())
            return lo + k if step > 0 else hi - 1 - k
        i = hi - 1 if step > 0 else lo


def future_waypoints(points: np.ndarray, start: int, horizon: int, spacing: float) -> np.ndarray | None:
    """Map-frame waypoints (H, 2): walk the densified points from index ``start`` and keep each point
    >= spacing from the last kept; None when the drive ends first."""
    kept = []
    anchor, i = points[start], start
    for _ in range(horizon):
        i = _next_far_point(points, i, anchor, spacing, +1)
        if i < 0:
            return None
        anchor = points[i]
        kept.append(anchor)
    return np.stack(kept)


def past_point(points: np.ndarray, start: int, spacing: float) -> np.ndarray | None:
    """The map-frame point >= spacing behind ``start`` along the drive, None at a segment's start."""
    i = _next_far_point(points, start, points[start], spacing, -1)
    return None if i < 0 else points[i]


def segment_targets(
    positions: np.ndarray, image_yaw: np.ndarray, horizon: int, spacing: float, step: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Targets of every pose of a segment in its own ego frame.

    positions (N, 2) map frame, image_yaw (N,) heading of the crop's forward axis.
    Returns targets (N, H, 2) (NaN where the horizon is cut short), has_target (N,) bool and the past point
    ``spacing`` behind (N, 2) in the ego frame (NaN at the start).
    """
    points, index = densify(positions, step)
    n = len(positions)
    targets = np.full((n, horizon, 2), np.nan)
    history = np.full((n, 2), np.nan)
    ok = np.zeros(n, dtype=bool)
    for i in range(n):  # once per sample while building the cache, never during training
        future = future_waypoints(points, int(index[i]), horizon, spacing)
        if future is not None:
            targets[i] = map_to_ego(future, positions[i], float(image_yaw[i]))
            ok[i] = True
        past = past_point(points, int(index[i]), spacing)
        if past is not None:
            history[i] = map_to_ego(past[None], positions[i], float(image_yaw[i]))[0]
    return targets, ok, history
