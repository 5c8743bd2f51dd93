"""``tridentnet replay``: a generated drive driven again through the online generator, frame by frame, a new
drive between two points of a map (``replay_route``), or a car's own recording (``replay_recording``).

The dataset's meta.json names the map (checked by its sha256) and the world the generator rendered; the
segment's ``route.json`` the route. Each frame's true pose, GPS fix and IMU heading go into
``OnlineGenerator.step`` at the drive's 10 Hz (or as fast as possible); the predictions are scored against the
loader's ground truth on the frames that are samples.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from tridentnet.api import Model
from tridentnet.config import from_dict
from tridentnet.data.config import LoaderConfig
from tridentnet.data.dataset import open_split
from tridentnet.data.meta import DatasetMeta, check_geometry
from tridentnet.errors import Option, TridentError
from tridentnet.files import write_atomic
from tridentnet.generate.samples import ROUTE_FILE, SampleConfig
from tridentnet.metrics.functional import displacement_errors, drivable_area_compliance
from tridentnet.osm.ingest import RoadMap
from tridentnet.osm.planner import Route
from tridentnet.osm.warp import warp_map
from tridentnet.runtime.online import OnlineConfig, OnlineGenerator, SemanticSource
from tridentnet.world.config import WorldConfig
from tridentnet.world.render import World, build_world


@dataclass
class Frame:
    j: int
    pose: np.ndarray  # (3,) true x, y, heading: where the world is cropped
    gps: np.ndarray  # (2,) map frame
    imu_heading: float
    time: float


def dataset_world(meta: DatasetMeta, road_map: RoadMap) -> tuple[World, SampleConfig]:
    """The world (and sample config) the generator rendered for a dataset, rebuilt from its meta.json."""
    generator = meta.provenance.get("generator", {})
    if not generator:
        raise TridentError("replay needs a dataset made by `tridentnet generate` (its meta.json names the world)")
    sha = generator.get("map", {}).get("sha256")
    if sha and sha != road_map.sha256:
        raise TridentError(f"the dataset was generated from another map (sha256 {sha[:12]}…, this map "
                           f"{road_map.sha256[:12]}…)")
    config = generator.get("config", {})
    return build_world(road_map, from_dict(WorldConfig, config.get("world", {}))), \
        from_dict(SampleConfig, config.get("sample", {}))


def read_route(segment: Path, road_map: RoadMap) -> Route:
    """The route a generated drive followed (its ``route.json``: OSM node ids) on ``road_map``."""
    route_file = segment / ROUTE_FILE
    if not route_file.is_file():
        raise TridentError(f"{segment}: no {ROUTE_FILE} (datasets generated before it was written cannot be "
                           "replayed; generate again)")
    nodes = [int(n) for n in json.loads(route_file.read_text())["osm_nodes"]]
    missing = [n for n in nodes if n not in road_map.xy]
    if missing:
        raise TridentError(f"{route_file}: node {missing[0]} is not on this map")
    xy = road_map.node_xy(nodes)
    return Route(nodes=nodes, xy=xy, length=float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()))


def read_frames(segment: Path, road_map: RoadMap) -> tuple[Route, list[Frame]]:
    route = read_route(segment, road_map)
    frames = []
    for path in sorted((segment / "graphs").glob("*.json"), key=lambda p: int(p.stem)):
        g = json.loads(path.read_text())
        lat, lon = g["gps_latlon"]
        gps = np.asarray(road_map.frame.to_xy(np.array(lat), np.array(lon)), np.float64)
        frames.append(Frame(j=int(path.stem), pose=np.asarray(g["true_pose"], np.float64), gps=gps,
                            imu_heading=float(g["imu_heading"]), time=float(g["timestamp"])))
    return route, frames


def _drive(online: OnlineGenerator, frames: list[Frame], label: str, realtime: bool, progress: bool,
           ) -> tuple[dict[int, Any], np.ndarray]:
    """Every frame through ``online.step`` (after one warm-up step): steps by frame number, latencies (s)."""
    online.step(frames[0].pose, frames[0].gps, frames[0].imu_heading, frames[0].time)  # warm-up
    online.s = None
    steps, latencies = {}, []
    clock = time.perf_counter()
    for frame in tqdm(frames, desc=f"replay {label}", unit="frame", disable=not progress):
        if realtime:  # hold the drive's own rate
            wait = frame.time - frames[0].time - (time.perf_counter() - clock)
            if wait > 0:
                time.sleep(wait)
        out = online.step(frame.pose, frame.gps, frame.imu_heading, frame.time)
        latencies.append(out.latency_s)
        steps[frame.j] = out
    return steps, np.array(latencies)


def replay(model: Model, road_map: RoadMap, data: Path, segment: str, *, realtime: bool = False,
           cache_dir: Path | None = None, progress: bool = True,
           semantic: SemanticSource | None = None) -> dict[str, Any]:
    """Drive ``<data>/<split>/<segment>`` (``segment`` = "split/name") through the online generator; its crops
    come from ``semantic`` (e.g. a GeoTIFF, ``world.raster``) where given, else from the dataset's own world."""
    split, _, name = segment.partition("/")
    folder = data / split / name
    if not name or not (folder / "graphs").is_dir():
        raise TridentError(f"{folder}: no such segment; name it SPLIT/NAME (e.g. test/0003)")
    meta = DatasetMeta.load(data)
    check_geometry(meta, model.config.geometry, model.config.geometry_fields, model_name=model.config.name,
                   data_name=str(data))
    route_file = folder / ROUTE_FILE
    warp = json.loads(route_file.read_text()).get("map_warp") if route_file.is_file() else None
    if warp is not None:  # a training drive of `generate --warps`: it ran on a stretched copy of the map
        road_map = warp_map(road_map, np.asarray(warp, np.float64))
    world, sample_config = dataset_world(meta, road_map)
    route, frames = read_frames(folder, road_map)
    online = OnlineGenerator(model, road_map, semantic or world, route=route,
                             config=OnlineConfig(sample=sample_config))
    steps, latencies = _drive(online, frames, segment, realtime, progress)
    return {"segment": segment, "frames": frames, "steps": steps, "latencies": latencies,
            "scores": _score(steps, data, split, name, model, cache_dir)}


