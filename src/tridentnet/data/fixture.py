"""A small synthetic dataset in the authors' layout, with known trajectories, for tests and the demo.

Each segment is one drive through a four-way junction of two 7 m roads (two 3.5 m lanes, right-hand
traffic), placed in the map frame with its own rotation: straight through, a left turn (radius 8 m) or a
right turn (radius 5 m). The semantic crop is computed exactly for every pixel from the analytic world
(road, dashed centre lines, zebra crosswalks, 2.5 m sidewalks, vegetation beyond); the plan graph comes
from the road centre lines with coarse (OSM-like) node noise and a traffic signal at the junction.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from tridentnet.data.meta import INCOMPLETE_MARK, META_FILE, Conventions
from tridentnet.files import pool_worker_init
from tridentnet.frames import crop_pixel_centres, ego_to_image, ego_to_map, map_to_ego, quaternion_from_yaw
from tridentnet.geometry import GEOMETRY
from tridentnet.semantic import SemanticClass, ids_to_colors

LANE = 3.5
HALF_ROAD = LANE  # two lanes: road spans +-3.5 m about its centre line
SIDEWALK = 2.5
CROSSWALK = (HALF_ROAD, HALF_ROAD + 3.0)  # zebra band, distance from the junction centre
MANEUVERS = ("straight", "left", "right")
TURN_RADIUS = {"left": 8.0, "right": 5.0}


@dataclass(frozen=True)
class FixtureConfig:
    splits: dict[str, int] = field(default_factory=lambda: {"train": 3, "test": 3})  # segments per split
    arm: float = 45.0  # metres driven before and after the junction
    speed: float = 8.0  # m/s at 10 Hz
    stop_frames: int = 4  # frames standing still before the junction on straight drives (skipped samples)
    wander: float = 0.0  # amplitude (m) of a slow lateral wander within the lane
    node_spacing: float = 5.0  # plan node spacing along the road centre line
    node_noise: float = 0.5  # std (m) of the plan nodes' offset: OSM is coarse
    imu_drift_deg: float = 1.0  # heading drift of the IMU-rotated raster over a segment
    crop_size: int = GEOMETRY.crop_size
    raster_size: int = GEOMETRY.raster_size
    seed: int = 0


def classify(uv: np.ndarray) -> np.ndarray:
    """Class ids (...) of points uv (..., 2) in the junction's local frame (u east, v north)."""
    u, v = np.abs(uv[..., 0]), np.abs(uv[..., 1])
    on_x, on_y = v < HALF_ROAD, u < HALF_ROAD
    ids = np.full(u.shape, int(SemanticClass.VEGETATION), dtype=np.uint8)
    ids[(v < HALF_ROAD + SIDEWALK) | (u < HALF_ROAD + SIDEWALK)] = SemanticClass.SIDEWALK
    ids[on_x | on_y] = SemanticClass.ROAD
    dashed_x = on_x & (v < 0.1) & (u > CROSSWALK[1]) & (np.mod(u, 6.0) < 3.0)
    dashed_y = on_y & (u < 0.1) & (v > CROSSWALK[1]) & (np.mod(v, 6.0) < 3.0)
    ids[dashed_x | dashed_y] = SemanticClass.LANE_MARKING
    zebra_x = on_x & (u > CROSSWALK[0]) & (u < CROSSWALK[1]) & (np.mod(v, 1.0) < 0.5)
    zebra_y = on_y & (v > CROSSWALK[0]) & (v < CROSSWALK[1]) & (np.mod(u, 1.0) < 0.5)
    ids[zebra_x | zebra_y] = SemanticClass.CROSSWALK
    return ids


def lane_path(maneuver: str, arm: float, step: float = 0.05) -> np.ndarray:
    """Dense points (M, 2) of the right-lane centre through the junction, local frame, heading east first."""
    y0 = -LANE / 2
    if maneuver == "straight":
        return np.stack([np.arange(-arm, arm + step, step), np.full(round(2 * arm / step) + 1, y0)], -1)
    r = TURN_RADIUS[maneuver]
    x_exit = LANE / 2 if maneuver == "left" else -LANE / 2
    x0 = x_exit - r
    sign = 1.0 if maneuver == "left" else -1.0
    centre = np.array([x0, y0 + sign * r])
    approach = np.stack([np.arange(-arm, x0, step), np.full(len(np.arange(-arm, x0, step)), y0)], -1)
    angles = np.arange(0.0, math.pi / 2, step / r)
    arc = centre + r * np.stack([np.sin(angles), -sign * np.cos(angles)], -1)
    exit_v = np.arange(centre[1], sign * arm, sign * step)
    exit_ = np.stack([np.full(len(exit_v), x_exit), exit_v], -1)
    return np.concatenate([approach, arc, exit_])


