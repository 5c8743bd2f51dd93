"""The online generator against the dataset generator (one code path), re-planning, and replay."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

import tridentnet
from tridentnet.cli import main
from tridentnet.data.layout import read_semantic
from tridentnet.data.meta import DatasetMeta
from tridentnet.data.plan import plan_from_graph
from tridentnet.generate.generator import generate, preset_config
from tridentnet.osm.ingest import read_map
from tridentnet.osm.town import TownConfig, write_town
from tridentnet.runtime.online import OnlineConfig, OnlineGenerator, SemanticRaster
from tridentnet.runtime.replay import dataset_world, read_frames


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("online")
    town = folder / "town.osm"
    write_town(town, TownConfig(blocks_x=4, blocks_y=4, seed=2))
    config = preset_config("nominal", 60, 0)
    config = dataclasses.replace(config, samples={"train": 60, "test": 30})
    generate(town, folder / "data", config, workers=1)
    return town, folder / "data"


def test_online_steps_rebuild_the_dataset_samples(drives: tuple[Path, Path], model_file: Path) -> None:
    """Fed a generated drive's poses, GPS fixes and IMU headings, every step's plan graph and crop are the ones
    the dataset generator wrote for that frame (its JSON and PNG, read back by the loader's readers)."""
    town, data = drives
    road_map = read_map(town)
    world, sample_config = dataset_world(DatasetMeta.load(data), road_map)
    model = tridentnet.load(model_file)
    compared = 0
    for segment in sorted((data / "test").iterdir())[:3]:
        route, frames = read_frames(segment, road_map)
        online = OnlineGenerator(model, road_map, world, route=route, config=OnlineConfig(sample=sample_config))
        for frame in frames:
            step = online.step(frame.pose, frame.gps, frame.imu_heading, frame.time)
            graph = json.loads((segment / "graphs" / f"{frame.j}.json").read_text())
            want_xy, want_flags = plan_from_graph(graph, 20, 20, "ego")
            np.testing.assert_allclose(step.sample.plan_xy, want_xy, atol=2e-4)  # the JSON keeps 4 decimals
            np.testing.assert_array_equal(step.sample.plan_flags, want_flags)
            png = segment / "semantic" / f"{frame.j}.png"
            if png.is_file():
                np.testing.assert_array_equal(step.sample.semantic, read_semantic(png, "RGB", 400))
                compared += 1
            assert not step.replanned
        assert step.arrived and step.remaining_m < 5.0  # the drive ends at the destination
    assert compared >= 5


def test_online_replans_off_route_and_runs_on_a_semantic_raster(drives: tuple[Path, Path], model_file: Path,
                                                               tmp_path: Path) -> None:
    town, data = drives
    road_map = read_map(town)
    world, _ = dataset_world(DatasetMeta.load(data), road_map)
    raster = SemanticRaster(world.raster, world.origin, world.config.resolution)
    raster.write(tmp_path / "world.png")
    read_back = SemanticRaster.read(tmp_path / "world.png")
    np.testing.assert_array_equal(read_back.raster, world.raster)
    np.testing.assert_allclose(read_back.origin, world.origin)
    ids = sorted(road_map.xy)
    online = OnlineGenerator(tridentnet.load(model_file), road_map, read_back, start=ids[0], destination=ids[-1])
    first = online.route.nodes[0]
    start_xy = road_map.xy[first]
    step = online.step(np.array([*start_xy, 0.0]), start_xy, 0.0, 0.0)
    assert not step.replanned and step.prediction.modes.shape == (12, 10, 2)
    np.testing.assert_array_equal(step.sample.semantic, world.crop(start_xy, 0.0, 400))
    far = next(road_map.xy[n] for n in ids if min(np.linalg.norm(online.plan.nodes - road_map.xy[n], axis=1)) > 60)
    step = online.step(np.array([*far, 0.0]), far, 0.0, 0.1)  # the car left the route: a new one from here
    assert step.replanned and online.route.nodes[-1] == ids[-1]
    assert np.linalg.norm(online.route.xy[0] - far) < 1.0
    with pytest.raises(ValueError, match="finite pose"):
        online.step(np.array([np.nan, 0.0, 0.0]), far, 0.0, 0.2)


def test_replay_command(drives: tuple[Path, Path], model_file: Path, tmp_path: Path,
                        capsys: pytest.CaptureFixture[str]) -> None:
    town, data = drives
    segment = sorted((data / "test").iterdir())[0].name
    out = tmp_path / "strip.png"
    args = ["replay", "--map", str(town), "--checkpoint", str(model_file), "--data", str(data),
            "--segment", f"test/{segment}", "--out", str(out), "--json", str(tmp_path / "r.json"),
            "--cache-dir", str(tmp_path / "cache")]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "p50" in printed and "p99" in printed and "ADE" in printed
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["scores"]["crops_equal_to_dataset"] == 1.0 and report["frames"] > 10
    assert out.stat().st_size > 1000
    assert main([*args[:-2], "--segment", "test/nope", "--force"]) == 2
    assert "no such segment" in capsys.readouterr().err


def test_replay_on_a_geotiff_of_the_dataset_world_gives_the_dataset_crops(
        drives: tuple[Path, Path], model_file: Path, tmp_path: Path) -> None:
    pytest.importorskip("rasterio")
    town, data = drives
    segment = sorted((data / "test").iterdir())[0].name
    assert main(["map", "semantic", str(town), "--data", str(data), "--out", str(tmp_path / "world.tif")]) == 0
    args = ["replay", "--map", str(town), "--checkpoint", str(model_file), "--data", str(data), "--segment",
            f"test/{segment}", "--semantic", str(tmp_path / "world.tif"), "--json", str(tmp_path / "r.json"),
            "--cache-dir", str(tmp_path / "cache")]
    assert main(args) == 0
    assert json.loads((tmp_path / "r.json").read_text())["scores"]["crops_equal_to_dataset"] == 1.0


def test_online_generator_from_files(drives: tuple[Path, Path], model_file: Path, tmp_path: Path) -> None:
    pytest.importorskip("rasterio")
    town, data = drives
    assert main(["map", "semantic", str(town), "--data", str(data), "--out", str(tmp_path / "world.tif")]) == 0
    ids = sorted(read_map(town).xy)
    online = OnlineGenerator.from_files(model_file, town, tmp_path / "world.tif", start=ids[0], destination=ids[-1])
    xy = online.plan.nodes[0]
    step = online.step(np.array([*xy, 0.0]), xy, 0.0, 0.0)
    assert step.prediction.modes.shape == (12, 10, 2) and step.trajectory_map.shape == (10, 2)
    world, _ = dataset_world(DatasetMeta.load(data), read_map(town))
    np.testing.assert_array_equal(step.sample.semantic, world.crop(xy, 0.0, 400))


def test_replay_a_new_drive_between_two_points(drives: tuple[Path, Path], model_file: Path, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    town, _ = drives
    road_map = read_map(town)
    ids = sorted(road_map.xy)
    args = ["replay", "--map", str(town), "--checkpoint", str(model_file), "--from", str(ids[0]), "--to",
            str(ids[len(ids) // 2]), "--json", str(tmp_path / "r.json")]
    assert main(args) == 0
    assert "p99" in capsys.readouterr().out
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["frames"] > 20 and report["scores"]["samples"] > 0
    assert main(["replay", "--map", str(town), "--checkpoint", str(model_file)]) == 2
    assert "give --data" in capsys.readouterr().err


def test_replay_of_a_drive_on_a_stretched_map_gives_its_dataset_crops(model_file: Path, tmp_path: Path) -> None:
    """A training drive of `generate --warps` ran on a stretched copy of the map; replay finds the stretch in
    its route.json and rebuilds the same crops."""
    from tridentnet.runtime.replay import replay

    town = tmp_path / "town.osm"
    write_town(town, TownConfig(blocks_x=4, blocks_y=4, seed=2))
    config = dataclasses.replace(preset_config("nominal", 60, 0, sample_every=16, warps=1),
                                 samples={"train": 60, "test": 30})
    generate(town, tmp_path / "data", config, workers=1)
    warped = [f.parent.name for f in sorted((tmp_path / "data" / "train").glob("*/route.json"))
              if "map_warp" in json.loads(f.read_text())]
    assert warped
    result = replay(tridentnet.load(model_file), read_map(town), tmp_path / "data", f"train/{warped[0]}",
                    cache_dir=tmp_path / "cache", progress=False)
    assert result["scores"]["samples"] > 0 and result["scores"]["crops_equal_to_dataset"] == 1.0
