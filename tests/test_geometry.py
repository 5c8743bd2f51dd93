"""One owner of the sizes (tridentnet.geometry): every config takes them from it, and a dataset or a sample of
another geometry is refused at the start of train, evaluate and predict, in one line naming both values."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from tridentnet.errors import TridentError
from tridentnet.geometry import GEOMETRY, Geometry


def test_the_geometry_is_the_papers_and_every_config_takes_it() -> None:
    from tridentnet.data.config import LoaderConfig
    from tridentnet.data.meta import Conventions, DatasetMeta
    from tridentnet.generate.samples import SampleConfig
    from tridentnet.models.config import ModelConfig
    from tridentnet.world.config import WorldConfig

    # the paper: 10 waypoints 3 m apart (30 m), 20 traversed and 20 planned nodes; the authors' layout: 400 px
    # crops at 0.2 m/px, 200 px plan rasters at 0.5 m/px (docs/design.md §3)
    assert dataclasses.astuple(GEOMETRY) == (10, 3.0, 20, 20, 400, 0.2, 200, 0.5) and GEOMETRY.horizon_m == 30.0
    assert ModelConfig().geometry == GEOMETRY and ModelConfig(model="tridentnet").geometry == GEOMETRY
    loader, sample, conventions = LoaderConfig(), SampleConfig(), Conventions()
    assert (loader.horizon, loader.spacing, loader.traversed, loader.planned) == (10, 3.0, 20, 20)
    assert (sample.traversed, sample.planned, sample.crop_size, sample.raster_size, sample.raster_resolution,
            sample.horizon_m) == (20, 20, 400, 200, 0.5, 30.0)
    assert (conventions.crop_size, conventions.resolution, conventions.raster_size,
            conventions.raster_resolution) == (400, 0.2, 200, 0.5)
    assert WorldConfig().resolution == 0.2 and DatasetMeta().geometry == GEOMETRY


def test_a_dataset_of_another_geometry_is_refused_naming_both(tmp_path: Path, model_file: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    from tridentnet.cli import main
    from tridentnet.data.fixture import FixtureConfig, write_fixture

    data = tmp_path / "small-crops"
    write_fixture(data, FixtureConfig(splits={"train": 2, "test": 2}, crop_size=300, seed=0))
    assert json.loads((data / "meta.json").read_text())["conventions"]["crop_size"] == 300
    for args in (["train", "--data", str(data), "--out", str(tmp_path / "run"), "--epochs", "1"],
                 ["evaluate", "--checkpoint", str(model_file), "--data", str(data)]):
        capsys.readouterr()
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "its geometry is not TridentNetV2-STPF's: crop_size 300 (the model's: 400)" in err[0]
    assert not (tmp_path / "run").exists()  # refused before the run folder was made


def test_a_sample_at_another_resolution_is_refused(tmp_path: Path, model_file: Path) -> None:
    import tridentnet
    from tridentnet.data.fixture import FixtureConfig, write_fixture
    from tridentnet.data.meta import Conventions

    data = tmp_path / "coarse"
    small = FixtureConfig(splits={"train": 1, "test": 1}, arm=30.0, speed=10.0, stop_frames=3, seed=0)
    write_fixture(data, small, conventions=Conventions(resolution=0.25))
    sample = tridentnet.read_sample(next((data / "test").glob("*/graphs/*.json")))
    assert sample.resolution == 0.25
    model = tridentnet.load(model_file)
    with pytest.raises(TridentError, match=r"a crop at 0.25 m/px .*trained at 0.2 m/px"):
        model.predict(sample)
    model.predict(dataclasses.replace(sample, resolution=None))  # a crop made by hand: its shape is checked


def test_a_recorded_geometry_must_agree_with_the_conventions(tmp_path: Path) -> None:
    from tridentnet.data.meta import DatasetMeta

    (tmp_path / "meta.json").write_text(json.dumps({"format": "tridentnet", "conventions": {"crop_size": 400},
                                                    "geometry": {**dataclasses.asdict(GEOMETRY), "crop_size": 300}}))
    with pytest.raises(TridentError, match="geometry and conventions disagree: crop_size 300 vs 400"):
        DatasetMeta.load(tmp_path)
    (tmp_path / "meta.json").write_text(json.dumps({"format": "tridentnet",
                                                    "geometry": {**dataclasses.asdict(GEOMETRY), "planned": 12}}))
    assert DatasetMeta.load(tmp_path).geometry == Geometry(planned=12)
