"""Samples of a drive, built as the paper builds them, and written in the authors' layout.

Per frame: the plan graph from the route waypoint closest to the GPS position (20 traversed, 20 planned,
positions relative to the GPS position rotated by the route's own heading there), the 400x400 semantic crop at
the true pose, the 200x200 route raster rotated by the IMU heading (the baseline), the localisation pose (the
loader builds the ground truth from these), and metadata (timestamp, true pose, GPS lat/lon, IMU heading,
maneuver and junction labels).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import cv2
import numpy as np

from tridentnet.clock import CLOCK_START
from tridentnet.data.layout import SEMANTIC_TRUE
from tridentnet.drive.perception import (
    PerceptionConfig,
    crop_centre,
    perceived_crop,
    sample_rng,
    view_positions,
    window_size,
)
from tridentnet.drive.simulator import Drive
from tridentnet.errors import TridentError
from tridentnet.frames import crop_affine, map_to_ego, map_to_raster, quaternion_from_yaw
from tridentnet.geometry import GEOMETRY
from tridentnet.osm.ingest import FEATURE_CROSSING, FEATURE_SIGNAL, FEATURE_STOP, RoadMap
from tridentnet.osm.planner import Route
from tridentnet.semantic import save_indexed_png
from tridentnet.world.render import World

MATCH_WINDOW_M = 15.0  # the closest plan node is searched this far along the route from the ego
TRACK_WINDOW_M = 30.0  # a GPS fix is projected onto the route this far along it from the last one
AGAINST_M = 20.0  # metres a route segment pointing against the car's heading counts farther when tracking
COURSE_BASE_M = 5.0  # the GPS course: the direction from the last fix at least this far back to this one
ROUTE_FILE = "route.json"  # <segment>/route.json: the drive's route, OSM node ids
RASTER_COLOURS = np.array([(0, 0, 0), (255, 255, 255), (0, 255, 0)], np.uint8)  # none, road, route (RGB)


class SemanticSource(Protocol):
    """Anything that gives the class-id crop around a pose: a generated ``World``, a ``SemanticRaster``."""

    @property
    def resolution(self) -> float: ...  # metres a pixel

    def crop(self, position: np.ndarray, yaw: float, size: int = GEOMETRY.crop_size,
             resolution: float | None = None) -> np.ndarray: ...


@dataclass(frozen=True)
class SampleConfig:
    traversed: int = GEOMETRY.traversed  # plan nodes behind the car
    planned: int = GEOMETRY.planned  # plan nodes ahead of it
    max_node_spacing: float = 5.0  # metres between plan nodes; 0 keeps OSM's own spacing ('raw')
    crop_size: int = GEOMETRY.crop_size  # the semantic crop's side, pixels
    raster_size: int = GEOMETRY.raster_size  # the plan raster's side, pixels
    raster_resolution: float = GEOMETRY.raster_resolution  # the plan raster's metres a pixel
    raster_line_px: int = 8  # the width of the plan raster's roads and route, pixels
    horizon_m: float = GEOMETRY.horizon_m  # for the maneuver / junction labels
    # the study's ablations of the two plans' headings: the baseline's raster turned by the drifting IMU's (the
    # paper's) or the true heading; the plan graph turned by the route's own heading at its matched waypoint
    # (the paper's) or by the GPS course (``gps_course``)
    raster_heading: Literal["imu", "true"] = "imu"
    plan_heading: Literal["route", "course"] = "route"  # the plan graph turned by the route's heading or the GPS course
    # how far the car's map (its plan graph and plan raster) lies from the true world, as a multiple of the
    # world's own displacement from OSM (WorldConfig.displacement_rms): 1, the map is OSM (the default); 0, a
    # perfect map; 3, OSM's error three times over. The drives, the world and the crops stay as they are
    map_error_scale: float = 1.0
    # the share of OSM's ways missing from the car's map (its plan raster's roads; drawn per map variant). The
    # route is never among them: the car's route comes from its map. The plan graph holds only the route's
    # nodes, so only the baseline's raster loses anything
    missing_ways: float = 0.0  # the share of OSM's ways missing from the car's map (its plan raster's roads)
    # the semantic crop as the car perceives it (drive.perception): the model reads the perceived crop
    # (semantic/), the true one is kept beside it (semantic_true/) and DAC is scored on it
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)  # the crop as the car perceives it


def plan_nodes(road_map: RoadMap, route: Route, spacing: float) -> tuple[np.ndarray, list[set[str]], list[int]]:
    """Route nodes (N, 2) in OSM coordinates densified to <= spacing metres, their features, and the index of
    each original OSM node among them."""
    pts: list[np.ndarray] = []
    feats: list[set[str]] = []
    index: list[int] = []
    xy = route.xy
    for k in range(len(route.nodes)):
        index.append(len(pts))
        pts.append(xy[k])
        feats.append(set(road_map.features.get(route.nodes[k], set())))
        if k + 1 < len(route.nodes) and spacing > 0:
            gap = float(np.linalg.norm(xy[k + 1] - xy[k]))
            n = math.ceil(gap / spacing - 1e-9)
            for j in range(1, n):
                pts.append(xy[k] + (xy[k + 1] - xy[k]) * j / n)
                feats.append(set())
    return np.array(pts), feats, index


@dataclass(frozen=True)
class RoutePlan:
    """A route's plan nodes, as every frame's plan graph is cut from them: positions (N, 2) in the map frame,
    their features, the index of each OSM route node among them, and their arc positions (N,) along the drive
    (any units the ego's own arc position uses: the simulated path's metres, or the route polyline's)."""

    nodes: np.ndarray
    feats: list[set[str]]
    index: list[int]
    s: np.ndarray

    @classmethod
    def along(cls, road_map: RoadMap, route: Route, spacing: float) -> RoutePlan:
        """Plan nodes with their arc positions along the route polyline itself (what the online generator and
        a recorded drive know; a simulated drive has its path's own, see ``write_drive``)."""
        nodes, feats, index = plan_nodes(road_map, route, spacing)
        steps = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
        return cls(nodes, feats, index, np.concatenate([[0.0], np.cumsum(steps)]))

    def track(self, gps: np.ndarray, heading: float | None, near_s: float | None,
              window: float = TRACK_WINDOW_M) -> tuple[float, float]:
        """(arc position, distance to the route) of a GPS fix: its projection on the route's segments, searched
        within ``window`` of ``near_s`` (everywhere when None, or when nothing is that near). A segment that
        runs against the car's ``heading`` (rad) counts AGAINST_M farther: where the route passes a place twice
        (into a dead end and out again) the fix is on the leg the car is driving."""
        if len(self.nodes) < 2:
            return float(self.s[0]), float(np.linalg.norm(self.nodes[0] - gps))
        near = np.arange(len(self.nodes) - 1)
        if near_s is not None:
            inside = np.abs(self.s[:-1] - near_s) <= window
            near = np.flatnonzero(inside) if inside.any() else near
        a, b = self.nodes[near], self.nodes[near + 1]
        ab = b - a
        t = np.clip(((gps - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        dist = np.linalg.norm(a + t[:, None] * ab - gps, axis=1)
        score = dist
        if heading is not None:
            against = ab[:, 0] * math.cos(heading) + ab[:, 1] * math.sin(heading) < 0
            score = dist + AGAINST_M * against
        best = int(np.argmin(score))
        return float(self.s[near[best]] + t[best] * (self.s[near[best] + 1] - self.s[near[best]])), float(dist[best])

    def track_all(self, gps: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """The arc positions (T,) of a drive's fixes (T, 2), each searched around the last (``track``)."""
        s = np.zeros(len(gps))
        last: float | None = None
        for i in range(len(gps)):
            last = s[i] = self.track(gps[i], float(heading[i]), last)[0]
        return s

    def graph(self, gps: np.ndarray, s_ego: float, config: SampleConfig,
              heading: float | None = None) -> dict[str, Any]:
        return plan_graph(self.nodes, self.s, self.feats, gps, s_ego, config, heading)


def gps_course(gps: np.ndarray, base: float = COURSE_BASE_M) -> np.ndarray:
    """The course (T,) rad of a drive's GPS fixes (T, 2), as a car knows it online: the direction from the latest
    earlier fix at least ``base`` metres away to each fix (held while standing; the first such direction before
    the car has moved that far)."""
    course = np.full(len(gps), np.nan)
    j = 0
    for i in range(len(gps)):
        while j + 1 < i and np.linalg.norm(gps[i] - gps[j + 1]) >= base:
            j += 1  # the latest earlier fix still ``base`` away (fixes only get farther behind a moving car)
        step = gps[i] - gps[j]
        if np.linalg.norm(step) >= base:
            course[i] = math.atan2(float(step[1]), float(step[0]))
        elif i > 0:
            course[i] = course[i - 1]
    known = np.flatnonzero(np.isfinite(course))
    course[:known[0] if len(known) else len(course)] = course[known[0]] if len(known) else 0.0
    return course


def raster_grid(road_map: RoadMap, margin: float, resolution: float) -> tuple[np.ndarray, tuple[int, int]]:
    """The north-up grid of a map's route rasters: the map-frame (x, y) of its top-left corner and its shape,
    covering the roads' bounding box and ``margin`` metres around (the world's own margin)."""
    lo, hi = road_map.bounds()
    origin = np.array([lo[0] - margin, hi[1] + margin])
    shape = (math.ceil((hi[1] - lo[1] + 2 * margin) / resolution),
             math.ceil((hi[0] - lo[0] + 2 * margin) / resolution))
    return origin, shape


def route_raster(road_map: RoadMap, route: Route, origin: np.ndarray, shape: tuple[int, int],
                 config: SampleConfig, roads: np.ndarray) -> np.ndarray:
    """North-up label raster of the OSM roads (1) with this route (2) over them, at the raster resolution."""
    raster = roads.copy()
    pts = map_to_raster(route.xy, origin, config.raster_resolution)
    cv2.polylines(raster, [np.round(pts * 4).astype(np.int32)], False, 2, config.raster_line_px, cv2.LINE_8, 2)
    return raster


def road_raster(road_map: RoadMap, origin: np.ndarray, shape: tuple[int, int], config: SampleConfig) -> np.ndarray:
    raster = np.zeros(shape, np.uint8)
    for way in road_map.ways:
        pts = map_to_raster(road_map.node_xy(way.nodes), origin, config.raster_resolution)
        cv2.polylines(raster, [np.round(pts * 4).astype(np.int32)], False, 1, config.raster_line_px, cv2.LINE_8, 2)
    return raster


class RasterPlans:
    """The raster baseline's plan input for any route, as the dataset generator draws it: the map's road raster
    drawn once, the route over it drawn once a route (the last route's raster kept), cut at the GPS fix and
    turned by the IMU heading (``raster_crop``). The one code path of the study's re-routed plans, the online
    generator and the fast paths' check inputs."""

    def __init__(self, road_map: RoadMap, config: SampleConfig, margin: float) -> None:
        self.map, self.config = road_map, config
        self.origin, shape = raster_grid(road_map, margin, config.raster_resolution)
        self.roads = road_raster(road_map, self.origin, shape, config)
        self._route: tuple[int, ...] = ()
        self._raster = self.roads

    def __call__(self, route: Route, gps: np.ndarray, yaw: float) -> np.ndarray:
        """(3, R, R) uint8 RGB, as the dataset's routed/ images are read (``data.layout.read_routed``)."""
        nodes = tuple(int(n) for n in route.nodes)
        if nodes != self._route:
            self._raster = route_raster(self.map, route, self.origin, self.roads.shape, self.config, self.roads)
            self._route = nodes
        labels = raster_crop(self._raster, self.origin, np.asarray(gps, np.float64), float(yaw), self.config)
        return np.ascontiguousarray(RASTER_COLOURS[labels].transpose(2, 0, 1))


TURN_CURVATURE = 1.0 / 60.0  # 1/m: the path is turning where it bends tighter than this
TURN_GAP_M = 4.0  # turning stretches of one side closer than this along the path are one turn


def single_turns(heading: np.ndarray, s: np.ndarray) -> list[float]:
    """The separate turns (signed degrees, left > 0) of a path given its heading (rad) at arc positions s:
    stretches of one turning side, bending tighter than TURN_CURVATURE, merged across short straight gaps."""
    dtheta = np.diff(heading)
    ds = np.maximum(np.diff(s), 1e-9)
    side = np.where(np.abs(dtheta / ds) > TURN_CURVATURE, np.sign(dtheta), 0.0)
    turns: list[list[float]] = []  # [sign, angle, end s]
    for k in np.flatnonzero(side):
        if turns and turns[-1][0] == side[k] and s[k] - turns[-1][2] <= TURN_GAP_M:
            turns[-1][1] += dtheta[k]
            turns[-1][2] = s[k + 1]
        else:
            turns.append([side[k], dtheta[k], s[k + 1]])
    return [math.degrees(t[1]) for t in turns]


def maneuver_label(path_s: np.ndarray, heading: np.ndarray, i: int, horizon: float) -> str:
    """The maneuver over the next ``horizon`` metres of a path (frames' arc positions (T,) and unwrapped
    headings (T,) rad), from its turning (not only its end heading):
    lane_following, left_turn / right_turn (>= 25 deg), sharp_left_turn / sharp_right_turn (>= 100 deg),
    u_turn (one turn >= 150 deg), s_bend (turns >= 25 deg to both sides). Several turns to one side (a double
    left) are labelled by the largest."""
    s = path_s
    j = min(int(np.searchsorted(s, s[i] + horizon)), len(s) - 1)
    turns = [t for t in single_turns(heading[i:j + 1], s[i:j + 1]) if abs(t) >= 25]
    if not turns:
        return "lane_following"
    if min(turns) < 0 < max(turns):
        return "s_bend"
    turn = max(turns, key=abs)
    side = "left" if turn > 0 else "right"
    if abs(turn) >= 150:
        return "u_turn"
    if abs(turn) >= 100:
        return f"sharp_{side}_turn"
    return f"{side}_turn"


def junction_label(road_map: RoadMap, route: Route, route_s: np.ndarray, s_now: float, horizon: float,
                   degree: dict[int, int]) -> str:
    """three_way / four_way when the route passes such a junction in the next ``horizon`` metres, else none."""
    ahead = [route.nodes[k] for k in np.flatnonzero((route_s > s_now - 3.0) & (route_s <= s_now + horizon))]
    best = max((degree.get(n, 0) for n in ahead), default=0)
    return "four_way" if best >= 4 else "three_way" if best == 3 else "none"


@dataclass
class Frames:
    """The frames of one drive as its samples need them, whatever recorded them (the simulator, a car)."""

    time: np.ndarray  # (T,) UNIX seconds
    crop_pose: np.ndarray  # (T, 3) x, y, yaw where the semantic map is cropped
    localisation: np.ndarray  # (T, 3) x, y, yaw the loader builds the targets from
    gps: np.ndarray  # (T, 2) where the plan is matched (map frame)
    imu_heading: np.ndarray  # (T,) rad: the baseline's route raster is turned by it
    speed: np.ndarray  # (T,) m/s
    true_pose: np.ndarray | None = None  # (T, 3) where the car really was: simulated drives only

    @classmethod
    def of_drive(cls, drive: Drive) -> Frames:
        """A simulated drive's frames, cropped at the true pose."""
        true_pose = np.column_stack([drive.position, drive.heading])
        return cls(time=CLOCK_START + drive.time, crop_pose=true_pose, localisation=drive.localisation, gps=drive.gps,
                   imu_heading=drive.imu_heading, speed=drive.speed, true_pose=true_pose)


def write_drive(out: Path, road_map: RoadMap, world: World, route: Route, drive: Drive, is_sample: np.ndarray,
                roads: np.ndarray, raster_origin: np.ndarray, config: SampleConfig, labels: list[tuple[str, str]],
                map_warp: np.ndarray | None = None) -> None:
    """Write every frame of a simulated drive to ``out`` (``write_frames``)."""
    plan = RoutePlan.along(road_map, route, config.max_node_spacing)
    write_frames(out, road_map, world, route, plan, Frames.of_drive(drive), is_sample, roads, raster_origin,
                 config, labels, route_extra=None if map_warp is None else {"map_warp": np.asarray(map_warp).tolist()})


def write_frames(out: Path, road_map: RoadMap, semantic: SemanticSource, route: Route, plan: RoutePlan,
                 frames: Frames, is_sample: np.ndarray, roads: np.ndarray, raster_origin: np.ndarray,
                 config: SampleConfig, labels: list[tuple[str, str]], *, s: np.ndarray | None = None,
                 route_extra: dict[str, Any] | None = None) -> None:
    """Write every frame to ``out``: graphs/<i>.json for all, and for samples semantic/ and routed/. The one
    writer of generated and recorded drives. ``s``: the frames' arc positions along the route where the caller
    has tracked them already (``plan.track_all``), else tracked here."""
    raster = route_raster(road_map, route, raster_origin, roads.shape, config, roads)
    perceive = not config.perception.perfect
    for folder in ("graphs", "semantic", "routed", *((SEMANTIC_TRUE,) if perceive else ())):
        (out / folder).mkdir(parents=True, exist_ok=True)
    # the route as OSM node ids: what `tridentnet replay` drives again through the online generator
    # (and, for a drive on a stretched copy of the map, the stretch: osm.warp)
    record: dict[str, Any] = {"osm_nodes": [int(n) for n in route.nodes], **(route_extra or {})}
    (out / ROUTE_FILE).write_text(json.dumps(record))
    # where along the route each frame is: its GPS fix tracked along the route, as the online generator does
    if s is None:
        s = plan.track_all(frames.gps, frames.localisation[:, 2])
    course = gps_course(frames.gps) if config.plan_heading == "course" else None
    if config.raster_heading == "imu":
        raster_yaw = frames.imu_heading
    elif frames.true_pose is None:
        raise TridentError("raster_heading true: a recorded drive has no true heading (simulated drives only)")
    else:
        raster_yaw = frames.true_pose[:, 2]
    for i in range(len(frames.time)):
        graph = plan.graph(frames.gps[i], float(s[i]), config, None if course is None else float(course[i]))
        graph.update(_frame_record(road_map, frames, i, bool(is_sample[i]), labels[i]))
        (out / "graphs" / f"{i}.json").write_text(json.dumps(graph))
        if not is_sample[i]:
            continue  # a context frame: its pose serves the targets, the loader reads no image of it
        pose = frames.crop_pose[i]
        if perceive:  # the true crop for scoring, the perceived one for the model
            window = semantic.crop(pose[:2], float(pose[2]), window_size(config.crop_size))
            save_indexed_png(out / SEMANTIC_TRUE / f"{i}.png", crop_centre(window, config.crop_size))
            crop = perceived_crop(window, semantic.resolution, pose, view_positions(frames.crop_pose, frames.time, i,
                                  config.perception), config.crop_size, config.perception,
                                  sample_rng(config.perception, out.name, i))
        else:
            crop = semantic.crop(pose[:2], float(pose[2]), config.crop_size)
        save_indexed_png(out / "semantic" / f"{i}.png", crop)
        plan_img = raster_crop(raster, raster_origin, frames.gps[i], float(raster_yaw[i]), config)
        save_indexed_png(out / "routed" / f"{i}.png", plan_img, RASTER_COLOURS)


def raster_crop(raster: np.ndarray, origin: np.ndarray, gps: np.ndarray, imu_heading: float,
                config: SampleConfig) -> np.ndarray:
    """The baseline's plan input (R, R) labels: a map's route raster (``route_raster``) cut at the GPS position
    and turned by the IMU heading, as the car would."""
    m = crop_affine(gps, imu_heading, config.raster_size, config.raster_resolution, origin, config.raster_resolution)
    return cv2.warpAffine(raster, m, (config.raster_size, config.raster_size),
                          flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)


def route_heading(nodes: np.ndarray, nodes_s: np.ndarray, k: int, s_ego: float) -> float:
    """The route's heading (rad) at plan node k: its tangent (from the neighbours' chord), except where the route
    turns back on itself (a U-turn at a dead end, whose neighbours coincide): there, the direction of the leg
    the ego is on (arriving before the node, leaving after it)."""
    a, b = max(0, k - 1), min(len(nodes) - 1, k + 1)
    incoming, outgoing = nodes[k] - nodes[a], nodes[b] - nodes[k]
    chord = nodes[b] - nodes[a]
    legs = float(np.linalg.norm(incoming) + np.linalg.norm(outgoing))
    if legs > 0 and np.linalg.norm(chord) < 0.5 * legs:  # reversal: the chord is no tangent
        leg = incoming if (s_ego <= nodes_s[k] and a < k) or b == k else outgoing
        return math.atan2(float(leg[1]), float(leg[0]))
    return math.atan2(float(chord[1]), float(chord[0]))


def plan_graph(nodes: np.ndarray, nodes_s: np.ndarray, feats: list[set[str]], gps: np.ndarray, s_ego: float,
                config: SampleConfig, heading: float | None = None) -> dict[str, Any]:
    """The plan graph of one frame: nodes around the route waypoint closest to the GPS position, relative to it
    and rotated by the route's orientation there (or by ``heading``, rad, where given: the GPS course
    ablation). ``s_ego`` (the ego's arc position along the route, in the units of ``nodes_s``) picks which
    stretch of the route is searched, so a route that passes a place twice is matched to the right visit. The
    one code path of the dataset generator and the online generator."""
    near = np.flatnonzero(np.abs(nodes_s - s_ego) <= MATCH_WINDOW_M)
    if len(near) == 0:
        near = np.array([int(np.argmin(np.abs(nodes_s - s_ego)))])
    closest = int(near[np.argmin(np.linalg.norm(nodes[near] - gps, axis=1))])
    heading = route_heading(nodes, nodes_s, closest, s_ego) if heading is None else heading
    past = list(range(max(0, closest - config.traversed + 1), closest + 1))
    future = list(range(closest + 1, min(len(nodes), closest + 1 + config.planned)))
    ids = past + future
    rel = map_to_ego(nodes[ids], gps, heading)
    return {
        "road_network": {"nodes": {str(k): {"pose": [round(float(p[0]), 4), round(float(p[1]), 4), 0.0]}
                                   for k, p in zip(ids, rel, strict=True)}},
        "traversed_path": past,
        "planned_path": future,
        "stops": [k for k in ids if FEATURE_STOP in feats[k]],
        "signals": [k for k in ids if FEATURE_SIGNAL in feats[k]],
        "crossings": [k for k in ids if FEATURE_CROSSING in feats[k]],
    }


def _frame_record(road_map: RoadMap, frames: Frames, i: int, is_sample: bool,
                  label: tuple[str, str]) -> dict[str, Any]:
    """Pose (localisation, from which the loader builds targets), speed and the per-sample metadata."""
    loc = frames.localisation[i]
    lat, lon = road_map.frame.to_latlon(frames.gps[i])
    record: dict[str, Any] = {
        "pose": [float(loc[0]), float(loc[1]), 0.0, *map(float, quaternion_from_yaw(float(loc[2])))],
        "speed": round(float(frames.speed[i]), 4),
        "timestamp": round(float(frames.time[i]), 3),
        "is_sample": is_sample,
    }
    if frames.true_pose is not None:
        record["true_pose"] = [float(v) for v in frames.true_pose[i]]
    record.update({
        "gps_latlon": [float(lat), float(lon)],
        "imu_heading": float(frames.imu_heading[i]),
        "maneuver": label[0],
        "junction": label[1],
    })
    return record


def drive_labels(road_map: RoadMap, route: Route, drive: Drive, horizon: float) -> list[tuple[str, str]]:
    return path_labels(road_map, route, drive.route_s, drive.path_s, drive.path_s, drive.heading, horizon)


def path_labels(road_map: RoadMap, route: Route, route_s: np.ndarray, ego_s: np.ndarray, path_s: np.ndarray,
                heading: np.ndarray, horizon: float) -> list[tuple[str, str]]:
    """(maneuver, junction) of every frame of a path: the junction from the arc positions of the route's OSM
    nodes (N,) and of the ego (T,) along the route (one unit), the maneuver from the frames' arc positions along
    their own path (T,) and their unwrapped headings (T,)."""
    degree = road_map.degree
    return [(maneuver_label(path_s, heading, i, horizon),
             junction_label(road_map, route, route_s, ego_s[i], horizon, degree)) for i in range(len(path_s))]
