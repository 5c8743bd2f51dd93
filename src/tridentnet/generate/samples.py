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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tridentnet.drive.simulator import CLOCK_START, Drive
from tridentnet.frames import crop_affine, map_to_ego, map_to_raster, quaternion_from_yaw
from tridentnet.geometry import GEOMETRY
from tridentnet.osm.ingest import FEATURE_CROSSING, FEATURE_SIGNAL, FEATURE_STOP, RoadMap
from tridentnet.osm.planner import Route
from tridentnet.semantic import save_indexed_png
from tridentnet.world.render import World

MATCH_WINDOW_M = 15.0  # the closest plan node is searched this far along the route from the ego
ROUTE_FILE = "route.json"  # <segment>/route.json: the drive's route, OSM node ids
RASTER_COLOURS = np.array([(0, 0, 0), (255, 255, 255), (0, 255, 0)], np.uint8)  # none, road, route (RGB)


@dataclass(frozen=True)
class SampleConfig:
    traversed: int = GEOMETRY.traversed
    planned: int = GEOMETRY.planned
    max_node_spacing: float = 5.0  # metres between plan nodes; 0 keeps OSM's own spacing ('raw')
    crop_size: int = GEOMETRY.crop_size
    raster_size: int = GEOMETRY.raster_size
    raster_resolution: float = GEOMETRY.raster_resolution
    raster_line_px: int = 8
    horizon_m: float = GEOMETRY.horizon_m  # for the maneuver / junction labels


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
            n = int(math.ceil(gap / spacing - 1e-9))
            for j in range(1, n):
                pts.append(xy[k] + (xy[k + 1] - xy[k]) * j / n)
                feats.append(set())
    return np.array(pts), feats, index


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


def maneuver_label(drive: Drive, i: int, horizon: float) -> str:
    """The maneuver over the next ``horizon`` metres, from the path's turning (not only its end heading):
    lane_following, left_turn / right_turn (>= 25 deg), sharp_left_turn / sharp_right_turn (>= 100 deg),
    u_turn (one turn >= 150 deg), s_bend (turns >= 25 deg to both sides). Several turns to one side (a double
    left) are labelled by the largest."""
    s = drive.path_s
    j = min(int(np.searchsorted(s, s[i] + horizon)), len(s) - 1)
    turns = [t for t in single_turns(drive.heading[i:j + 1], s[i:j + 1]) if abs(t) >= 25]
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


def write_drive(out: Path, road_map: RoadMap, world: World, route: Route, drive: Drive, is_sample: np.ndarray,
                roads: np.ndarray, raster_origin: np.ndarray, config: SampleConfig, labels: list[tuple[str, str]],
                map_warp: np.ndarray | None = None) -> None:
    """Write every frame of a drive to ``out``: graphs/<i>.json for all, and for samples semantic/ and routed/."""
    nodes, feats, index = plan_nodes(road_map, route, config.max_node_spacing)
    # arc position of every plan node along the drive: a route that passes a place twice (a U-turn at a dead
    # end) is never matched to the wrong visit
    nodes_s = np.interp(np.arange(len(nodes)), np.asarray(index), drive.route_s)
    raster = route_raster(road_map, route, raster_origin, roads.shape, config, roads)
    for folder in ("graphs", "semantic", "routed"):
        (out / folder).mkdir(parents=True, exist_ok=True)
    # the route as OSM node ids: what `tridentnet replay` drives again through the online generator
    # (and, for a drive on a stretched copy of the map, the stretch: osm.warp)
    record: dict[str, Any] = {"osm_nodes": [int(n) for n in route.nodes]}
    if map_warp is not None:
        record["map_warp"] = np.asarray(map_warp).tolist()
    (out / ROUTE_FILE).write_text(json.dumps(record))
    for i in range(len(drive.time)):
        graph = plan_graph(nodes, nodes_s, feats, drive.gps[i], float(drive.path_s[i]), config)
        graph.update(_frame_record(road_map, drive, i, bool(is_sample[i]), labels[i]))
        (out / "graphs" / f"{i}.json").write_text(json.dumps(graph))
        if not is_sample[i]:
            continue  # a context frame: its pose serves the targets, the loader reads no image of it
        crop = world.crop(drive.position[i], float(drive.heading[i]), config.crop_size)
        save_indexed_png(out / "semantic" / f"{i}.png", crop)
        m = crop_affine(drive.gps[i], float(drive.imu_heading[i]), config.raster_size, config.raster_resolution,
                        raster_origin, config.raster_resolution)
        plan_img = cv2.warpAffine(raster, m, (config.raster_size, config.raster_size),
                                  flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
        save_indexed_png(out / "routed" / f"{i}.png", plan_img, RASTER_COLOURS)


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
                config: SampleConfig) -> dict[str, Any]:
    """The plan graph of one frame: nodes around the route waypoint closest to the GPS position, relative to it
    and rotated by the route's orientation there. ``s_ego`` (the ego's arc position along the route, in the
    units of ``nodes_s``) picks which stretch of the route is searched, so a route that passes a place twice is
    matched to the right visit. The one code path of the dataset generator and the online generator."""
    near = np.flatnonzero(np.abs(nodes_s - s_ego) <= MATCH_WINDOW_M)
    if len(near) == 0:
        near = np.array([int(np.argmin(np.abs(nodes_s - s_ego)))])
    closest = int(near[np.argmin(np.linalg.norm(nodes[near] - gps, axis=1))])
    heading = route_heading(nodes, nodes_s, closest, s_ego)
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


def _frame_record(road_map: RoadMap, drive: Drive, i: int, is_sample: bool, label: tuple[str, str]) -> dict[str, Any]:
    """Pose (localisation, from which the loader builds targets), speed and the per-sample metadata."""
    loc = drive.localisation[i]
    lat, lon = road_map.frame.to_latlon(drive.gps[i])
    return {
        "pose": [float(loc[0]), float(loc[1]), 0.0, *map(float, quaternion_from_yaw(float(loc[2])))],
        "speed": round(float(drive.speed[i]), 4),
        "timestamp": round(CLOCK_START + float(drive.time[i]), 3),
        "is_sample": is_sample,
        "true_pose": [float(drive.position[i, 0]), float(drive.position[i, 1]), float(drive.heading[i])],
        "gps_latlon": [float(lat), float(lon)],
        "imu_heading": float(drive.imu_heading[i]),
        "maneuver": label[0],
        "junction": label[1],
    }


def drive_labels(road_map: RoadMap, route: Route, drive: Drive, horizon: float) -> list[tuple[str, str]]:
    degree = road_map.degree
    return [(maneuver_label(drive, i, horizon), junction_label(road_map, route, drive.route_s, drive.path_s[i],
                                                              horizon, degree)) for i in range(len(drive.time))]