def route_centreline(maneuver: str, arm: float, spacing: float) -> np.ndarray:
    """OSM-like route nodes (N, 2) along road centre lines, local frame, junction node included."""
    back = np.arange(-arm - 30.0, 0.0, spacing)
    approach = np.stack([back, np.zeros(len(back))], -1)
    out = np.arange(0.0, arm + 30.0 + 1e-9, spacing)
    zeros = np.zeros(len(out))
    exit_ = {"straight": np.stack([out, zeros], -1), "left": np.stack([zeros, out], -1),
             "right": np.stack([zeros, -out], -1)}[maneuver]
    return np.concatenate([approach, exit_])


def _resample(path: np.ndarray, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and headings at arc-length positions along a dense path."""
    seg = np.diff(path, axis=0)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    x = np.interp(positions, arc, path[:, 0])
    y = np.interp(positions, arc, path[:, 1])
    heading = np.arctan2(np.gradient(y), np.gradient(x))
    return np.stack([x, y], -1), heading


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def write_segment(out: Path, maneuver: str, world_yaw: float, origin: np.ndarray, config: FixtureConfig,
                  conventions: Conventions, rng: np.random.Generator) -> int:
    """Write one drive; returns its number of frames."""
    path = lane_path(maneuver, config.arm)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    positions = np.arange(0.0, length, config.speed / 10.0)
    local, heading = _resample(path, positions)
    if config.wander:
        normal = np.stack([-np.sin(heading), np.cos(heading)], -1)
        local = local + config.wander * np.sin(positions / 15.0 + rng.uniform(0, 6.3))[:, None] * normal
        heading = np.arctan2(np.gradient(local[:, 1]), np.gradient(local[:, 0]))
    speed = np.full(len(positions), config.speed)
    if maneuver == "straight" and config.stop_frames:
        k = int(np.searchsorted(positions, config.arm - 12.0))
        local = np.insert(local, [k] * config.stop_frames, local[k], axis=0)
        heading = np.insert(heading, [k] * config.stop_frames, heading[k])
        speed = np.insert(speed, [k] * config.stop_frames, 0.0)
    to_map = _rot(world_yaw)
    poses = local @ to_map.T + origin  # (n, 2) map frame
    yaws = heading + world_yaw  # true heading of the crop's forward axis

    nodes_local = route_centreline(maneuver, config.arm, config.node_spacing)
    nodes_map = nodes_local @ to_map.T + origin + rng.normal(0.0, config.node_noise, nodes_local.shape)
    node_ids = [int(1000 + i) for i in range(len(nodes_local))]
    junction = int(np.argmin(np.linalg.norm(nodes_local, axis=1)))
    crossing = [i for i, p in enumerate(nodes_local) if CROSSWALK[0] < np.abs(p).max() < CROSSWALK[1]]
    node_arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(nodes_local, axis=0), axis=1))])
    road_ends = ([[-200.0, 0.0], [200.0, 0.0]], [[0.0, -200.0], [0.0, 200.0]])
    roads_map = [np.array(r) @ to_map.T + origin for r in road_ends]

    centres = crop_pixel_centres(config.crop_size, conventions.resolution).reshape(-1, 2)
    offset = math.radians(conventions.heading_offset_deg)
    sign = -1.0 if conventions.node_frame == "negated" else 1.0
    for folder in ("graphs", "semantic", "routed"):
        (out / folder).mkdir(parents=True, exist_ok=True)
    for j in range(len(poses)):
        p, yaw = poses[j], float(yaws[j])
        # semantic crop: every pixel centre, ego -> map -> junction frame -> class
        pix_map = ego_to_map(centres, p, yaw)
        ids = classify((pix_map - origin) @ to_map).reshape(config.crop_size, config.crop_size)
        Image.fromarray(ids_to_colors(ids, conventions.channel_order)).save(out / "semantic" / f"{j}.png")
        # plan graph: nodes behind the ego's projection on the route are traversed
        ego_local = local[j]
        nearest = int(np.argmin(np.linalg.norm(nodes_local - ego_local, axis=1)))
        along = np.dot(ego_local - nodes_local[nearest], np.array([math.cos(heading[j]), math.sin(heading[j])]))
        s_ego = node_arc[nearest] + along
        rel = map_to_ego(nodes_map, p, yaw)
        graph = {
            "pose": [float(p[0]), float(p[1]), 0.0, *map(float, quaternion_from_yaw(yaw + offset))],
            "speed": float(speed[j]),
            "timestamp": 1.6e9 + j * 0.1,
            "road_network": {"nodes": {str(i): {"pose": [float(sign * r[0]), float(sign * r[1]), 0.0]}
                                       for i, r in zip(node_ids, rel, strict=True)}},
            "traversed_path": [node_ids[i] for i in range(len(node_ids)) if node_arc[i] <= s_ego],
            "planned_path": [node_ids[i] for i in range(len(node_ids)) if node_arc[i] > s_ego],
            "stops": [],
            "signals": [node_ids[junction]],
            "crossings": [node_ids[i] for i in crossing],
            "maneuver": maneuver,
        }
        (out / "graphs" / f"{j}.json").write_text(json.dumps(graph))
        _write_raster(out / "routed" / f"{j}.png", roads_map, nodes_map, p,
                      yaw + math.radians(config.imu_drift_deg) * j / max(1, len(poses) - 1), config, conventions)
    return len(poses)


def _write_raster(path: Path, roads_map: list[np.ndarray], route_map: np.ndarray, position: np.ndarray,
                  imu_yaw: float, config: FixtureConfig, conventions: Conventions) -> None:
    """The baseline's plan raster: roads white, the route green, 8 px thick, rotated by the IMU heading."""
    size, res = config.raster_size, conventions.raster_resolution
    image = Image.new("RGB", (size, size))
    draw = ImageDraw.Draw(image)
    for line, colour in [*((r, (255, 255, 255)) for r in roads_map), (route_map, (0, 255, 0))]:
        rows, cols = ego_to_image(map_to_ego(line, position, imu_yaw), size, res)
        draw.line(list(zip(cols.tolist(), rows.tolist(), strict=True)), fill=colour, width=8)
    array = np.asarray(image)
    Image.fromarray(array[..., ::-1] if conventions.channel_order == "BGR" else array).save(path)


def write_fixture(root: str | Path, config: FixtureConfig | None = None,
                  conventions: Conventions | None = None, write_meta: bool | None = None,
                  workers: int = 0) -> dict[str, int]:
    """Write the fixture dataset to ``root`` (segments in parallel); returns frames per split.

    With the authors' conventions (the default) no meta.json is written, so the loader's defaults are
    exercised; other conventions are recorded in meta.json. The same config gives the same files.
    """
    config = config or FixtureConfig()
    conventions = dataclasses.replace(conventions or Conventions(), crop_size=config.crop_size,
                                      raster_size=config.raster_size)  # the images' sizes are the config's
    root = Path(root)
    rng = np.random.default_rng(config.seed)
    jobs = []
    for split_no, (split, count) in enumerate(config.splits.items()):
        for k in range(count):
            maneuver = MANEUVERS[k % len(MANEUVERS)]
            world_yaw = 0.0 if k < len(MANEUVERS) and split_no == 0 else float(rng.uniform(-math.pi, math.pi))
            origin = np.array([1000.0 * (split_no + 1), 300.0 * k]) + rng.uniform(-50, 50, 2)
            seed = int(rng.integers(2**31))
            jobs.append((split, root / split / f"{k:03d}_{maneuver}", maneuver, world_yaw, origin, seed))
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    frames = dict.fromkeys(config.splits, 0)
    root.mkdir(parents=True, exist_ok=True)
    (root / INCOMPLETE_MARK).write_text("tridentnet dataset fixture is writing this dataset\n")  # readers refuse it
    with ProcessPoolExecutor(max_workers=workers, initializer=pool_worker_init, initargs=(os.getpid(),)) as pool:
        futures = [pool.submit(_write_job, job[1:], config, conventions) for job in jobs]
        for job, future in zip(jobs, futures, strict=True):
            frames[job[0]] += future.result()
    if write_meta if write_meta is not None else conventions != Conventions():
        meta = {"format": "tridentnet", "generator": {"name": "tridentnet.data.fixture", **asdict(config)},
                "conventions": asdict(conventions)}
        (root / META_FILE).write_text(json.dumps(meta, indent=2))
    (root / INCOMPLETE_MARK).unlink()  # complete: only now do readers take it
    return frames


def _write_job(job: tuple, config: FixtureConfig, conventions: Conventions) -> int:
    out, maneuver, world_yaw, origin, seed = job
    return write_segment(out, maneuver, world_yaw, origin, config, conventions, np.random.default_rng(seed))
