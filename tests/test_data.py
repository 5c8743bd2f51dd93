"""The dataset layout, targets built from poses, plan graphs, the cache, and dataset info."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from tridentnet import TridentError
from tridentnet.data.config import LoaderConfig
from tridentnet.data.dataset import TrajectoryDataset, open_split
from tridentnet.data.fixture import FixtureConfig, write_fixture
from tridentnet.data.info import dataset_info
from tridentnet.data.meta import Conventions
from tridentnet.data.plan import plan_features
from tridentnet.data.targets import densify
from tridentnet.frames import ego_to_pixel, inside_crop, quaternion_from_yaw
from tridentnet.semantic import PALETTE, SemanticClass, colors_to_ids, ids_to_colors


def write_sample(seg: Path, j: int, graph: dict, crop: np.ndarray, channel_order: str = "BGR") -> None:
    (seg / "graphs").mkdir(parents=True, exist_ok=True)
    (seg / "semantic").mkdir(parents=True, exist_ok=True)
    (seg / "graphs" / f"{j}.json").write_text(json.dumps(graph))
    Image.fromarray(ids_to_colors(crop, channel_order)).save(seg / "semantic" / f"{j}.png")


def pose(x: float, y: float, yaw: float) -> list[float]:
    return [x, y, 0.0, *quaternion_from_yaw(yaw).tolist()]


def hand_dataset(root: Path, heading_deg: float = 45.0) -> dict:
    """One straight drive: poses 1 m apart at 45 deg (authors' 3 deg offset on the stored yaw), a stopped
    frame, and plan nodes stored in the authors' negated frame."""
    crop = np.full((400, 400), int(SemanticClass.ROAD), dtype=np.uint8)
    crop[:, :150] = SemanticClass.SIDEWALK
    heading = math.radians(heading_deg)
    stored_yaw = heading + math.radians(3.0)
    direction = np.array([math.cos(heading), math.sin(heading)])
    seg = root / "train" / "drive"
    positions = [np.array([100.0, -20.0]) + k * direction for k in range(40)]
    for j, p in enumerate(positions):
        left = np.array([-direction[1], direction[0]])
        node_map = {str(n): p + (n - j) * 5.0 * direction + 2.0 * left for n in range(j - 3, j + 30)}
        nodes = {}
        for n, q in node_map.items():
            d = q - p
            fwd, lft = float(d @ direction), float(d @ left)
            nodes[n] = {"pose": [-fwd, -lft, 0.0]}  # the authors' frame: (-forward, -left)
        graph = {
            "pose": pose(float(p[0]), float(p[1]), stored_yaw),
            "speed": 0.1 if j == 5 else 5.0,
            "road_network": {"nodes": nodes},
            "traversed_path": [int(n) for n in range(j - 3, j + 1)],
            "planned_path": [int(n) for n in range(j + 1, j + 30)] + [99999],  # a missing id is skipped
            "stops": [],
            "signals": [j + 2],
            "crossings": [j + 2, j + 3],
        }
        write_sample(seg, j, graph, crop)
    return {"frames": 40}


def test_targets_match_hand_computed_values(tmp_path: Path, cache_dir: Path) -> None:
    hand_dataset(tmp_path)
    cache = open_split(tmp_path, "train", LoaderConfig(), cache_dir)
    # 40 frames 1 m apart: a full 30 m horizon for j <= 9, the stopped frame 5 is skipped
    assert cache.info["samples"] == 9 and cache.info["skipped_slow"] == 1 and cache.info["skipped_short"] == 30
    assert cache.info["sample"] == [0, 1, 2, 3, 4, 6, 7, 8, 9]
    target = np.asarray(cache.arrays["target"])
    want = np.stack([np.arange(1, 11) * 3.0, np.zeros(10)], -1)
    np.testing.assert_allclose(target, np.broadcast_to(want, target.shape), atol=1e-4)
    history = np.asarray(cache.arrays["history"])
    assert np.isnan(history[0]).all() and np.isnan(history[1]).all()  # less than 3 m driven
    np.testing.assert_allclose(history[3], [-3.0, 0.0], atol=1e-4)


def test_plan_graph_from_authors_json(tmp_path: Path, cache_dir: Path) -> None:
    hand_dataset(tmp_path)
    ds = TrajectoryDataset(open_split(tmp_path, "train", LoaderConfig(), cache_dir), variant="stcpf")
    sample = ds[0]  # j = 0: traversed ids -3..0, planned 1..29
    xy, flags, plan = sample["plan_xy"].numpy(), sample["plan_flags"].numpy(), sample["plan"].numpy()
    assert (flags[:16] == 0).all() and (flags[16:20] > 0).all()  # 4 traversed nodes, front-padded
    np.testing.assert_allclose(xy[16:20], [[-15, 2], [-10, 2], [-5, 2], [0, 2]], atol=1e-4)
    np.testing.assert_allclose(xy[20:], np.stack([np.arange(1, 21) * 5.0, np.full(20, 2.0)], -1), atol=1e-4)
    assert plan[19, 2] == 1 and plan[20, 2] == 0  # traversed / planned
    assert plan[21, 2] == 2  # node 2: signal and crossing, the signal wins
    assert plan[22, 2] == 3  # node 3: crossing
    assert (plan[:16] == 0).all()
    stpf = plan_features(torch.from_numpy(xy[None]), torch.from_numpy(flags[None]), "stpf")[0].numpy()
    pf = plan_features(torch.from_numpy(xy[None]), torch.from_numpy(flags[None]), "pf")[0].numpy()
    assert stpf[21, 2] == 2 and stpf[22, 2] == 0
    assert pf[21, 2] == 0 and pf[19, 2] == 1


def test_targets_follow_a_turn(fixture_dataset: Path, shared_cache: Path) -> None:
    cache = open_split(fixture_dataset, "train", LoaderConfig(), shared_cache)
    segments = cache.info["segments"]
    segment = np.asarray(cache.info["segment"])
    target = np.asarray(cache.arrays["target"])
    spacing = np.linalg.norm(np.diff(np.concatenate([np.zeros((len(target), 1, 2)), target], 1), axis=1), axis=-1)
    assert spacing.min() >= 3.0 - 1e-4 and spacing.max() <= 3.0 + 0.2 + 1e-4
    final_y = {name: target[segment == i, -1, 1] for i, name in enumerate(segments)}
    assert np.abs(final_y["000_straight"]).max() < 1e-3
    assert final_y["001_left"].max() > 10.0 and final_y["001_left"].min() > -1e-3  # left: +y
    assert final_y["002_right"].min() < -10.0 and final_y["002_right"].max() < 1e-3  # right: -y


def test_ground_truth_lies_on_the_road(fixture_dataset: Path, shared_cache: Path) -> None:
    """The drive keeps to its lane: every target waypoint inside the crop is on a drivable cell."""
    cache = open_split(fixture_dataset, "test", LoaderConfig(), shared_cache)
    semantic = np.asarray(cache.arrays["semantic"])
    target = np.asarray(cache.arrays["target"])
    rows, cols = ego_to_pixel(target, 400, 0.2)
    assert inside_crop(rows, cols, 400).all()
    classes = semantic[np.arange(len(target))[:, None], rows, cols]
    assert np.isin(classes, [1, 2, 3]).all()


def test_cache_is_reused_and_invalidated(tmp_path: Path, cache_dir: Path) -> None:
    hand_dataset(tmp_path)
    first = open_split(tmp_path, "train", LoaderConfig(), cache_dir).path
    again = open_split(tmp_path, "train", LoaderConfig(), cache_dir).path
    assert first == again and [p.name for p in cache_dir.iterdir() if p.is_dir()] == [first.name]
    other = open_split(tmp_path, "train", LoaderConfig(spacing=2.0), cache_dir).path
    assert other != first
    (tmp_path / "train" / "drive" / "graphs" / "3.json").write_text(
        (tmp_path / "train" / "drive" / "graphs" / "3.json").read_text().replace('"speed": 5.0', '"speed": 0.0'))
    changed = open_split(tmp_path, "train", LoaderConfig(), cache_dir)
    assert changed.path not in (first, other) and changed.info["skipped_slow"] == 2
    assert not [p for p in cache_dir.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_semantic_png_channel_order(tmp_path: Path) -> None:
    ids = np.arange(6, dtype=np.uint8).repeat(4).reshape(4, 6)
    assert (colors_to_ids(ids_to_colors(ids, "BGR"), "BGR") == ids).all()
    assert (colors_to_ids(ids_to_colors(ids, "RGB"), "RGB") == ids).all()
    noisy = PALETTE[ids].astype(np.int16) + np.random.default_rng(0).integers(-6, 7, (4, 6, 3))
    assert (colors_to_ids(noisy.clip(0, 255).astype(np.uint8)) == ids).all()


def test_meta_json_conventions_round_trip(tmp_path: Path, cache_dir: Path) -> None:
    """The same drive written with our conventions (meta.json) and the authors' loads to the same sample."""
    config = FixtureConfig(splits={"test": 1}, arm=20.0, speed=10.0, stop_frames=0)
    ours = Conventions(heading_offset_deg=0.0, node_frame="ego", channel_order="RGB")
    write_fixture(tmp_path / "ours", config, ours)
    write_fixture(tmp_path / "authors", config)
    assert (tmp_path / "ours" / "meta.json").exists() and not (tmp_path / "authors" / "meta.json").exists()
    a = open_split(tmp_path / "ours", "test", LoaderConfig(), cache_dir)
    b = open_split(tmp_path / "authors", "test", LoaderConfig(), cache_dir)
    for name in ("target", "plan_xy", "plan_flags", "semantic", "raster"):
        np.testing.assert_allclose(np.asarray(a.arrays[name], np.float64), np.asarray(b.arrays[name], np.float64),
                                   atol=1e-4)


def test_dataset_info(fixture_dataset: Path) -> None:
    info = dataset_info(fixture_dataset)
    assert set(info["splits"]) == {"train", "test"}
    train = info["splits"]["train"]
    assert train["segments"] == 3 and train["samples"] > 50
    assert train["skipped"] == train["skipped_slow"] + train["skipped_short"] and train["skipped_slow"] == 3
    assert train["frames"] == train["samples"] + train["skipped"] + train["context_frames"]


def test_layout_errors(tmp_path: Path, cache_dir: Path) -> None:
    with pytest.raises(TridentError, match="no such dataset"):
        dataset_info(tmp_path / "missing")
    (tmp_path / "empty" / "train" / "x").mkdir(parents=True)
    with pytest.raises(TridentError, match="no dataset found"):
        dataset_info(tmp_path / "empty")
    seg = tmp_path / "bad" / "train" / "s"
    (seg / "graphs").mkdir(parents=True)
    (seg / "semantic").mkdir()
    (seg / "graphs" / "0.json").write_text("{not json")
    with pytest.raises(TridentError, match="not readable JSON"):
        open_split(tmp_path / "bad", "train", LoaderConfig(), cache_dir)
    with pytest.raises(TridentError, match="no split 'val'"):
        open_split(tmp_path / "bad", "val", LoaderConfig(), cache_dir)


def test_densify_spacing() -> None:
    positions = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.45], [1.0, 0.45]])
    points, index = densify(positions, 0.2)
    assert index.tolist() == [0, 5, 8, 9]
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    assert steps.max() <= 0.2 + 1e-9
    np.testing.assert_allclose(points[index], positions)