def replay_route(model: Model, road_map: RoadMap, start: int | tuple[float, float],
                 goal: int | tuple[float, float], *, seed: int = 0, realtime: bool = False,
                 progress: bool = True, semantic: SemanticSource | None = None) -> dict[str, Any]:
    """A new drive from ``start`` to ``goal``: the simulator drives the route in the map's generated world (the
    generator's default world config), and every frame goes through the online generator; the ground truth is
    the drive's own future, built by the loader's function from its localisation poses."""
    from tridentnet.data.targets import segment_targets
    from tridentnet.drive.config import DriveConfig
    from tridentnet.drive.simulator import simulate
    from tridentnet.osm.planner import Planner

    world = build_world(road_map, WorldConfig(seed=seed))
    route = Planner(road_map).route(start, goal)
    if len(route.nodes) < 2:
        raise TridentError("start and destination are the same road node; choose points further apart")
    drive = simulate(road_map, world, route, DriveConfig(), seed=seed)
    frames = [Frame(j=i, pose=np.array([*drive.position[i], drive.heading[i]]), gps=drive.gps[i],
                    imu_heading=float(drive.imu_heading[i]), time=float(drive.time[i]))
              for i in range(len(drive.time))]
    online = OnlineGenerator(model, road_map, semantic or world, route=route)
    steps, latencies = _drive(online, frames, f"{route.length:.0f} m route", realtime, progress)
    loader = LoaderConfig(horizon=model.config.cvae.horizon)
    targets, ok, _ = segment_targets(drive.localisation[:, :2], drive.localisation[:, 2], loader.horizon,
                                     loader.spacing, loader.densify)
    rows = [i for i in range(len(frames)) if ok[i] and drive.speed[i] > loader.min_speed]
    scores = _scores([steps[i] for i in rows], targets[rows], model)
    return {"segment": f"route of {route.length:.0f} m", "frames": frames, "steps": steps, "latencies": latencies,
            "scores": scores}


