"""The dataset generator: presets, the region split, ground truth on the road, and determinism."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from tridentnet.data.config import LoaderConfig
from tridentnet.data.dataset import open_split
from tridentnet.data.info import dataset_info
from tridentnet.frames import ego_to_pixel, inside_crop
from tridentnet.generate.generator import generate, preset_config
from tridentnet.geometry import GEOMETRY
from tridentnet.osm.town import TownConfig, write_town
from tridentnet.world.config import WorldConfig


@pytest.fixture(scope="module")
def town(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("town") / "town.osm"
    write_town(path, TownConfig(blocks_x=4, blocks_y=4, seed=1))
    return path


def quiet(preset: str, samples: int, seed: int = 0):  # type: ignore[no-untyped-def]
    """A preset without perception noise, so ground truth must lie on drivable cells."""
    config = preset_config(preset, samples, seed)
    return dataclasses.replace(config, world=dataclasses.replace(config.world, noise_blobs_per_km2=0.0,
                                                                   noise_holes_per_km2=0.0))


@pytest.fixture(scope="module")
def nominal(town: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gen") / "nominal"
    generate(town, out, quiet("nominal", 240), workers=2)
    return out


def test_sizes_layout_and_meta(nominal: Path) -> None:
    info = dataset_info(nominal)
    assert info["splits"]["train"]["samples"] == 164 and info["splits"]["test"]["samples"] == 76
    meta = json.loads((nominal / "meta.json").read_text())
    assert meta["conventions"]["node_frame"] == "ego" and meta["conventions"]["heading_offset_deg"] == 0.0
    assert "ODbL" in meta["license"] and meta["generator"]["map"]["sha256"]
    assert meta["counts"]["train"]["samples"] == 164
    graph = json.loads(next((nominal / "train").glob("*/graphs/0.json")).read_text())
    for key in ("pose", "speed", "road_network", "traversed_path", "planned_path", "stops", "signals", "crossings",
                "timestamp", "true_pose", "gps_latlon", "imu_heading", "maneuver", "junction"):
        assert key in graph


def test_train_and_test_come_from_different_regions(nominal: Path) -> None:
    split = json.loads((nominal / "meta.json").read_text())["split"]
    axis = 0 if split["axis"] == "east" else 1
    for name, side in (("train", -1), ("test", 1)):
        coords = [json.loads(f.read_text())["true_pose"][axis] for f in (nominal / name).glob("*/graphs/*.json")]
        offsets = (np.array(coords) - split["threshold_m"]) * side
        assert offsets.min() > split["buffer_m"] - 10.0  # the drive keeps to its region (lanes: a few m)


def test_ground_truth_on_drivable_cells_3m_apart(nominal: Path, cache_dir: Path) -> None:
    cache = open_split(nominal, "train", LoaderConfig(), cache_dir)
    target = np.asarray(cache.arrays["target"])
    semantic = np.asarray(cache.arrays["semantic"])
    gaps = np.linalg.norm(np.diff(np.concatenate([np.zeros((len(target), 1, 2)), target], 1), axis=1), axis=-1)
    assert gaps.min() >= 3.0 - 1e-4 and gaps.max() <= 3.3
    rows, cols = ego_to_pixel(target, 400, 0.2)
    assert inside_crop(rows, cols, 400).all()
    classes = semantic[np.arange(len(target))[:, None], rows, cols]
    assert np.isin(classes, [1, 2, 3]).mean() > 0.995


def test_intersection_preset_keeps_junction_samples(town: Path, tmp_path: Path) -> None:
    out = tmp_path / "intersection"
    generate(town, out, quiet("intersection", 120), workers=1)
    info = dataset_info(out)
    assert info["splits"]["train"]["samples"] == 79 and info["splits"]["train"]["context_frames"] > 0
    for f in (out / "train").glob("*/graphs/*.json"):
        g = json.loads(f.read_text())
        if g["is_sample"]:
            assert g["junction"] in ("three_way", "four_way")


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


# The bytes the generator and the fixture wrote before the house was rebuilt (issue 36), computed by that older
# code on a 2-core AMD EPYC (AVX2). NumPy computes sin, cos and exp with other kernels where the CPU has AVX-512
# (its SVML paths), which may round the last bit differently; there the digests are not pinned (yet) and the test
# checks determinism alone. The package version is in meta.json: a new version changes the digest.
PINNED = {
    "avx2": {"generate": "316705264087033df1b83fbd4fdea4c8442655fccc64cb9639921a8ad611c84a",
             "fixture": "395d3bd69b0ad8faf09899bf9b63a32925a1918f2c5d428b58bd1fade27e470d"},
}


def _numpy_kernels() -> str:
    from numpy._core._multiarray_umath import __cpu_features__ as features

    return "avx512" if features.get("AVX512_SKX") else "avx2" if features.get("AVX2") else "other"


def test_same_seed_same_bytes(town: Path, tmp_path: Path) -> None:
    """... also with --recordings, which adds the drives as recordings elsewhere and changes no dataset byte."""
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate(town, a, preset_config("nominal", 60, seed=5), workers=2)
    generate(town, b, preset_config("nominal", 60, seed=5), workers=1, recordings=tmp_path / "rec")
    generate(town, c, preset_config("nominal", 60, seed=6), workers=2)
    assert _digest(a) == _digest(b)
    _recordings_match_the_frames(b, tmp_path / "rec")
    assert _digest(a) != _digest(c)
    meta = json.loads((a / "meta.json").read_text())
    assert meta.pop("geometry") == dataclasses.asdict(GEOMETRY)  # the one block the redesign added
    # and the one setting added since (issue 38: the localisation's heading error, 0.1 deg as before)
    assert meta["generator"]["config"]["drive"].pop("localisation_yaw_sigma_deg") == 0.1
    # and the study's two ablation switches (issue 35), at the paper's choices
    sample = meta["generator"]["config"]["sample"]
    assert (sample.pop("raster_heading"), sample.pop("plan_heading")) == ("imu", "route")
    if _numpy_kernels() in PINNED:  # else the same bytes as the code before the redesign wrote
        (a / "meta.json").write_text(json.dumps(meta, indent=2))
        assert _digest(a) == PINNED[_numpy_kernels()]["generate"]


def test_the_fixture_writes_the_bytes_it_always_wrote(fixture_dataset: Path) -> None:
    """The session's fixture (conftest.SMALL) holds the bytes the code before the redesign wrote."""
    if _numpy_kernels() not in PINNED:
        pytest.skip(f"no digest pinned for NumPy's {_numpy_kernels()} kernels")
    assert _digest(fixture_dataset) == PINNED[_numpy_kernels()]["fixture"]


