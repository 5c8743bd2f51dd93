"""``tridentnet dataset from-drives``: a dataset in the authors' layout from a car's own recorded drives.

Per recording (``tridentnet.recordings``: a ROS bag, a CSV, a GPX track):

1. **frames** at the localisation poses' own times (the GPS fixes' where there are no poses), thinned to the
   dataset's 10 Hz; the GPS, IMU heading and speed are interpolated in time to each frame;
2. **the route driven**: the trace (the poses where the recording has them, else the fixes) map-matched to
   the OSM graph (``recordings.matching``); unmatched frames are dropped and counted, and the drive is cut
   into pieces where the matching breaks, where the poses have a gap, or (``--split region``) where it
   crosses between the train and test regions;
3. **samples** of each piece by the same functions as ``tridentnet generate`` and the online generator
   (``generate.samples``): the plan graph at the GPS fix along the matched route, the semantic crop at the
   localisation pose, the baseline's route raster turned by the IMU heading, and the poses the loader builds
   the targets from. Frames whose crop leaves the semantic map stay context frames, counted.

What the simulator knows and a car does not differs in two places, both documented in docs/decisions.md: the
crop is cut at the localisation pose (the generator cuts at the true pose, 2 cm and 0.1 deg away), and the
ego's arc position is the GPS fix projected onto the matched route (the generator uses its path's).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
from scipy.ndimage import gaussian_filter1d
from tqdm.auto import tqdm

from tridentnet.data.meta import INCOMPLETE_MARK
from tridentnet.errors import Option, TridentError
from tridentnet.files import clear_folder, is_empty_folder
from tridentnet.frames import crop_affine
from tridentnet.generate.generator import GENERATED_CONVENTIONS, SPLITS, RegionSplit, dataset_geometry
from tridentnet.generate.samples import (
    Frames,
    RoutePlan,
    SampleConfig,
    path_labels,
    raster_grid,
    road_raster,
    write_frames,
)
from tridentnet.geometry import GEOMETRY
from tridentnet.maps import ODBL_NOTICE
from tridentnet.osm.ingest import RoadMap, file_sha256
from tridentnet.osm.planner import Route
from tridentnet.recordings import Recording, read_recording
from tridentnet.recordings.matching import MatchConfig, Matcher
from tridentnet.version import __version__
from tridentnet.world.config import WorldConfig
from tridentnet.world.raster import SemanticRaster, TiledGeoTiff

RECORDING_SUFFIXES = (".bag", ".mcap", ".db3", ".csv", ".gpx")
# a drive with fixes alone: its heading and speed from its track smoothed over this long (a Gaussian's sigma),
# the heading towards the point this far ahead (GPS jitter of a metre turns a 1 m step by tens of degrees)
GPS_SMOOTHING_S = 1.0
HEADING_BASE_M = 3.0
SPLIT_RULES = ("drive", "region", "train", "test")


@dataclass(frozen=True)
class RecordedConfig:
    rate_hz: float = 10.0  # frames per second kept (the generator's and the loader's rate)
    max_gap_s: float = 0.5  # a longer gap between two kept frames cuts the drive in two
    # gaps between fixes (or poses) up to this long are filled with frames at rate_hz, the positions interpolated
    # in time (0: none). Sound for a steady receiver's 1 Hz track (a car moves <= 15 m a second, on a road that
    # bends little in that): up to MAX_FILL_S; fixes a minute apart are refused with their rate
    fill_gaps: float = 0.0
    min_piece_m: float = 35.0  # a piece shorter than this holds no sample with a full 30 m future
    sample_every: int = 1  # every n-th frame of a piece is a sample, the rest carry poses only
    split: str = "drive"  # drive | region | train | test (see ``split_of``)
    test_share: float = 0.2  # drives (or, by region, road nodes) in the test split
    split_buffer_m: float = 75.0  # --split region: metres between the regions (the generator's)
    raster_margin_m: float = WorldConfig().margin  # the route raster's margin around the roads (the generator's)
    match: MatchConfig = field(default_factory=MatchConfig)
    sample: SampleConfig = field(default_factory=SampleConfig)


@dataclass
class Track:
    """A recording's frames in the map frame: what a piece of it is cut from."""

    time: np.ndarray  # (T,) seconds
    localisation: np.ndarray  # (T, 3)
    gps: np.ndarray  # (T, 2)
    imu_heading: np.ndarray  # (T,)
    speed: np.ndarray  # (T,)
    dropped: dict[str, int]
    read: int = 0  # frames at the rate before any was dropped

    def take(self, index: np.ndarray) -> Track:
        return Track(self.time[index], self.localisation[index], self.gps[index], self.imu_heading[index],
                     self.speed[index], {}, len(index))


