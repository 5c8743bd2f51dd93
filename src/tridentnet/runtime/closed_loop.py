"""Closed loop: a policy drives the simulated car along a route, and the drive is scored in the true world.

At 10 Hz the car's sensors (GPS, IMU, localisation, with the simulator's own error models,
``drive.config.DriveConfig``) feed the online generator's inputs (``OnlineGenerator.inputs``: the plan graph,
the semantic crop, the plan raster); the policy answers with a path in the ego frame (x forward, y left); a
pure-pursuit controller steers along it and a kinematic bicycle model moves the car (docs/design.md, "Closed
loop"). The model only steers: the speed comes from the rules the simulator's expert drives by (the speed limit of
the road, the curvature ahead, stops at stop signs and at the same red signals the expert met), so a policy is
judged on its path alone.

A drive ends on arrival, on a timeout, or when the car has been off the drivable area for too long or too far.
The score is read from the true world (the world's own class raster, the route's true geometry, the expert's
drive), never from what the policy was given.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from tridentnet.api import Model, Sample
from tridentnet.drive.config import DriveConfig
from tridentnet.drive.simulator import Drive, lane_path, simulate, speed_profile
from tridentnet.errors import TridentError
from tridentnet.frames import ego_to_map
from tridentnet.generate.samples import SampleConfig
from tridentnet.metrics.report import bootstrap_ci
from tridentnet.models.selection import select_modes
from tridentnet.osm.ingest import RoadMap
from tridentnet.osm.planner import Route
from tridentnet.runtime.online import OnlineConfig, OnlineGenerator, SemanticSource
from tridentnet.semantic import DRIVABLE, NON_COMPLIANT
from tridentnet.world.geometry import arc_length
from tridentnet.world.render import World


@dataclass
class Observation:
    """What the car knows at a step: its sensors, the model's inputs built from them, its own speed and steering,
    and the route it was given (never the true pose or the true world)."""

    sample: Sample  # the online generator's input: plan graph, semantic crop (at the localisation pose), raster
    pose: np.ndarray  # (3,) localisation x, y, yaw, map frame
    gps: np.ndarray  # (2,) map frame
    imu_heading: float
    speed: float  # m/s, the car's own
    steer: float  # rad, the car's own road-wheel angle
    route_ahead: np.ndarray  # (N, 2) the route's plan nodes from the GPS match on, map frame

    def to_ego(self, points: np.ndarray, by_imu: bool = False) -> np.ndarray:
        """Map-frame points (N, 2) in the ego frame: placed by GPS and turned by the IMU heading (``by_imu``),
        or by the localisation pose."""
        origin, yaw = (self.gps, self.imu_heading) if by_imu else (self.pose[:2], float(self.pose[2]))
        c, s = math.cos(yaw), math.sin(yaw)
        d = np.asarray(points, np.float64) - origin
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


# a policy: an observation -> a path (N, 2) in the ego frame (x forward, y left), metres, from near the car on
Policy = Callable[[Observation], np.ndarray]


@dataclass(frozen=True)
class VehicleConfig:
    """A mid-size passenger car (kinematic bicycle model, the rear axle its reference point)."""

    wheelbase_m: float = 2.7
    length_m: float = 4.6
    width_m: float = 1.85
    rear_overhang_m: float = 0.95  # the rear axle to the rear bumper
    max_steer_rad: float = math.radians(35.0)  # road wheels
    max_steer_rate_rad_s: float = math.radians(40.0)
    max_accel: float = 2.0  # m/s^2
    max_decel: float = 4.0


@dataclass(frozen=True)
class ClosedLoopConfig:
    rate_hz: float = 10.0
    substeps: int = 5  # integration steps of the bicycle model per control step
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)  # the speed rules and the sensors' errors
    # pure pursuit (Coulter 1992): the goal point this far along the path: gain x speed + base, clipped
    lookahead_gain_s: float = 0.6
    lookahead_base_m: float = 3.0
    lookahead_max_m: float = 15.0
    arrive_m: float = 5.0  # the route's end reached within this distance (along the expert's path)
    timeout_factor: float = 1.5  # the drive ends after this x the expert's time, plus timeout_extra_s
    timeout_extra_s: float = 20.0
    off_end_m: float = 15.0  # the drive ends after this far (or off_end_s this long) off the drivable area
    off_end_s: float = 5.0
    wrong_side_margin_m: float = 0.5  # the car's centre this far left of a two-way road's centre line
    junction_radius_m: float = 15.0  # within this of a junction (or a U-turn) no side is wrong
    # comfort limits (nuPlan's closed-loop comfort thresholds for lateral acceleration; jerk and steering rate
    # as the vehicle's): a step over any of them is uncomfortable
    max_lateral_accel: float = 4.89  # m/s^2
    max_lateral_jerk: float = 5.0  # m/s^3
    # the composite score's multipliers per infraction (CARLA leaderboard's: red light 0.7, stop sign 0.8,
    # collision with the static layout 0.65 for leaving the drivable area)
    red_multiplier: float = 0.7
    stop_multiplier: float = 0.8
    offroad_multiplier: float = 0.65
    # an off-road infraction: a stretch at least this long with the car's middle on sidewalk or vegetation (a
    # corner's clip of a kerb is counted in offroad_m and offroad_s, not as an infraction: the expert's own tight
    # right turns clip the kerb with the inner rear corner)
    offroad_episode_m: float = 2.0


@dataclass
class CarState:
    x: float
    y: float
    yaw: float
    speed: float
    steer: float = 0.0  # road-wheel angle, rad


@dataclass
class Expert:
    """The simulator's drive of the route, and what the closed-loop car takes from it: the speed rules along its
    path and its stops."""

    drive: Drive
    path: np.ndarray  # (M, 2) every 0.25 m
    path_s: np.ndarray  # (M,)
    speed: np.ndarray  # (M,) m/s along the path
    stops: list[tuple[float, float]]  # (arc position, dwell s)

    @classmethod
    def of(cls, road_map: RoadMap, world: World, route: Route, config: DriveConfig, seed: int) -> Expert:
        rng = np.random.default_rng(seed)  # the simulator's own draws, in its order: the same stops
        path, s_nodes = lane_path(road_map, world, route, config, rng)
        speed, stops = speed_profile(road_map, route, path, s_nodes, config, rng)
        return cls(simulate(road_map, world, route, config, seed), path, arc_length(path), speed, stops)


# ---- the car ----------------------------------------------------------------------------------------------

def pure_pursuit(path: np.ndarray, lookahead: float, wheelbase: float) -> float:
    """The road-wheel angle (rad, left > 0) that puts the rear axle (at the origin, heading +x) on the circle
    through the point of ``path`` (N, 2, ego frame) ``lookahead`` metres from it (Coulter 1992: curvature
    2 y / l^2). The path is prefixed with the origin; past its end it is extended straight."""
    pts = np.vstack([[0.0, 0.0], path])
    dist = np.linalg.norm(pts, axis=1)
    beyond = np.flatnonzero(dist >= lookahead)
    if len(beyond) == 0:  # the whole path is nearer than the lookahead: its end, pushed out along its last leg
        tail = pts[-1] - pts[-2] if len(pts) > 1 else np.array([1.0, 0.0])
        tail = tail / max(float(np.linalg.norm(tail)), 1e-9)
        goal = pts[-1] + tail * max(0.0, lookahead - float(dist[-1]))
    else:
        k = int(beyond[0])
        a, b = pts[k - 1], pts[k]  # the crossing of the lookahead circle on this leg
        d = b - a
        qa, qb, qc = float(d @ d), 2.0 * float(a @ d), float(a @ a) - lookahead**2
        root = (-qb + math.sqrt(max(qb * qb - 4 * qa * qc, 0.0))) / (2 * qa) if qa > 0 else 1.0
        goal = a + min(max(root, 0.0), 1.0) * d
    l2 = max(float(goal @ goal), 1e-6)
    return math.atan(2.0 * float(goal[1]) / l2 * wheelbase)


def bicycle_step(state: CarState, steer: float, accel: float, dt: float, wheelbase: float) -> CarState:
    """The kinematic bicycle model about the rear axle (Rajamani, Vehicle Dynamics and Control, 2nd ed., 2012,
    section 2.2; Kong et al., IEEE IV 2015): x' = v cos(psi), y' = v sin(psi), psi' = v tan(delta) / L,
    v' = a; one explicit step of ``dt`` (the speed kept at or above 0)."""
    v = max(0.0, state.speed + accel * dt)
    mean_v = 0.5 * (state.speed + v)
    yaw = state.yaw + mean_v * math.tan(steer) / wheelbase * dt
    mid = 0.5 * (state.yaw + yaw)
    return CarState(state.x + mean_v * math.cos(mid) * dt, state.y + mean_v * math.sin(mid) * dt, yaw, v, steer)