def test_split_cache_pickles_without_its_arrays(fixture_dataset: Path, shared_cache: Path) -> None:
    import pickle

    cache = open_split(fixture_dataset, "test", LoaderConfig(), shared_cache)
    blob = pickle.dumps(TrajectoryDataset(cache))
    assert len(blob) < 100_000  # the memory maps are reopened, not copied (spawned loader workers)
    again = pickle.loads(blob)
    np.testing.assert_array_equal(again[3]["semantic"].numpy(), TrajectoryDataset(cache)[3]["semantic"].numpy())


def test_validation_holds_out_whole_drives(fixture_dataset: Path, shared_cache: Path) -> None:
    from tridentnet.data.dataset import split_validation

    cache = open_split(fixture_dataset, "train", LoaderConfig(), shared_cache)
    train, val = split_validation(cache, 0.1)
    segment = np.asarray(cache.info["segment"])
    assert len(train) and len(val) and len(train) + len(val) == len(cache)
    assert not set(segment[train]) & set(segment[val])  # no drive on both sides
    assert len(set(segment[val])) == 1  # 3 segments, 10 %: one whole drive


def test_near_copies_are_counted_by_place_heading_and_future() -> None:
    from tridentnet.data.info import near_copy_fraction

    straight = np.stack([np.arange(1, 11) * 3.0, np.zeros(10)], -1)
    bend = straight + np.stack([np.zeros(10), np.linspace(0, 5, 10)], -1)
    pose = np.array([[0, 0, 0], [1.0, 0.5, 0.1], [50, 0, 0], [0.5, 0, 0.05], [0.2, 0.2, 2.0]])
    target = np.stack([straight, straight, straight, bend, straight])
    # 0 and 1: close, 6 deg apart, same future -> copies; 2 is far; 3 is close but turns away (ADE 2.5 m);
    # 4 is close but heads 115 deg away
    assert near_copy_fraction(pose, target) == pytest.approx(2 / 5)
    assert near_copy_fraction(pose[:1], target[:1]) == 0.0