def _count(counter: dict[str, int], reason: str, n: int = 1) -> None:
    if n:
        counter[reason] = counter.get(reason, 0) + int(n)


def thin(times: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of ``times`` kept at about ``rate_hz``: each at least 0.9 periods after the last kept one (a
    10 Hz stream with jitter keeps every message, a 50 Hz one every fifth)."""
    keep, last = [], -math.inf
    for k, t in enumerate(times):
        if t - last >= 0.9 / rate_hz:
            keep.append(k)
            last = t
    return np.array(keep, int)


def _interp_angle(t: np.ndarray, tp: np.ndarray, angle: np.ndarray) -> np.ndarray:
    return np.asarray(np.interp(t, tp, np.unwrap(angle)))


MAX_FILL_S = 2.0  # the longest gap RecordedConfig.fill_gaps may fill (s)


def filled(times: np.ndarray, rate_hz: float, gap_s: float) -> np.ndarray:
    """``times`` with frames at ``rate_hz`` added inside every gap of at most ``gap_s`` seconds."""
    if gap_s <= 0 or len(times) < 2:
        return times
    out = [times[:1]]
    for a, b in itertools.pairwise(times):
        if b - a <= gap_s:
            out.append(np.arange(a, b, 1.0 / rate_hz)[1:])
        out.append(np.array([b]))
    return np.concatenate(out)


def track_of(recording: Recording, road_map: RoadMap, rate_hz: float, fill_gaps: float = 0.0) -> Track:
    """The frames of a recording in the map's frame (module docstring, step 1); ``fill_gaps``: frames added in
    gaps up to this long (``RecordedConfig.fill_gaps``)."""
    frame, dropped = road_map.frame, dict(recording.dropped)
    poses = recording.poses_in(frame)
    fixes = recording.gps_in(frame)
    base = filled(recording.pose.t if len(poses) else recording.gps.t, rate_hz, fill_gaps)
    t = base[thin(base, rate_hz)]
    read = len(t)
    if len(fixes):  # frames outside the fixes' span have no GPS to match their plan
        inside = (t >= recording.gps.t[0]) & (t <= recording.gps.t[-1])
        _count(dropped, "before the first or after the last GPS fix", int((~inside).sum()))
        t = t[inside]
        gps = np.column_stack([np.interp(t, recording.gps.t, fixes[:, 0]), np.interp(t, recording.gps.t, fixes[:, 1])])
    if len(poses):
        loc = np.column_stack([np.interp(t, recording.pose.t, poses[:, 0]), np.interp(t, recording.pose.t, poses[:, 1]),
                               _interp_angle(t, recording.pose.t, poses[:, 2])])
        if not len(fixes):
            gps = loc[:, :2].copy()
    else:  # GPS only (a GPX track): the car is where its fixes say, heading where its smoothed track goes
        moving = gaussian_filter1d(gps, GPS_SMOOTHING_S * rate_hz, axis=0, mode="nearest") if len(gps) > 1 else gps
        loc = np.column_stack([gps, _motion_heading(moving, HEADING_BASE_M)])
    yaw = recording.imu.values[:, 0] if len(recording.imu) else np.zeros(0)
    known = np.isfinite(yaw)
    # no IMU heading: the localisation's (the baseline's raster is turned by it)
    imu = _interp_angle(t, recording.imu.t[known], yaw[known]) if known.sum() >= 2 else loc[:, 2].copy()
    if len(recording.speed):
        speed = np.interp(t, recording.speed.t, recording.speed.values[:, 0])
    else:  # from the motion (of the smoothed track where there are no poses: a fix's jitter is no speed)
        speed = _motion_speed(loc[:, :2] if len(poses) else moving, t)
    loc[:, 2] = np.unwrap(loc[:, 2])
    return Track(t, loc, gps, imu, speed, dropped, read)


def _motion_heading(xy: np.ndarray, min_step: float = 0.5) -> np.ndarray:
    """Heading (T,) of a trace from its motion: the direction to the next point at least ``min_step`` metres
    away (the last one's for the last points; held while standing)."""
    heading = np.zeros(len(xy))
    j = 0
    for i in range(len(xy)):
        j = max(j, i)
        while j < len(xy) - 1 and np.linalg.norm(xy[j] - xy[i]) < min_step:
            j += 1
        d = xy[j] - xy[i]
        heading[i] = math.atan2(d[1], d[0]) if np.linalg.norm(d) >= min_step else (heading[i - 1] if i else 0.0)
    return np.unwrap(heading)


def _motion_speed(xy: np.ndarray, t: np.ndarray) -> np.ndarray:
    if len(t) < 2:
        return np.zeros(len(t))
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return np.asarray(np.gradient(s, t))


# ---- the route driven ---------------------------------------------------------------------------------------

def route_of(road_map: RoadMap, edges: Sequence[tuple[int, int]]) -> Route:
    """The route (OSM nodes) through a piece's matched edges, in order; where two consecutive edges do not
    touch (a fix skipped a short edge), the shortest path between them."""
    nodes = [int(edges[0][0]), int(edges[0][1])]
    for u, v in edges[1:]:
        if (u, v) == (nodes[-2], nodes[-1]):
            continue
        if u != nodes[-1]:
            try:
                nodes += [int(n) for n in nx.shortest_path(road_map.graph, nodes[-1], u, weight="length")[1:]]
            except nx.NetworkXNoPath:
                raise TridentError(f"map matching: no way from node {nodes[-1]} to {u}") from None
        nodes.append(int(v))
    nodes = _without_spurs(road_map, nodes)
    xy = road_map.node_xy(nodes)
    return Route(nodes=nodes, xy=xy, length=float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()))


MIN_UTURN_STUB_M = 10.0  # no car turns round in a stub shorter than its turning circle


def _without_spurs(road_map: RoadMap, nodes: list[int]) -> list[int]:
    """The route without out-and-back excursions into edges shorter than MIN_UTURN_STUB_M (x, y, x): a car
    cutting a corner past a short stub is matched into it for a fix or two, and the route would turn there."""
    out: list[int] = []
    for n in nodes:
        out.append(n)
        while len(out) >= 3 and out[-1] == out[-3] and \
                float(road_map.graph.edges[out[-3], out[-2]]["length"]) < MIN_UTURN_STUB_M:
            del out[-2:]
    return out


def pieces(track: Track, edges: Sequence[tuple[int, int] | None], chains: Sequence[tuple[int, int]],
           regions: np.ndarray, config: RecordedConfig, dropped: dict[str, int]) -> list[tuple[np.ndarray, str]]:
    """[(frame indices, split)] of the stretches a recording is cut into (module docstring, step 2);
    ``regions`` (T,) the split of each frame ('' between the regions)."""
    chain = np.full(len(edges), -1)
    for c, (a, b) in enumerate(chains):
        chain[a:b] = c
    out: list[tuple[np.ndarray, str]] = []
    current: list[int] = []

    def close() -> None:
        if not current:
            return
        index = np.array(current)
        xy = track.localisation[index, :2]
        length = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(index) > 1 else 0.0
        if length < config.min_piece_m:
            _count(dropped, f"in a stretch shorter than {config.min_piece_m:g} m", len(index))
        else:
            out.append((index, str(regions[index[0]])))
        current.clear()

    for i in range(len(edges)):
        if edges[i] is None:
            close()
            continue  # counted by the matcher
        if not regions[i]:
            close()
            _count(dropped, "between the train and test regions")
            continue
        if current and (chain[i] != chain[current[-1]] or regions[i] != regions[current[-1]]
                        or track.time[i] - track.time[current[-1]] > config.max_gap_s):
            close()
        current.append(i)
    close()
    return out


class _AtResolution:
    """A semantic raster cropped at the dataset's resolution, whatever its own."""

    def __init__(self, raster: SemanticRaster | TiledGeoTiff, resolution: float) -> None:
        self.raster, self.resolution = raster, resolution

    def crop(self, position: np.ndarray, yaw: float, size: int = GEOMETRY.crop_size,
             resolution: float | None = None) -> np.ndarray:
        return self.raster.crop(position, yaw, size, resolution or self.resolution)

    def outside(self, pose: np.ndarray, size: int) -> float:
        """The share of a crop at ``pose`` that lies outside the raster: an 11 x 11 grid of its pixels taken to
        raster pixels by the crop's own transform (``frames.crop_affine``)."""
        m = crop_affine(pose[:2], float(pose[2]), size, self.resolution, self.raster.origin, self.raster.resolution)
        u, v = np.meshgrid(np.linspace(0.0, size, 11), np.linspace(0.0, size, 11))
        col, row = m @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
        h, w = self.raster.shape
        return float(1.0 - ((col >= 0) & (col <= w) & (row >= 0) & (row <= h)).mean())


MAX_OUTSIDE = 0.25  # a crop with more than this share outside the semantic map is no sample


# ---- the dataset --------------------------------------------------------------------------------------------

def find_recordings(paths: Sequence[str | Path], kind: str | None = None) -> list[Path]:
    """Every recording in ``paths`` (files, bag folders, folders holding them, searched recursively), sorted;
    ``kind`` (bag, csv, gpx) keeps one kind. A drive as a bag and as a table beside it (``X/`` and ``X.csv``, as
    ``generate --recordings`` writes) is read from the bag; the same drive twice otherwise is refused unless
    ``kind`` picks one."""
    if kind is not None and kind not in RECORDING_KINDS:
        raise TridentError(f"kind: expected one of {', '.join(RECORDING_KINDS)}, not {kind!r}")
    found: list[Path] = []
    for path in map(Path, paths):
        if not path.exists():
            raise TridentError(f"{path}: no such recording file or folder")
        _walk(path, kind, found, top=True)
    if not found:
        raise TridentError(f"no recording found in {', '.join(map(str, paths))}")
    return _one_per_drive(found)


RECORDING_KINDS = {"bag": (".bag", ".mcap", ".db3"), "csv": (".csv",), "gpx": (".gpx",)}


def _walk(p: Path, kind: str | None, found: list[Path], top: bool) -> None:
    """Append to ``found`` the recordings of ``kind`` at or under ``p`` (any kind where ``kind`` is None)."""
    from tridentnet.recordings.ros import is_bag

    if is_bag(p) or (p.is_file() and p.suffix.lower() in RECORDING_SUFFIXES):
        if kind is None or (is_bag(p) if kind == "bag" else p.suffix.lower() in RECORDING_KINDS[kind]):
            found.append(p)
    elif p.is_dir():
        for child in sorted(p.iterdir()):
            _walk(child, kind, found, top=False)
    elif top:
        raise TridentError(f"{p}: not a recording (.bag, a ROS 2 bag folder, .db3, .mcap, .csv, .gpx)")


def _one_per_drive(found: list[Path]) -> list[Path]:
    """One recording per drive, sorted: a bag over the table beside it; the same drive twice otherwise refused."""
    from tridentnet.recordings.ros import is_bag

    stems: dict[tuple[Path, str], Path] = {}
    for p in found:
        key = (p.parent, p.stem if p.is_file() else p.name)
        if key in stems and is_bag(stems[key]) != is_bag(p):  # a bag and its table (generate --recordings)
            stems[key] = stems[key] if is_bag(stems[key]) else p  # the bag: its CRS and streams as recorded
        elif key in stems:
            raise TridentError(f"{stems[key]} and {p}: the same drive twice? choose one kind (bag, csv or gpx)")
        else:
            stems[key] = p
    return sorted(stems.values())


def drive_splits(recordings: Sequence[Path], config: RecordedConfig) -> list[str]:
    """The split of each recording: ``train`` / ``test`` for all (``--split train|test``); by drive, the name of
    a ``train`` or ``test`` folder a recording sits in, else the last ``test_share`` of them by name."""
    if config.split in ("train", "test"):
        return [config.split] * len(recordings)
    named = [next((part for part in reversed(p.parent.parts) if part in SPLITS), "") for p in recordings]
    free = [k for k, name in enumerate(named) if not name]
    if len(free) == 1 and len(recordings) == 1:
        raise TridentError("split drive needs two drives or more (or split train or test for one)")
    tests = max(1, round(config.test_share * len(free))) if free and config.test_share > 0 else 0
    for rank, k in enumerate(free):
        named[k] = "test" if rank >= len(free) - tests else "train"
    return named


def from_drives(map_path: str | Path, semantic_path: str | Path, drives: Sequence[str | Path], out: str | Path,
                config: RecordedConfig | None = None, *, topics: Mapping[str, str] | None = None,
                columns: Mapping[str, str] | None = None, crs: str | None = None, kind: str | None = None,
                resolution: float = GEOMETRY.resolution, fix_rate: float | None = None) -> dict[str, Any]:
    """Write the dataset (module docstring); returns its meta.json. Nothing is left at ``out`` on failure.
    ``fix_rate``: GPX tracks' points timed in order at this rate (``recordings.tables.read_gpx``)."""
    from tridentnet.osm.ingest import read_map
    from tridentnet.world.raster import read_semantic_map

    config = config or RecordedConfig()
    if config.split not in SPLIT_RULES:
        raise TridentError(f"split: expected one of {', '.join(SPLIT_RULES)}, not {config.split!r}")
    if config.sample_every < 1:
        raise TridentError(f"sample_every {config.sample_every}: at least 1")
    if not 0.0 <= config.fill_gaps <= MAX_FILL_S:
        raise TridentError(f"fill_gaps: at most {MAX_FILL_S:g} s (a 1 Hz track's gaps), not {config.fill_gaps:g}: "
                           "over longer gaps the road may turn between fixes")
    map_path, semantic_path, out = Path(map_path), Path(semantic_path), Path(out)
    if out.exists() and not is_empty_folder(out):
        raise TridentError(f"{out}: exists and is not empty; choose a new folder")
    recordings = find_recordings(drives, kind)
    splits = drive_splits(recordings, config)
    road_map = read_map(map_path)
    semantic = _AtResolution(read_semantic_map(semantic_path, road_map.frame, bounds=road_map.bounds()), resolution)
    region_rule = RegionSplit.for_map(road_map, 1.0 - config.test_share, config.split_buffer_m)
    existed = out.exists()  # the user's own empty folder (or a link to one) stays, emptied, on failure
    out.resolve().mkdir(parents=True, exist_ok=True)
    (out / INCOMPLETE_MARK).write_text("tridentnet dataset from-drives is writing this dataset\n")
    try:
        drives_meta, counts, skipped = _write_all(out, road_map, semantic, recordings, splits, region_rule, config,
                                                  topics, columns, crs, fix_rate)
    except BaseException:
        with contextlib.suppress(OSError):  # nothing half-written that looks complete, through a link too
            clear_folder(out)
            if not existed:
                out.rmdir()
        raise
    sample = config.sample
    meta = {
        "format": "tridentnet",
        "license": ODBL_NOTICE,
        "recorded": {"name": "tridentnet dataset from-drives", "version": __version__,
                     "map": {"file": map_path.name, "sha256": road_map.sha256},
                     "semantic": {"file": semantic_path.name, "sha256": file_sha256(semantic_path)},
                     "config": asdict(config), "drives": drives_meta, "skipped": skipped},
        "conventions": asdict(dataclasses.replace(GENERATED_CONVENTIONS, resolution=resolution,
                                                  raster_resolution=sample.raster_resolution,
                                                  crop_size=sample.crop_size, raster_size=sample.raster_size)),
        "split": {"by": config.split, **(region_rule.describe() if config.split == "region" else {})},
        "counts": counts,
        "geometry": asdict(dataclasses.replace(dataset_geometry_of(sample), resolution=resolution)),
    }
    (out / "NOTICE.md").write_text(f"# Licence\n\n{ODBL_NOTICE}\n")
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    (out / INCOMPLETE_MARK).unlink()
    return meta


def dataset_geometry_of(sample: SampleConfig) -> Any:
    from tridentnet.generate.generator import GeneratorConfig

    return dataset_geometry(GeneratorConfig(sample=sample))


def sparse_reason(interval: float, config: RecordedConfig) -> str:
    """Why a drive whose frames are ``interval`` seconds apart (median) gives no sample (what may help:
    ``FILL_HINT``, where the gaps are short enough to fill)."""
    fill = ("" if interval <= MAX_FILL_S
            else f"; no sound interpolation fills gaps over {MAX_FILL_S:g} s (the road may turn between fixes)")
    return (f"frames {interval:.3g} s apart (median): a sample needs its drive's frames at most "
            f"{config.max_gap_s:g} s apart ({config.rate_hz:g} Hz frames){fill}")


FILL_HINT = ("; ", Option("fill_gaps", "S"), f" (at most {MAX_FILL_S:g} s) fills the gaps of a 1 Hz track")


def _write_all(out: Path, road_map: RoadMap, semantic: _AtResolution, recordings: Sequence[Path],
               splits: Sequence[str], region_rule: RegionSplit, config: RecordedConfig,
               topics: Mapping[str, str] | None, columns: Mapping[str, str] | None,
               crs: str | None, fix_rate: float | None = None,
               ) -> tuple[list[dict[str, Any]], dict[str, dict[str, int]], dict[str, int]]:
    matcher = Matcher(road_map, config.match)
    origin, shape = raster_grid(road_map, config.raster_margin_m, config.sample.raster_resolution)
    roads = road_raster(road_map, origin, shape, config.sample)
    counts = {split: {"samples": 0, "drives": 0, "segments": 0} for split in SPLITS}
    skipped: dict[str, int] = {}
    fillable = False  # a drive too sparse for samples whose gaps fill_gaps could fill
    drives_meta: list[dict[str, Any]] = []
    lo, hi = road_map.bounds()
    for path, split in tqdm(list(zip(recordings, splits, strict=True)), desc="from-drives", unit="drive",
                            disable=None):
        recording = read_recording(path, topics=topics, columns=columns, crs=crs, fix_rate=fix_rate)
        track = track_of(recording, road_map, config.rate_hz, config.fill_gaps)
        interval = float(np.median(np.diff(track.time))) if len(track.time) > 1 else 0.0
        if interval > config.max_gap_s:  # every frame would be a piece of its own: say why, not "too short"
            fillable = fillable or interval <= MAX_FILL_S
            _count(skipped, sparse_reason(interval, config), len(track.time))
            drives_meta.append({"recording": str(path), "name": recording.name, "frames": track.read, "kept": 0,
                                "segments": [], "skipped": {sparse_reason(interval, config): len(track.time)}})
            continue
        trace = track.localisation[:, :2]
        near = ((trace >= lo - config.match.radius_m) & (trace <= hi + config.match.radius_m)).all(1)
        if not near.any():
            centre = (lo + hi) / 2
            far = float(np.min(np.linalg.norm(trace - centre, axis=1))) if len(trace) else math.nan
            raise TridentError(f"{path}: the drive lies outside the map (its nearest frame is {far / 1000:,.1f} km "
                               f"from the map's centre); is it of another place?")
        dropped = dict(track.dropped)
        match = matcher.match(trace)
        for reason, n in match.dropped.items():
            _count(dropped, f"map matching: {reason}", n)
        regions = region_rule.region(trace) if config.split == "region" else np.full(len(trace), split)
        kept = 0
        segments: list[str] = []
        for index, piece_split in pieces(track, match.edges, match.chains, regions, config, dropped):
            piece = track.take(index)
            edges = [e for e in (match.edges[k] for k in index) if e is not None]
            name = f"{counts[piece_split]['segments']:04d}"
            n = _write_piece(out / piece_split / name, road_map, semantic, route_of(road_map, edges), piece,
                             roads, origin, config, dropped, recording.name)
            counts[piece_split]["segments"] += 1
            counts[piece_split]["samples"] += n
            kept += len(index)
            segments.append(f"{piece_split}/{name}")
        for split_name in {s.split("/")[0] for s in segments}:
            counts[split_name]["drives"] += 1
        for reason, n in dropped.items():
            _count(skipped, reason, n)
        drives_meta.append({"recording": str(path), "name": recording.name, "frames": track.read, "kept": kept,
                            "segments": segments, "skipped": dropped})
    if not any(c["samples"] for c in counts.values()):
        raise TridentError(f"none of the {len(recordings)} drives gave a sample (skipped: "
                           f"{', '.join(f'{n} {r}' for r, n in skipped.items()) or 'nothing'})",
                           *(FILL_HINT if fillable else ()))
    return drives_meta, {k: v for k, v in counts.items() if v["segments"]}, skipped


def _write_piece(folder: Path, road_map: RoadMap, semantic: _AtResolution, route: Route, piece: Track,
                 roads: np.ndarray, origin: np.ndarray, config: RecordedConfig, dropped: dict[str, int],
                 name: str) -> int:
    """One segment from one piece of a drive; returns its samples (before the loader's own choice)."""
    sample = config.sample
    plan = RoutePlan.along(road_map, route, sample.max_node_spacing)
    frames = Frames(time=piece.time, crop_pose=piece.localisation, localisation=piece.localisation, gps=piece.gps,
                    imu_heading=piece.imu_heading, speed=piece.speed)
    s = plan.track_all(piece.gps, piece.localisation[:, 2])
    on_map = np.array([semantic.outside(p, sample.crop_size) <= MAX_OUTSIDE for p in piece.localisation])
    _count(dropped, "off the semantic map (kept as context frames)", int((~on_map).sum()))
    is_sample = on_map & (np.arange(len(s)) % config.sample_every == 0)
    path_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(piece.localisation[:, :2], axis=0), axis=1))])
    labels = path_labels(road_map, route, plan.s[plan.index], s, path_s, piece.localisation[:, 2], sample.horizon_m)
    write_frames(folder, road_map, semantic, route, plan, frames, is_sample, roads, origin, sample, labels, s=s,
                 route_extra={"recording": name,
                              "time": [round(float(piece.time[0]), 3), round(float(piece.time[-1]), 3)]})
    return int(is_sample.sum())