def footprint(state: CarState, vehicle: VehicleConfig) -> np.ndarray:
    """(4, 2) the car's corners in the map frame."""
    front, rear, half = vehicle.length_m - vehicle.rear_overhang_m, -vehicle.rear_overhang_m, vehicle.width_m / 2
    corners = np.array([[front, half], [front, -half], [rear, -half], [rear, half]])
    return ego_to_map(corners, np.array([state.x, state.y]), state.yaw)


class Sensors:
    """The simulator's error models, a step at a time: GPS an AR(1) error of ``gps_sigma`` correlated over
    ``gps_correlation_s``, the integrated IMU heading a bias and a random walk, the localisation a few cm."""

    def __init__(self, config: DriveConfig, rng: np.random.Generator, dt: float) -> None:
        self.config, self.rng, self.dt = config, rng, dt
        self.phi = math.exp(-dt / config.gps_correlation_s)
        self.gps_error = rng.normal(0.0, config.gps_sigma, 2)
        self.drift = math.radians(rng.normal(0.0, config.imu_bias_deg))

    def read(self, state: CarState) -> tuple[np.ndarray, np.ndarray, float]:
        """(localisation pose (3,), GPS (2,), IMU heading) of the true state, and the errors stepped on."""
        c = self.config
        position = np.array([state.x, state.y])
        gps = position + self.gps_error
        imu = state.yaw + self.drift
        pose = np.array([*(position + self.rng.normal(0.0, c.localisation_sigma, 2)),
                         state.yaw + self.rng.normal(0.0, math.radians(c.localisation_yaw_sigma_deg))])
        self.gps_error = self.phi * self.gps_error + self.rng.normal(0.0, c.gps_sigma * math.sqrt(1 - self.phi**2), 2)
        self.drift += self.rng.normal(0.0, math.radians(c.imu_drift_deg_per_sqrt_s) * math.sqrt(self.dt))
        return pose, gps, imu


