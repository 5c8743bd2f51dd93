"""Shared fixtures: a small synthetic dataset written once per test session, and its cache folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tridentnet.data.fixture import FixtureConfig, write_fixture

# inference "auto" means the model as trained in the suite (tests/test_auto.py measures for real), and nothing
# the suite builds lands in the user's own cache
os.environ["TRIDENTNET_FASTPATH"] = "fp32/eager"
os.environ.setdefault("TRIDENTNET_CACHE", str(Path(__import__("tempfile").mkdtemp(prefix="tridentnet-tests-"))))

SMALL = FixtureConfig(splits={"train": 3, "test": 3}, arm=30.0, speed=10.0, stop_frames=3, seed=0)


@pytest.fixture(scope="session")
def fixture_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("fixture")
    write_fixture(root, SMALL)
    return root


@pytest.fixture(scope="session")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untrained default TridentNetV2-STPF (seed 0) as model.safetensors."""
    import torch

    from tridentnet.models import ModelConfig, build_model
    from tridentnet.models.io import save_model

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("model") / "model.safetensors"
    save_model(build_model(ModelConfig()), path)
    return path


@pytest.fixture()
def cache_dir(tmp_path: Path) -> Path:
    return tmp_path / "cache"


@pytest.fixture(scope="session")
def shared_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cache")
