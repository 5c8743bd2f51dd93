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


def test_same_seed_same_bytes(town: Path, tmp_path: Path) -> None:
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    generate(town, a, preset_config("nominal", 60, seed=5), workers=2)
    generate(town, b, preset_config("nominal", 60, seed=5), workers=1)
    generate(town, c, preset_config("nominal", 60, seed=6), workers=2)
    assert _digest(a) == _digest(b)
    assert _digest(a) != _digest(c)


def test_generate_refuses_a_non_empty_folder(town: Path, tmp_path: Path) -> None:
    from tridentnet import TridentError

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(TridentError, match="not empty"):
        generate(town, tmp_path / "x", preset_config("nominal", 60), workers=1)
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"
    assert WorldConfig().resolution == 0.2