# ---- policies ---------------------------------------------------------------------------------------------

def _resampled(points: np.ndarray, spacing: float = 3.0, count: int = 10) -> np.ndarray:
    """The polyline origin -> ``points`` (ego frame) every ``spacing`` metres, extended straight past its end."""
    pts = np.vstack([[0.0, 0.0], points])
    legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(legs)])
    tail = pts[-1] - pts[-2] if len(pts) > 1 and legs[-1] > 1e-6 else np.array([1.0, 0.0])
    pts = np.vstack([pts, pts[-1] + 1e3 * tail / max(float(np.linalg.norm(tail)), 1e-9)])
    arc = np.concatenate([arc, [arc[-1] + 1e3]])
    wanted = spacing * np.arange(1, count + 1)
    return np.column_stack([np.interp(wanted, arc, pts[:, 0]), np.interp(wanted, arc, pts[:, 1])])


def follow_plan_policy(obs: Observation) -> np.ndarray:
    """The floor: the OSM route itself, placed by GPS and turned by the IMU heading (what a car without the
    semantic map knows), from the node ahead of the car on."""
    ego = obs.to_ego(obs.route_ahead, by_imu=True)
    ahead = ego[ego[:, 0] > 1.0]
    return _resampled(ahead if len(ahead) else ego[-1:])


def constant_curvature_policy(obs: Observation) -> np.ndarray:
    """A trivial policy: keep steering as now (the arc of the car's present curvature)."""
    kappa = math.tan(obs.steer) / VehicleConfig().wheelbase_m
    s = 3.0 * np.arange(1, 11)
    if abs(kappa) < 1e-6:
        return np.column_stack([s, np.zeros_like(s)])
    return np.column_stack([np.sin(kappa * s) / kappa, (1 - np.cos(kappa * s)) / kappa])


def road_centre_policy(resolution: float) -> Policy:
    """A classical policy with no learning, our analogue of a rule-based centre-line follower: the route placed
    by GPS and the IMU (``follow_plan_policy``) gives the direction, and the semantic crop the place. Each of its
    waypoints is moved across, along its crop row, into the right half of the drivable run it lies in (or the
    nearest one): the middle of that half (right-hand traffic). A run over 1.6 x as wide as the first row's is a
    junction, where the route's own line is kept."""
    def policy(obs: Observation) -> np.ndarray:
        crop = np.asarray(obs.sample.semantic)
        size = crop.shape[0]
        centre = size / 2
        drivable = np.isin(crop, [int(c) for c in DRIVABLE])
        points, first = [], None
        for x, y in follow_plan_policy(obs):
            row, col = round(centre - x / resolution), centre - y / resolution
            if not 0 <= row < size or not drivable[row].any():
                points.append([x, y])
                continue
            runs = np.flatnonzero(np.diff(np.concatenate([[0], drivable[row].astype(np.int8), [0]])))
            starts, ends = runs[0::2], runs[1::2]  # [start, end) of each run of drivable columns
            inside = (starts <= col) & (col < ends)
            k = int(np.flatnonzero(inside)[0]) if inside.any() else int(np.argmin(np.minimum(
                np.abs(starts - col), np.abs(ends - col))))
            width = float(ends[k] - starts[k])
            first = width if first is None else first
            if width > 1.6 * first:  # a junction: the route's own line is the better guide
                points.append([x, y])
                continue
            target = 0.5 * (starts[k] + ends[k]) + width / 4  # the right half's middle (columns grow rightwards)
            points.append([x, (centre - target) * resolution])  # y left: columns to the left are smaller
        return np.array(points)
    return policy


def model_policy(model: Model, selection: str, sample: SampleConfig | None = None) -> Policy:
    """A trained model through the fast path its load chose: the mode ``selection`` picks (the prior's arg-max,
    or the most likely drivable mode on the crop). ``sample``: the inputs' geometry, checked against the
    model's before any drive."""
    if sample is not None:
        from tridentnet.geometry import Geometry, check_same

        check_same(model.config.geometry, Geometry(traversed=sample.traversed, planned=sample.planned,
                                                   crop_size=sample.crop_size), model_name=model.config.name,
                   other_name="the data set's samples", fields=("traversed", "planned", "crop_size"))
    return ModelPolicy(model, selection)