def test_generate_refuses_a_non_empty_folder(town: Path, tmp_path: Path) -> None:
    from tridentnet import TridentError

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(TridentError, match="not empty"):
        generate(town, tmp_path / "x", preset_config("nominal", 60), workers=1)
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"
    assert WorldConfig().resolution == 0.2


def test_generate_follows_a_link_to_a_folder_not_made_yet(town: Path, tmp_path: Path) -> None:
    from tridentnet import TridentError

    (tmp_path / "link").symlink_to(tmp_path / "scratch" / "set")
    generate(town, tmp_path / "link", preset_config("nominal", 30), workers=1)
    assert (tmp_path / "scratch" / "set" / "meta.json").is_file()
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(TridentError, match="cannot create the folder"):
        generate(town, tmp_path / "file" / "set", preset_config("nominal", 30), workers=1)


def _circumradius(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Radius of the circle through three points (..., 2), from the triangle's sides and area."""
    ab, bc, ca = (np.linalg.norm(x, axis=-1) for x in (b - a, c - b, a - c))
    cross = (b - a)[..., 0] * (c - a)[..., 1] - (b - a)[..., 1] * (c - a)[..., 0]
    return np.asarray(ab * bc * ca / np.maximum(2.0 * np.abs(cross), 1e-12))


def test_no_ground_truth_turns_tighter_than_a_car(nominal: Path) -> None:
    from tridentnet.drive.config import DriveConfig

    target = np.asarray(open_split(nominal, "train", LoaderConfig()).arrays["target"])  # (N, H, 2)
    origin = np.zeros_like(target[:, :1])
    pts = np.concatenate([origin, target], 1)
    radius = _circumradius(pts[:, :-2], pts[:, 1:-1], pts[:, 2:])
    # waypoints 3 m apart sample the path coarsely: a 5 m arc reads as at least ~4.8 m through them
    assert radius.min() >= 0.95 * DriveConfig().min_turn_radius, radius.min()


def test_limit_curvature_rounds_a_right_angle() -> None:
    from scipy.ndimage import gaussian_filter1d

    from tridentnet.drive.simulator import STEP, curvature, limit_curvature
    from tridentnet.world.geometry import resample

    corner = resample(np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 30.0]]), STEP)
    assert 1.0 / curvature(corner).max() < 1.0
    rounded = limit_curvature(corner, 5.0)
    assert 1.0 / curvature(gaussian_filter1d(rounded, 2, axis=0, mode="nearest")).max() >= 5.0
    assert np.abs(rounded[:40] - corner[:40]).max() < 1e-6  # far from the corner: untouched