def replay_recording(model: Model, road_map: RoadMap, recording: Path, semantic: SemanticSource, *,
                     topics: dict[str, str] | None = None, columns: dict[str, str] | None = None,
                     crs: str | None = None, realtime: bool = False, progress: bool = True) -> dict[str, Any]:
    """A recorded drive (a bag, a CSV, a GPX track) through the online generator, frame by frame at its own
    timestamps: its frames, its map-matched route and its pieces as ``dataset from-drives`` builds them
    (``generate.recorded``), each piece driven along its own route; scored against what the car then did (the
    loader's targets from the recorded localisation poses)."""
    from tridentnet.data.targets import segment_targets
    from tridentnet.generate.recorded import RecordedConfig, pieces, route_of, track_of
    from tridentnet.recordings import read_recording
    from tridentnet.recordings.matching import Matcher

    config = RecordedConfig()
    rec = read_recording(recording, topics=topics, columns=columns, crs=crs)
    track = track_of(rec, road_map, config.rate_hz)
    match = Matcher(road_map, config.match).match(track.localisation[:, :2])
    dropped = dict(track.dropped)
    cut = pieces(track, match.edges, match.chains, np.full(len(track.time), "test"), config, dropped)
    if not cut:
        raise TridentError(f"{recording}: no stretch of the drive could be matched to the map's roads "
                           f"(skipped: {', '.join(f'{n} {r}' for r, n in dropped.items()) or 'nothing'})")
    loader = LoaderConfig(horizon=model.config.cvae.horizon)
    steps: dict[int, Any] = {}
    latencies, chosen, targets, frames = [], [], [], []
    for number, (index, _) in enumerate(cut):
        route = route_of(road_map, [e for e in (match.edges[k] for k in index) if e is not None])
        piece = [Frame(j=int(k), pose=track.localisation[k], gps=track.gps[k],
                       imu_heading=float(track.imu_heading[k]), time=float(track.time[k])) for k in index]
        online = OnlineGenerator(model, road_map, semantic, route=route)
        got, lat = _drive(online, piece, f"{rec.name} {number + 1}/{len(cut)}", realtime, progress)
        steps.update(got)
        latencies.append(lat)
        frames += piece
        loc = track.localisation[index]
        truth, ok, _ = segment_targets(loc[:, :2], loc[:, 2], loader.horizon, loader.spacing, loader.densify)
        rows = [i for i in range(len(index)) if ok[i] and track.speed[index[i]] > loader.min_speed]
        chosen += [got[int(index[i])] for i in rows]
        targets += [truth[i] for i in rows]
    scores = _scores(chosen, np.asarray(targets), model)
    scores["skipped"] = dropped
    return {"segment": f"{rec.name} ({len(cut)} piece{'s' * (len(cut) > 1)})", "frames": frames, "steps": steps,
            "latencies": np.concatenate(latencies), "scores": scores}


def _scores(steps: list, targets: np.ndarray, model: Model) -> dict[str, Any]:
    """ADE / FDE / DAC (on each step's own crop) of the online arg-max trajectories against ``targets``."""
    if not steps:
        return {"samples": 0}
    pred = torch.from_numpy(np.stack([s.prediction.trajectory for s in steps])).float()
    semantic = torch.from_numpy(np.stack([s.sample.semantic for s in steps]))
    errors = displacement_errors(pred, torch.from_numpy(np.asarray(targets)).float())
    dac_full, _ = drivable_area_compliance(pred, semantic, model.config.resolution)
    return {"samples": len(steps), "ade_full": float(errors["ade_full"].mean()), "fde": float(errors["fde"].mean()),
            "dac_full": float(dac_full.float().mean())}


def _score(steps: dict, data: Path, split: str, name: str, model: Model, cache_dir: Path | None) -> dict[str, Any]:
    """The online predictions on the segment's samples, against the loader's ground truth; and whether each
    step's crop is the dataset's."""
    cache = open_split(data, split, LoaderConfig(horizon=model.config.cvae.horizon), cache_dir)
    seg_index = cache.info["segments"].index(name)
    rows = [i for i, s in enumerate(cache.info["segment"]) if s == seg_index]
    if not rows:
        return {"samples": 0}
    chosen = [steps[cache.info["sample"][r]] for r in rows]
    scores = _scores(chosen, cache.arrays["target"][rows], model)
    scores["crops_equal_to_dataset"] = float(np.mean([np.array_equal(s.sample.semantic, cache.arrays["semantic"][r])
                                                      for s, r in zip(chosen, rows, strict=True)]))
    return scores


def frame_strip(result: dict[str, Any], resolution: float, out: Path, count: int = 6, force: bool = False) -> None:
    """``count`` frames of the drive side by side: crop, plan, the 12 modes (the arg-max in yellow)."""
    from PIL import Image

    from tridentnet.viz import render_sample

    steps = result["steps"]
    keys = sorted(steps)
    picks = [keys[int(i)] for i in np.linspace(0, len(keys) - 1, min(count, len(keys)))]
    tiles = []
    for j in picks:
        s = steps[j]
        tiles.append(render_sample(s.sample.semantic, resolution, s.sample.plan_xy, s.sample.plan_flags,
                                   means=s.prediction.modes, probabilities=s.prediction.probabilities, scale=1,
                                   chosen=s.prediction.best))
    strip = Image.new("RGB", (sum(t.width for t in tiles), max(t.height for t in tiles)))
    x = 0
    for tile in tiles:
        strip.paste(tile, (x, 0))
        x += tile.width
    write_atomic(out, lambda tmp: strip.save(tmp, format="PNG"), force=force, what=Option("out"))