@dataclass(frozen=True)
class ModelPolicy:
    """A trained model steering: its mode that ``selection`` picks, as waypoints in the ego frame."""

    model: Model
    selection: str

    @property
    def reads_raster(self) -> bool:
        return self.model.net.plan_key == "raster"

    def __call__(self, obs: Observation) -> np.ndarray:
        pred = self.model.predict(obs.sample)
        assert not isinstance(pred, list)
        means = torch.from_numpy(pred.modes)[None]
        probs = torch.from_numpy(pred.probabilities)[None]
        semantic = torch.from_numpy(np.asarray(obs.sample.semantic, np.uint8))[None]
        chosen = int(select_modes(means, probs, semantic, self.model.config.resolution, self.selection)[0])
        return np.asarray(pred.modes[chosen], np.float64)


def reads_raster(policy: Policy) -> bool:
    """Whether ``policy`` reads the route raster (the raster baseline's), which the online inputs then draw at
    every step."""
    return isinstance(policy, ModelPolicy) and policy.reads_raster


PROGRESS_RADIUS_M = 10.0  # a position counts as progress along the expert's path this near it


def advance(progress: float, position: np.ndarray, expert: Expert, tree: cKDTree) -> float:
    """The arc position on the expert's path reached once at ``position``: the nearest of its points within
    PROGRESS_RADIUS_M between 5 m behind and 20 m ahead of ``progress`` (a car that left the road is not carried on
    to where the route passes near again), never less than ``progress``."""
    near = [k for k in tree.query_ball_point(position, r=PROGRESS_RADIUS_M)
            if progress - 5.0 <= expert.path_s[k] <= progress + 20.0]
    if not near:
        return progress
    k = min(near, key=lambda i: float(np.sum((expert.path[i] - position) ** 2)))
    return max(progress, float(expert.path_s[k]))


# ---- one drive --------------------------------------------------------------------------------------------

@dataclass
class DriveResult:
    name: str
    times: np.ndarray  # (T,)
    states: np.ndarray  # (T, 5) x, y, yaw, speed, steer (true)
    paths: list[np.ndarray]  # each step's path in the map frame
    replans: int
    ended: str  # arrived | timeout | off the drivable area | no route from here
    step_ms: np.ndarray  # (T,) the policy's wall time a step
    score: dict[str, Any] = field(default_factory=dict)


def drive(policy: Policy, road_map: RoadMap, world: World, route: Route, expert: Expert, sample: SampleConfig,
          config: ClosedLoopConfig, seed: int, name: str = "", semantic: SemanticSource | None = None,
          ) -> DriveResult:
    """One closed-loop drive of ``route`` from the expert's start pose (module docstring); ``semantic``: where
    the car's semantic crops come from (a GeoTIFF's raster, say; default: the true world, which scores it)."""
    v = config.vehicle
    dt = 1.0 / config.rate_hz
    start = expert.drive
    tangent = expert.path[min(8, len(expert.path) - 1)] - expert.path[0]
    state = CarState(float(expert.path[0, 0]), float(expert.path[0, 1]), math.atan2(tangent[1], tangent[0]),
                     float(start.speed[0]))
    online = OnlineGenerator(None, road_map, semantic or world, route=route, config=OnlineConfig(sample=sample),
                             rasters=reads_raster(policy))
    sensors = Sensors(config.drive, np.random.default_rng(seed + 7919), dt)
    tree = cKDTree(expert.path)
    total = float(expert.path_s[-1])
    limit_s = config.timeout_factor * float(start.time[-1]) + config.timeout_extra_s
    stops = sorted(expert.stops)
    waited = 0.0
    progress = 0.0
    off_m = off_s = 0.0
    times, states, paths, step_ms = [], [], [], []
    replans, ended, t = 0, "timeout", 0.0
    while t <= limit_s:
        pose, gps, imu = sensors.read(state)
        clock = time.perf_counter()
        try:
            inputs, _, matched, replanned = online.inputs(pose, gps, imu)
        except TridentError:  # no route from where the car is (it left the roads for a one-way or a dead end)
            ended = "no route from here"
            break
        plan = online.plan
        route_ahead = plan.nodes[(plan.s >= matched - 5.0) & (plan.s <= matched + 45.0)]
        path = policy(Observation(inputs, pose, gps, imu, state.speed, state.steer,
                                  route_ahead if len(route_ahead) else plan.nodes[-1:]))
        step_ms.append((time.perf_counter() - clock) * 1e3)
        replans += int(replanned)
        times.append(t)
        states.append([state.x, state.y, state.yaw, state.speed, state.steer])
        paths.append(ego_to_map(path, pose[:2], float(pose[2])) if len(path) else path)  # as the car believed
        progress = advance(progress, np.array([state.x, state.y]), expert, tree)
        if total - progress <= config.arrive_m:
            ended = "arrived"
            break
        on_road = int(world.classes_at(np.array([[state.x, state.y]]))[0]) in DRIVABLE
        off_m, off_s = (0.0, 0.0) if on_road else (off_m + state.speed * dt, off_s + dt)
        if off_m > config.off_end_m or off_s > config.off_end_s:
            ended = "off the drivable area"
            break
        # the speed: the expert's rules at this progress, standing at each stop for its dwell
        target = float(np.interp(progress, expert.path_s, expert.speed))
        if stops and progress >= stops[0][0] - 1.0:
            target = 0.0
            if state.speed < 0.1:
                waited += dt
            if waited >= stops[0][1]:
                stops.pop(0)
                waited = 0.0
        elif stops:
            gap = max(0.0, stops[0][0] - progress)  # brake to stand at the stop
            target = min(target, math.sqrt(2 * config.drive.decel * gap))
        accel = float(np.clip((target - state.speed) / dt, -v.max_decel, v.max_accel))
        lookahead = min(config.lookahead_max_m, config.lookahead_base_m + config.lookahead_gain_s * state.speed)
        wanted = pure_pursuit(path, lookahead, v.wheelbase_m) if len(path) else state.steer
        wanted = float(np.clip(wanted, -v.max_steer_rad, v.max_steer_rad))
        for _ in range(config.substeps):
            h = dt / config.substeps
            steer = state.steer + float(np.clip(wanted - state.steer, -v.max_steer_rate_rad_s * h,
                                                v.max_steer_rate_rad_s * h))
            state = bicycle_step(state, steer, accel, h, v.wheelbase_m)
        t += dt
    return DriveResult(name, np.array(times), np.array(states, np.float64).reshape(-1, 5), paths, replans, ended,
                       np.array(step_ms))


