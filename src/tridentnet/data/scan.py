"""Pass 1 over a split: read every sample's JSON, build targets and plan arrays, decide what is kept."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tridentnet.data.config import LoaderConfig
from tridentnet.data.layout import Segment, read_graph
from tridentnet.data.meta import Conventions
from tridentnet.data.plan import plan_from_graph
from tridentnet.data.targets import segment_targets
from tridentnet.errors import TridentError
from tridentnet.frames import yaw_from_quaternion


@dataclass
class SplitScan:
    """The kept samples of a split (N rows) and what was skipped."""

    segments: list[str] = field(default_factory=list)
    segment: list[int] = field(default_factory=list)  # (N,) index into segments
    sample: list[int] = field(default_factory=list)  # (N,) j within the segment
    target: list[np.ndarray] = field(default_factory=list)  # (N,) of (H, 2)
    history: list[np.ndarray] = field(default_factory=list)  # (N,) of (2,)
    plan_xy: list[np.ndarray] = field(default_factory=list)  # (N,) of (P + F, 2)
    plan_flags: list[np.ndarray] = field(default_factory=list)  # (N,) of (P + F,)
    pose: list[np.ndarray] = field(default_factory=list)  # (N,) of (x, y, yaw)
    timestamp: list[float] = field(default_factory=list)
    maneuver: list[str] = field(default_factory=list)  # (N,) the sample's label, "" when the data has none
    junction: list[str] = field(default_factory=list)
    skipped_slow: int = 0
    skipped_short: int = 0
    context: int = 0  # frames marked "is_sample": false: poses for the targets, not samples
    has_routed: bool = True

    @property
    def samples(self) -> int:
        return len(self.sample)

    @property
    def skipped(self) -> int:
        return self.skipped_slow + self.skipped_short


def scan_segments(segments: list[Segment], conventions: Conventions, config: LoaderConfig) -> SplitScan:
    """Read every sample's JSON of the segments; malformed samples raise a TridentError naming the segment."""
    scan = SplitScan()
    scan.has_routed = bool(segments) and all(s.has_routed for s in segments)
    offset = math.radians(conventions.heading_offset_deg)
    for seg_id, segment in enumerate(segments):
        scan.segments.append(segment.name)
        try:
            _scan_segment(scan, seg_id, segment, offset, conventions, config)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError) as err:
            raise TridentError(f"{segment.path}: malformed sample ({type(err).__name__}: {err})") from err
    return scan


def _scan_segment(scan: SplitScan, seg_id: int, segment: Segment, offset: float, conventions: Conventions,
                  config: LoaderConfig) -> None:
    if not segment.indices:
        return
    graphs = [read_graph(segment.graph_path(j)) for j in segment.indices]  # drive order
    poses = np.array([g["pose"][:7] for g in graphs], dtype=np.float64)  # (n, 7)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise ValueError("pose must be [x, y, z, qx, qy, qz, qw]")
    speed = np.array([float(g.get("speed", math.inf)) for g in graphs])  # no speed: moving
    for i, g in enumerate(graphs):  # one NaN would poison the targets of every sample near it
        if not np.isfinite(poses[i]).all() or ("speed" in g and not math.isfinite(speed[i])):
            raise TridentError(f"{segment.graph_path(segment.indices[i])}: non-finite pose or speed")
    image_yaw = yaw_from_quaternion(poses[:, 3:7]) - offset
    targets, ok, history = segment_targets(
        poses[:, :2], image_yaw, config.horizon, config.spacing, config.densify
    )
    context = np.array([g.get("is_sample", True) is False for g in graphs])
    slow = (speed <= config.min_speed) & ~context
    scan.context += int(context.sum())
    scan.skipped_slow += int(slow.sum())
    scan.skipped_short += int((~slow & ~ok & ~context).sum())
    for i in map(int, np.flatnonzero(~slow & ok & ~context)):
        xy, flags = plan_from_graph(graphs[i], config.traversed, config.planned, conventions.node_frame)
        if not np.isfinite(xy).all():
            raise TridentError(f"{segment.graph_path(segment.indices[i])}: a plan node with a non-finite position")
        if not flags.any():  # a plan-conditioned model cannot use a sample without a plan
            raise TridentError(f"{segment.graph_path(segment.indices[i])}: no plan: none of its traversed_path / "
                               "planned_path ids is in road_network.nodes")
        scan.segment.append(seg_id)
        scan.sample.append(segment.indices[i])
        scan.target.append(targets[i])
        scan.history.append(history[i])
        scan.plan_xy.append(xy)
        scan.plan_flags.append(flags)
        scan.pose.append(np.array([poses[i, 0], poses[i, 1], image_yaw[i]]))
        scan.timestamp.append(float(graphs[i].get("timestamp", math.nan)))
        scan.maneuver.append(str(graphs[i].get("maneuver", "")))
        scan.junction.append(str(graphs[i].get("junction", "")))
