"""Shared fixtures: a small synthetic dataset written once per test session, and its cache folder."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

from tridentnet.data.fixture import FixtureConfig, write_fixture

# inference "auto" means the model as trained in the suite (tests/test_auto.py measures for real), and nothing
# the suite builds lands in the user's own cache
os.environ["TRIDENTNET_FASTPATH"] = "fp32/eager"
# under pytest-xdist (`tasks.py test` runs two workers on two cores) each worker gets its share of the cores:
# two workers of two spinning OpenMP threads each on two cores run torch many times slower, not twice
if os.environ.get("PYTEST_XDIST_WORKER"):
    _threads = max(1, (os.cpu_count() or 1) // int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    os.environ.setdefault("OMP_NUM_THREADS", str(_threads))
    os.environ.setdefault("MKL_NUM_THREADS", str(_threads))
    import torch

    torch.set_num_threads(_threads)
# one cache folder for the whole run, made by the controller (or a plain pytest) and inherited by the xdist
# workers: an ONNX graph exported once serves them all (its writes are atomic); the controller removes it at the
# end (pytest_sessionfinish below), so no run leaves its ~130 MB in /tmp
_OWN_CACHE: Path | None = None
if "TRIDENTNET_CACHE" not in os.environ:
    _OWN_CACHE = Path(tempfile.mkdtemp(prefix="tridentnet-tests-"))
    os.environ["TRIDENTNET_CACHE"] = str(_OWN_CACHE)


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if _OWN_CACHE is not None and not os.environ.get("PYTEST_XDIST_WORKER"):
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


@pytest.fixture(autouse=True)
def _working_directory_kept():  # type: ignore[no-untyped-def]
    """A test that moves into its tmp_path must move back (monkeypatch.chdir): a passed test's folder is removed,
    and a process the suite starts later in a removed folder cannot load torch."""
    before = os.getcwd()
    yield
    assert os.getcwd() == before, "the test left the working directory changed: use monkeypatch.chdir"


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


@pytest.fixture(scope="module")
def reference_threads():  # type: ignore[no-untyped-def]
    """Two torch threads while the authors' test vector is reproduced: it agrees to 1e-5 there, while float32
    sums taken in another order (one thread, as an xdist worker has) differ by up to 1.5e-5."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)