def expert_result(expert: Expert, name: str = "") -> DriveResult:
    """The expert's own drive as a closed-loop result (the ceiling), scored by the same code."""
    d = expert.drive
    steer = np.zeros(len(d.time))
    if len(d.time) > 2:  # the road-wheel angle its path implies: tan(delta) = L * kappa
        yaw_rate = np.gradient(np.unwrap(d.heading), d.time)
        kappa = np.where(d.speed > 0.5, yaw_rate / np.maximum(d.speed, 0.5), 0.0)
        steer = np.arctan(VehicleConfig().wheelbase_m * kappa)
    states = np.column_stack([d.position, d.heading, d.speed, steer])
    return DriveResult(name, d.time - d.time[0], states, [], 0, "arrived", np.zeros(len(d.time)))


# ---- the score --------------------------------------------------------------------------------------------

def score(result: DriveResult, road_map: RoadMap, world: World, route: Route, expert: Expert,
          config: ClosedLoopConfig) -> dict[str, Any]:
    """Every figure of one drive, from the true world (docs/design.md, "Closed loop")."""
    v = config.vehicle
    xy, yaw, speed, steer = result.states[:, :2], result.states[:, 2], result.states[:, 3], result.states[:, 4]
    dt = 1.0 / config.rate_hz
    step_m = speed * dt
    total = float(expert.path_s[-1])
    # completion: the farthest arc position of the expert's path reached in order (``advance``)
    tree = cKDTree(expert.path)
    s_car = np.zeros(len(xy))
    progress = 0.0
    for i, p in enumerate(xy):
        progress = s_car[i] = advance(progress, p, expert, tree)
    completion = min(1.0, progress / total) if total > 0 else 0.0
    arrived = result.ended == "arrived" or total - progress <= config.arrive_m
    # off-road: any corner of the footprint on sidewalk or vegetation
    corners = np.stack([footprint(CarState(*s), v) for s in result.states]) if len(xy) else np.zeros((0, 4, 2))
    classes = world.classes_at(corners.reshape(-1, 2)).reshape(-1, 4) if len(xy) else np.zeros((0, 4), np.uint8)
    off = np.asarray(np.isin(classes, [int(c) for c in NON_COMPLIANT]).any(1), bool)
    middle = xy + np.column_stack([np.cos(yaw), np.sin(yaw)]) * (v.length_m / 2 - v.rear_overhang_m)
    centre_off = np.isin(world.classes_at(middle), [int(c) for c in NON_COMPLIANT]) if len(xy) else off
    episodes = _episodes(np.asarray(centre_off, bool), step_m, config.offroad_episode_m)
    # the wrong side: the centre left of a two-way road's true centre line by more than the margin
    centre_line, oneway = _centre_line(road_map, world, route)
    wrong = np.zeros(len(xy), bool)
    if len(xy) and len(centre_line) > 1:
        line_tree = cKDTree(centre_line[:-1])
        centre = xy + np.column_stack([np.cos(yaw), np.sin(yaw)]) * (v.wheelbase_m / 2)
        _, k = line_tree.query(centre)
        d = centre_line[k + 1] - centre_line[k]
        rel = centre - centre_line[k]
        length = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        left = (d[:, 0] * rel[:, 1] - d[:, 1] * rel[:, 0]) / length
        along = (d[:, 0] * np.cos(yaw) + d[:, 1] * np.sin(yaw)) / length > 0.5  # driving that way (within 60 deg)
        wrong = (left > config.wrong_side_margin_m) & ~oneway[k] & along & ~_in_junctions(centre, road_map, route,
                                                                                         config.junction_radius_m)
    # stops: each of the expert's stops the car reached, and whether it stood there
    runs = {"red": 0, "stop": 0}
    for at, _ in expert.stops:
        passed = np.flatnonzero(s_car > at + 2.0)
        if not len(passed):
            continue
        before = (s_car >= at - 10.0) & (np.arange(len(s_car)) < passed[0])
        if not (before & (speed < 0.2)).any():
            runs[_stop_kind(road_map, route, expert, at)] += 1
    # distance from the expert's path
    gap = tree.query(xy)[0] if len(xy) else np.zeros(0)
    # comfort: lateral acceleration v^2 kappa and its jerk, the steering rate
    kappa = np.tan(steer) / v.wheelbase_m
    lateral = speed**2 * kappa
    jerk = np.gradient(lateral, dt) if len(lateral) > 2 else np.zeros(len(lateral))
    steer_rate = np.gradient(steer, dt) if len(steer) > 2 else np.zeros(len(steer))
    over = (np.abs(lateral) > config.max_lateral_accel) | (np.abs(jerk) > config.max_lateral_jerk) | \
        (np.abs(steer_rate) > v.max_steer_rate_rad_s + 1e-6)
    driven = float(step_m.sum())
    wrong_share = float(step_m[wrong].sum() / driven) if driven > 0 else 0.0
    composite = completion * config.red_multiplier ** runs["red"] * config.stop_multiplier ** runs["stop"] * \
        config.offroad_multiplier ** episodes * (1.0 - wrong_share)
    return {
        "completion": completion, "completion_m": progress, "route_m": total, "arrived": bool(arrived),
        "ended": result.ended, "duration_s": float(result.times[-1]) if len(result.times) else 0.0,
        "offroad_s": float(off.sum() * dt), "offroad_m": float(step_m[off].sum()), "offroad_episodes": episodes,
        "wrong_side_m": float(step_m[wrong].sum()), "wrong_side_share": wrong_share,
        "red_runs": runs["red"], "stop_runs": runs["stop"],
        "expert_gap_mean_m": float(gap.mean()) if len(gap) else 0.0,
        "expert_gap_max_m": float(gap.max()) if len(gap) else 0.0,
        "max_lateral_accel": float(np.abs(lateral).max()) if len(lateral) else 0.0,
        "max_lateral_jerk": float(np.abs(jerk).max()) if len(jerk) else 0.0,
        "max_steer_rate": float(np.abs(steer_rate).max()) if len(steer_rate) else 0.0,
        "uncomfortable_share": float(over.mean()) if len(over) else 0.0,
        "replans": result.replans, "score": composite,
        "policy_ms_p50": float(np.median(result.step_ms)) if len(result.step_ms) else 0.0,
    }