def test_route_heading_at_a_dead_end_follows_the_leg_driven() -> None:
    from tridentnet.generate.samples import route_heading

    # east into a dead end at x = 10, then back west: both neighbours of the end node coincide
    nodes = np.array([[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [5.0, 0.0], [0.0, 0.0]])
    nodes_s = np.array([0.0, 5.0, 10.0, 15.0, 20.0])
    assert route_heading(nodes, nodes_s, 2, 9.0) == pytest.approx(0.0)  # arriving: east
    assert abs(route_heading(nodes, nodes_s, 2, 11.0)) == pytest.approx(np.pi)  # leaving: west
    assert route_heading(nodes, nodes_s, 1, 5.0) == pytest.approx(0.0)  # an ordinary node: its tangent
    assert route_heading(nodes, nodes_s, 0, 0.0) == pytest.approx(0.0)  # the route's first node


def test_planned_nodes_lie_ahead_and_traversed_behind(nominal: Path) -> None:
    """Everywhere, the next planned node is ahead of the closest one along the plan's own x axis, except at
    the apex of a U-turn (where the next node lies behind by definition)."""
    ahead = behind = 0
    for graph_path in sorted(nominal.glob("*/*/graphs/*.json")):
        graph = json.loads(graph_path.read_text())
        nodes = graph["road_network"]["nodes"]
        if not graph["planned_path"] or not graph["traversed_path"]:
            continue
        nxt = nodes[str(graph["planned_path"][0])]["pose"]
        last = nodes[str(graph["traversed_path"][-1])]["pose"]
        if graph["maneuver"] == "u_turn":
            continue
        ahead += nxt[0] > last[0]
        behind += nxt[0] <= last[0]
    assert ahead > 100 and behind == 0, (ahead, behind)


def test_maneuver_labels_come_from_the_path_turning() -> None:
    from tridentnet.generate.samples import single_turns

    def path(*legs: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Headings (rad) every 0.5 m of straight (0 deg) and turning legs: (length m, degrees turned)."""
        steps, h = [0.0], 0.0
        for length, degrees in legs:
            n = int(length / 0.5)
            for _ in range(n):
                h += np.radians(degrees) / n
                steps.append(h)
        heading = np.array(steps)
        return heading, np.arange(len(heading)) * 0.5

    double_left = path((5, 0), (8, 90), (10, 0), (8, 90))  # 180 deg net, but two turns
    assert [round(t) for t in single_turns(*double_left)] == [90, 90]
    s_bend = path((5, 0), (6, 30), (6, -30), (5, 0))  # 0 deg net
    assert [round(t) for t in single_turns(*s_bend)] == [30, -30]
    u_turn = path((3, 0), (16, 180))
    assert [round(t) for t in single_turns(*u_turn)] == [180]


def test_an_unfinished_generation_is_refused_not_misread(nominal: Path, tmp_path: Path) -> None:
    import shutil

    from tridentnet import TridentError
    from tridentnet.data.meta import INCOMPLETE_MARK

    assert not (nominal / INCOMPLETE_MARK).exists()  # a finished dataset carries no mark
    killed = tmp_path / "killed"
    shutil.copytree(nominal / "train", killed / "train")  # what a SIGKILL leaves: drives, no meta.json ...
    (killed / INCOMPLETE_MARK).write_text("")  # ... and the generator's mark
    with pytest.raises(TridentError, match="did not finish"):
        open_split(killed, "train", LoaderConfig(), tmp_path / "cache")


def test_warp_map_moves_every_point_about_the_centre(town: Path) -> None:
    from tridentnet.osm.ingest import read_map
    from tridentnet.osm.warp import warp_map

    road_map = read_map(town)
    matrix = np.array([[2.0, 0.0], [0.0, 0.5]])  # twice as wide, half as tall
    warped = warp_map(road_map, matrix)
    lo, hi = road_map.bounds()
    centre = (lo + hi) / 2
    node = next(iter(road_map.xy))
    dx, dy = road_map.xy[node] - centre
    assert np.allclose(warped.xy[node], centre + np.array([2.0 * dx, 0.5 * dy]))
    a, b, attrs = next(iter(road_map.graph.edges(data=True)))
    ex, ey = road_map.xy[b] - road_map.xy[a]
    assert warped.graph.edges[a, b]["length"] == pytest.approx(np.hypot(2.0 * ex, 0.5 * ey))
    assert warped.graph.edges[a, b]["lanes"] == attrs["lanes"] and set(warped.graph) == set(road_map.graph)
    if road_map.sidewalks:
        sx, sy = road_map.sidewalks[0][0] - centre
        assert np.allclose(warped.sidewalks[0][0], centre + np.array([2.0 * sx, 0.5 * sy]))
    assert np.allclose(road_map.xy[node] - centre, [dx, dy])  # the original is untouched


def test_random_stretch_stays_within_its_amount() -> None:
    from tridentnet.osm.warp import random_stretch

    rng = np.random.default_rng(0)
    for _ in range(50):
        m = random_stretch(rng, 0.2)
        assert np.allclose(m, m.T)  # a pure stretch: no rotation, no mirror
        assert ((np.linalg.eigvalsh(m) >= 0.8 - 1e-9) & (np.linalg.eigvalsh(m) <= 1.2 + 1e-9)).all()


def test_warped_training_drives_leave_the_test_split_alone(town: Path, tmp_path: Path) -> None:
    """--warps spreads the training drives over stretched maps, inside the training region of the map as it is;
    the test split is byte for byte the one without warps (and without --train-samples)."""
    from tridentnet.osm.ingest import read_map

    plain, warped = tmp_path / "plain", tmp_path / "warped"
    generate(town, plain, preset_config("nominal", 80, seed=3, sample_every=8), workers=1)
    # and a larger training split (--train-samples) moves neither the split line nor the test split
    generate(town, warped, preset_config("nominal", 80, seed=3, sample_every=8, warps=2, train_samples=90), workers=2)
    assert _digest(plain / "test") == _digest(warped / "test")
    meta = json.loads((warped / "meta.json").read_text())
    assert meta["generator"]["config"]["warps"] == 2 and meta["counts"]["train"]["samples"] == 90
    assert meta["split"] == json.loads((plain / "meta.json").read_text())["split"]
    routes = [json.loads(f.read_text()) for f in sorted((warped / "train").glob("*/route.json"))]
    assert any("map_warp" in r for r in routes) and any("map_warp" not in r for r in routes)
    road_map, split = read_map(town), meta["split"]
    axis = 0 if split["axis"] == "east" else 1
    for r in routes:  # every node of every training route in the training region of the unstretched map
        coords = road_map.node_xy(r["osm_nodes"])[:, axis]
        assert (coords < split["threshold_m"] - split["buffer_m"]).all()


def _recordings_match_the_frames(data: Path, recordings: Path) -> None:
    """Every drive's bag and CSV hold its frames' clock, GPS fixes and localisation poses."""
    from tridentnet.recordings import read_recording

    segments = sorted(data.glob("*/[0-9][0-9][0-9][0-9]"))
    assert segments and "ODbL" in (recordings / "NOTICE.md").read_text()
    for segment in segments:
        frames = [json.loads((segment / "graphs" / f"{j}.json").read_text())
                  for j in range(len(list((segment / "graphs").glob("*.json"))))]
        for path in (recordings / segment.parent.name / segment.name, recordings / segment.parent.name /
                     f"{segment.name}.csv"):
            rec = read_recording(path, crs="EPSG:32632")
            assert len(rec.gps) == len(frames)
            np.testing.assert_allclose(rec.gps.t, [f["timestamp"] for f in frames], atol=1e-3)
            np.testing.assert_allclose(rec.gps.values[:, :2], [f["gps_latlon"] for f in frames], atol=1e-12)