def _episodes(flags: np.ndarray, step_m: np.ndarray, least_m: float) -> int:
    """Stretches of consecutive flagged steps driven at least ``least_m`` metres each."""
    count, run = 0, 0.0
    for flagged, metres in zip(flags, step_m, strict=True):
        if flagged:
            run += float(metres)
            continue
        count += int(run >= least_m and run > 0)
        run = 0.0
    return count + int(run >= least_m and run > 0)


def _in_junctions(points: np.ndarray, road_map: RoadMap, route: Route, radius: float) -> np.ndarray:
    """(N,) points within ``radius`` of a route node where three or more roads meet, or where the route turns
    back (a U-turn): inside those the side of the road is not defined."""
    nodes = [n for k, n in enumerate(route.nodes) if road_map.degree.get(n, 0) >= 3
             or (0 < k < len(route.nodes) - 1 and route.nodes[k - 1] == route.nodes[k + 1])]
    if not nodes or not len(points):
        return np.zeros(len(points), bool)
    d, _ = cKDTree(road_map.node_xy(nodes)).query(points)
    return np.asarray(d < radius)


def _centre_line(road_map: RoadMap, world: World, route: Route) -> tuple[np.ndarray, np.ndarray]:
    """The route's true centre line (densified, displaced as the world is) and, per point, whether its way is
    one-way."""
    ways = road_map.way_by_id
    pts, flags = [], []
    edges = list(zip(route.nodes[:-1], route.nodes[1:], strict=True))
    for k, (a, b) in enumerate(edges):
        line = world.true_points(road_map.node_xy([a, b]), 1.0)
        line = line if k == len(edges) - 1 else line[:-1]  # each edge's last point is the next one's first
        pts.append(line)
        flags.append(np.full(len(line), bool(ways[road_map.graph.edges[a, b]["way"]].oneway)))
    if not pts:
        return np.zeros((0, 2)), np.zeros(0, bool)
    return np.concatenate(pts), np.concatenate(flags)


def _stop_kind(road_map: RoadMap, route: Route, expert: Expert, at: float) -> str:
    """red (a signal) or stop (a stop sign): the route node nearest the stop's place."""
    from tridentnet.osm.ingest import FEATURE_STOP

    place = expert.path[int(np.argmin(np.abs(expert.path_s - at)))]
    node = route.nodes[int(np.argmin(np.linalg.norm(route.xy - place, axis=1)))]
    return "stop" if FEATURE_STOP in road_map.features.get(node, set()) else "red"


# ---- many drives ------------------------------------------------------------------------------------------

FIGURES = ("score", "completion", "arrived", "offroad_m", "offroad_s", "wrong_side_m", "red_runs", "stop_runs",
           "expert_gap_mean_m", "expert_gap_max_m", "max_lateral_accel", "uncomfortable_share", "replans")


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean and drive-level 95 % interval (bootstrap over drives) of every figure."""
    out: dict[str, Any] = {"drives": len(rows)}
    ids = np.arange(len(rows))
    for key in FIGURES:
        values = np.array([float(r[key]) for r in rows])
        lo, hi = bootstrap_ci(values, ids) if len(rows) > 1 else (float(values.mean()), float(values.mean()))
        out[key] = {"mean": float(values.mean()), "ci95": [lo, hi]}
    return out


# ---- the routes of a data set -----------------------------------------------------------------------------

BASELINES = ("expert", "follow-plan", "road-centre", "constant-curvature")


@dataclass
class TestRoute:
    name: str
    route: Route
    expert: Expert


def test_routes(data: Any, road_map: RoadMap, count: int | None, split: str = "test") -> tuple[
        World, SampleConfig, DriveConfig, list[TestRoute]]:
    """A generated data set's world, sample and drive configs, and the routes of its first ``count`` drives of
    ``split`` (each with the expert's drive of it: the simulator with that data set's drive config, seeded by the
    drive's place in the split)."""
    from pathlib import Path

    from tridentnet.config import from_dict
    from tridentnet.data.meta import DatasetMeta
    from tridentnet.runtime.replay import dataset_world, read_route

    data = Path(data)
    meta = DatasetMeta.load(data)
    world, sample = dataset_world(meta, road_map)
    drive_config = from_dict(DriveConfig, meta.provenance.get("generator", {}).get("config", {}).get("drive", {}))
    folders = sorted(p for p in (data / split).iterdir() if p.is_dir()) if (data / split).is_dir() else []
    if not folders:
        raise TridentError(f"{data}/{split}: no drives")
    routes = []
    for k, folder in enumerate(folders[:count]):
        route = read_route(folder, road_map)
        if len(route.nodes) < 2 or route.length < 40.0:
            continue
        routes.append(TestRoute(f"{split}/{folder.name}", route, Expert.of(road_map, world, route, drive_config, k)))
    return world, sample, drive_config, routes


def run_routes(policies: dict[str, Policy | None], road_map: RoadMap, world: World, sample: SampleConfig,
               routes: list[TestRoute], config: ClosedLoopConfig, progress: bool = True,
               semantic: SemanticSource | None = None) -> dict[str, Any]:
    """Every policy (None: the expert's own drive) on every route; per-drive figures, their means with drive-level
    intervals, and the wall time of each policy against the time driven."""
    from tqdm.auto import tqdm

    report: dict[str, Any] = {"routes": [r.name for r in routes], "policies": {}}
    results: dict[str, list[DriveResult]] = {}
    for name, policy in policies.items():
        rows, kept = [], []
        clock = time.perf_counter()
        for k, r in enumerate(tqdm(routes, desc=f"closed loop: {name}", unit="drive",
                                   disable=None if progress else True)):  # None: shown on a terminal only
            result = expert_result(r.expert, r.name) if policy is None else \
                drive(policy, road_map, world, r.route, r.expert, sample, config, seed=k, name=r.name,
                      semantic=semantic)
            result.score = score(result, road_map, world, r.route, r.expert, config)
            rows.append({"route": r.name, **result.score})
            kept.append(result)
        wall = time.perf_counter() - clock
        driven = sum(row["duration_s"] for row in rows)
        report["policies"][name] = {"summary": summary(rows), "drives": rows, "wall_s": wall, "driven_s": driven,
                                    "real_time_factor": driven / wall if wall > 0 and policy is not None else None}
        results[name] = kept
    report["_results"] = results  # for the pictures; not written
    return report


def markdown(report: dict[str, Any]) -> str:
    """The report's table: each policy's means with their drive-level 95 % intervals."""
    lines = ["| policy | score | completion | arrived | off-road m | wrong side m | red / stop runs | expert gap m "
             "| uncomfortable | replans | x real time |", "|" + "---|" * 11]
    for name, p in report["policies"].items():
        m = p["summary"]

        def cell(key: str, fmt: str = ".2f", m: dict[str, Any] = m) -> str:
            lo, hi = m[key]["ci95"]
            return f"{m[key]['mean']:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"

        rtf = f"{p['real_time_factor']:.1f}" if p["real_time_factor"] else ""
        lines.append(" | ".join(["", name, cell("score"), cell("completion"), cell("arrived"), cell("offroad_m", ".1f"),
                                 cell("wrong_side_m", ".1f"),
                                 f"{m['red_runs']['mean']:.2f} / {m['stop_runs']['mean']:.2f}",
                                 cell("expert_gap_mean_m"), cell("uncomfortable_share"),
                                 f"{m['replans']['mean']:.2f}", rtf, ""]).strip())
    return "\n".join(lines) + "\n"


def worst(rows: list[dict[str, Any]]) -> int:
    """The stated rule for a policy's worst drive: the lowest composite score, then the lowest completion, then
    the most off-road metres."""
    return min(range(len(rows)), key=lambda i: (rows[i]["score"], rows[i]["completion"], -rows[i]["offroad_m"]))


# ---- pictures ---------------------------------------------------------------------------------------------

def _canvas(world: World, points: np.ndarray, margin: float = 25.0, px_per_m: float = 2.0) -> tuple[Any, Callable]:
    """The world's classes around ``points`` as an RGB image, and the map -> pixel function."""
    from PIL import Image

    from tridentnet.semantic import PALETTE

    lo, hi = points.min(0) - margin, points.max(0) + margin
    step = 1.0 / px_per_m
    xs, ys = np.arange(lo[0], hi[0], step), np.arange(hi[1], lo[1], -step)
    gx, gy = np.meshgrid(xs, ys)
    ids = world.classes_at(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
    image = Image.fromarray(PALETTE[ids]).convert("RGB")

    def to_px(p: np.ndarray) -> list[tuple[float, float]]:
        p = np.atleast_2d(p)
        return [((x - lo[0]) * px_per_m, (hi[1] - y) * px_per_m) for x, y in p]

    return image, to_px


def picture(result: DriveResult, world: World, expert: Expert, vehicle: VehicleConfig, title: str = "") -> Any:
    """One drive: the world, the expert's path (blue), the car's (red), its footprint every 2 s."""
    from PIL import ImageDraw

    xy = result.states[:, :2] if len(result.states) else expert.path[:1]
    image, to_px = _canvas(world, np.vstack([xy, expert.path]))
    draw = ImageDraw.Draw(image)
    draw.line(to_px(expert.path), fill=(40, 90, 255), width=3)
    draw.line(to_px(xy), fill=(230, 20, 20), width=3)
    for s in result.states[:: (2 * 10)]:
        draw.polygon(to_px(footprint(CarState(*s), vehicle)), outline=(0, 0, 0))
    draw.text((6, 6), title, fill=(0, 0, 0))
    return image


def animation(result: DriveResult, world: World, expert: Expert, vehicle: VehicleConfig, out: Any,
              every: int = 2) -> None:
    """The drive frame by frame as an animated GIF: the world, the route (blue), the car, the path it was given
    at that step (red), the track so far (orange)."""
    from PIL import ImageDraw

    xy = result.states[:, :2]
    base, to_px = _canvas(world, np.vstack([xy, expert.path]))
    ImageDraw.Draw(base).line(to_px(expert.path), fill=(40, 90, 255), width=2)
    frames = []
    for i in range(0, len(result.states), every):
        frame = base.copy()
        draw = ImageDraw.Draw(frame)
        if i > 0:
            draw.line(to_px(xy[: i + 1]), fill=(255, 140, 0), width=2)
        if i < len(result.paths) and len(result.paths[i]):
            draw.line(to_px(np.vstack([xy[i], result.paths[i]])), fill=(230, 20, 20), width=2)
        draw.polygon(to_px(footprint(CarState(*result.states[i]), vehicle)), fill=(20, 20, 20))
        draw.text((6, 6), f"{result.name} t={result.times[i]:.1f} s", fill=(0, 0, 0))
        frames.append(frame.quantize(colors=64))
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=int(100 * every), loop=0, optimize=True)


# ---- open loop beside closed loop -------------------------------------------------------------------------

def open_vs_closed(report: dict[str, Any], evaluations: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Each policy's open-loop ADE_FULL and DAC_FULL (from a model's ``evaluate`` report with the drivable rule,
    which carries the prior's arg-max and follow the plan beside it) next to its closed-loop score, and the rank
    correlations (Spearman) of the two orders where three or more policies have both."""
    from scipy.stats import spearmanr

    rows: dict[str, dict[str, float]] = {}
    for label, evaluation in evaluations.items():
        results = evaluation["results"]
        model_row = next(iter(results))
        pairs = {f"{label} (drivable)": model_row, f"{label} (prior)": "prior arg-max",
                 "follow-plan": "follow the plan"}
        for policy, method in pairs.items():
            if policy in report["policies"] and method in results:
                closed = report["policies"][policy]["summary"]
                rows[policy] = {"ade_full": float(results[method]["ade_full"]),
                                "dac_full": float(results[method]["dac_full"]),
                                "score": float(closed["score"]["mean"]),
                                "completion": float(closed["completion"]["mean"])}
    out: dict[str, Any] = {"rows": rows}
    if len(rows) >= 3:
        names = list(rows)
        for metric, sign in (("ade_full", -1.0), ("dac_full", 1.0)):  # better open loop: lower ADE, higher DAC
            rho = spearmanr([sign * rows[n][metric] for n in names], [rows[n]["score"] for n in names]).statistic
            out[f"spearman_{metric}_vs_score"] = float(rho)
        by_open = sorted(names, key=lambda n: rows[n]["ade_full"])
        by_closed = sorted(names, key=lambda n: -rows[n]["score"])
        out["orders"] = {"open_loop_ade": by_open, "closed_loop_score": by_closed}
        out["disagree"] = [n for n, m in zip(by_open, by_closed, strict=True) if n != m]
    return out
