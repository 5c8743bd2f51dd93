"""The Python API (load, read_sample, predict), the authors' weights imported, and the exported model."""

from __future__ import annotations

import pickle
import warnings
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
import torch

import tridentnet
from test_reference import REFERENCE, _reference_weights  # the tests' own helper
from tridentnet.cli import main
from tridentnet.data.config import LoaderConfig
from tridentnet.data.dataset import TrajectoryDataset, open_split
from tridentnet.models import ModelConfig, build_model
from tridentnet.models.encoders import pil_bilinear
from tridentnet.models.io import save_model
from tridentnet.semantic import PALETTE


@pytest.fixture(scope="module")
def vector() -> dict[str, np.ndarray]:
    with np.load(REFERENCE / "vector-1.npz") as data:
        return dict(data)


@pytest.fixture(scope="module")
def authors_pth(tmp_path_factory: pytest.TempPathFactory, vector: dict[str, np.ndarray]) -> Path:
    """The seeded reference weights as the authors distribute theirs: a plain state_dict in a .pth."""
    path = tmp_path_factory.mktemp("authors") / "att-stpf.pth"
    torch.save(_reference_weights(int(vector["seed"])), path)
    return path


def _sample_json(root: Path, split: str, segment: str, j: int) -> Path:
    return root / split / segment / "graphs" / f"{j}.json"


def test_pil_bilinear_is_pils_resize_bit_for_bit(vector: dict[str, np.ndarray]) -> None:
    """Their encoder input was made by PIL (resize BILINEAR of the 8-bit RGB crop, then normalised)."""
    rgb = torch.from_numpy(vector["semantic_rgb"]).permute(0, 3, 1, 2).float()
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    ours = ((pil_bilinear(rgb, 200) / 255.0 - 0.5) - mean) / std
    np.testing.assert_allclose(ours.numpy(), vector["semantic_input"], atol=1e-6)


def test_imported_weights_reproduce_the_authors_outputs_from_our_inputs(
        authors_pth: Path, vector: dict[str, np.ndarray], tmp_path: Path, reference_threads: None) -> None:
    out = tmp_path / "att.safetensors"
    assert main(["import-weights", str(authors_pth), "--out", str(out)]) == 0
    model = tridentnet.load(out)
    assert model.config.frame == "authors" and model.config.recipe == "reference"
    plan = torch.from_numpy(vector["plan"]).clone()  # (6, 40, 3): their codes as they are (3 appears too)
    plan[..., :2] *= -1  # our inputs: class ids, and the plan in our ego frame
    with torch.no_grad():
        gen = model.net.generate({"semantic": torch.from_numpy(vector["semantic_ids"]), "plan": plan})
    # our frame is theirs with both axes negated; covariances are the same either way. 1e-4 m: float32 sums
    # over the 7744 x 1024 layer in another order (measured 7e-6)
    np.testing.assert_allclose(-gen.means.numpy(), vector["mu"], atol=1e-4)
    np.testing.assert_allclose(gen.covariances.numpy(), vector["cov"], atol=1e-5)
    np.testing.assert_allclose(gen.probabilities.numpy(), vector["prior_probs"], atol=1e-5)
    np.testing.assert_allclose(-gen.trajectory.numpy(), vector["generate"], atol=1e-4)
    # through the API (flags instead of codes: the STPF codes 0-2 only) and from the .pth directly
    keep = plan[0, :, 2] < 3
    flags = ((plan[0, :, :2].abs().sum(-1) > 0) | keep).numpy().astype(np.uint8)
    flags |= (plan[0, :, 2] == 1).numpy().astype(np.uint8) * 2 | (plan[0, :, 2] == 2).numpy().astype(np.uint8) * 4
    sample = tridentnet.Sample(vector["semantic_ids"][0], plan[0, :, :2].numpy() * keep[:, None].numpy(), flags)
    via_api = model.predict(sample)
    direct = tridentnet.load(authors_pth).predict(sample)
    np.testing.assert_allclose(direct.modes, via_api.modes, atol=1e-6)


def test_import_refuses_what_is_not_their_weights(authors_pth: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    class Payload:
        def __reduce__(self):  # type: ignore[no-untyped-def]
            return (Path("/tmp/tridentnet-pwned").touch, ())

    hostile = tmp_path / "hostile.pth"
    hostile.write_bytes(pickle.dumps({"a": Payload()}))
    weights = torch.load(authors_pth, weights_only=True)
    short = tmp_path / "short.pth"
    torch.save({k: v for k, v in weights.items() if "gru" not in k}, short)
    wrong = tmp_path / "wrong.pth"
    torch.save({**weights, "map_encoder.fc_merged1.weight": torch.zeros(3, 3)}, wrong)
    for path, message in ((hostile, "refused"), (short, "missing"), (wrong, "shape"),
                          (tmp_path / "none.pth", "no such")):
        with warnings.catch_warnings(record=True) as caught:  # a warning would be a second line on stderr
            warnings.simplefilter("always")
            assert main(["import-weights", str(path), "--out", str(tmp_path / "x.safetensors")]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
        assert not caught, [str(w.message) for w in caught]
    assert not Path("/tmp/tridentnet-pwned").exists() and not (tmp_path / "x.safetensors").exists()


def test_read_sample_and_predict_agree_with_the_loader(fixture_dataset: Path, model_file: Path,
                                                       shared_cache: Path) -> None:
    """The API reads a sample through its own path (JSON + PNG); the training loader through the cache."""
    cache = open_split(fixture_dataset, "test", LoaderConfig(), shared_cache)
    data = TrajectoryDataset(cache, "stpf")
    model = tridentnet.load(str(model_file))
    for row in (0, len(data) // 2, len(data) - 1):
        segment = cache.info["segments"][cache.info["segment"][row]]
        sample = tridentnet.read_sample(_sample_json(fixture_dataset, "test", segment, cache.info["sample"][row]))
        item = data[row]
        np.testing.assert_array_equal(sample.semantic, item["semantic"].numpy())
        np.testing.assert_allclose(sample.plan_xy, item["plan_xy"].numpy(), atol=1e-6)
        pred = model.predict(sample)
        with torch.no_grad():
            gen = model.net.generate({k: v[None] for k, v in item.items()})
        np.testing.assert_allclose(pred.modes, gen.means[0].numpy(), atol=1e-5)
        assert pred.best == int(gen.probabilities[0].argmax())
        np.testing.assert_allclose(pred.trajectory, pred.modes[pred.best])
        assert pred.probabilities.sum() == pytest.approx(1.0, abs=1e-5)


def test_predict_validates_its_inputs(model_file: Path) -> None:
    model = tridentnet.load(model_file)
    ids = np.zeros((400, 400), np.uint8)
    xy, flags = np.zeros((40, 2), np.float32), np.ones(40, np.uint8)
    model.predict(tridentnet.Sample(ids, xy, flags))
    bad = [(np.zeros((300, 300), np.uint8), xy, flags, "(400, 400)"),
           (np.full((400, 400), len(PALETTE), np.uint8), xy, flags, "class ids must lie in 0..5"),
           (ids.astype(np.float32), xy, flags, "integer class ids"),
           (ids, np.zeros((39, 2), np.float32), flags, "plan_xy (40, 2)"),
           (ids, np.full((40, 2), np.nan, np.float32), flags, "finite"),
           (ids, xy, np.zeros(40, np.uint8), "no node is present")]
    for semantic, plan_xy, plan_flags, message in cast(list[tuple[Any, Any, Any, str]], bad):
        with pytest.raises(tridentnet.TridentError, match=message.replace("(", r"\(").replace(")", r"\)")):
            model.predict(tridentnet.Sample(semantic, plan_xy, plan_flags))
    with pytest.raises(tridentnet.TridentError, match="expected a Sample"):
        model.predict([])
    with pytest.raises(tridentnet.TridentError, match="graphs"):
        tridentnet.read_sample("somewhere/12.png")


def test_predict_command(fixture_dataset: Path, model_file: Path, tmp_path: Path,
                         capsys: pytest.CaptureFixture[str]) -> None:
    sample = next(p for p in sorted((fixture_dataset / "test").glob("*/graphs/*.json")))
    out = tmp_path / "pred.json"
    assert main(["predict", "--checkpoint", str(model_file), "--sample", str(sample), "--json", str(out)]) == 0
    assert "waypoint 10" in capsys.readouterr().out
    import json

    pred = json.loads(out.read_text())
    assert len(pred["trajectory"]) == 10 and len(pred["modes"]) == 12
    assert main(["predict", "--checkpoint", str(tmp_path / "nope.safetensors"), "--sample", str(sample)]) == 2
    assert "no such model file" in capsys.readouterr().err


@pytest.mark.parametrize("config", [ModelConfig(), None], ids=["default", "authors"])
def test_onnx_export_runs_without_this_package(config: ModelConfig | None, authors_pth: Path,
                                               tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Exported ONNX and TorchScript files give the network's outputs at any batch size. The authors' model is
    exported as a model over 1.5 GB would be, its weights in m.onnx.data under that final name."""
    ort = pytest.importorskip("onnxruntime")
    if config is None:
        import onnx

        from tridentnet.runtime import export as export_module

        monkeypatch.setattr(export_module, "ONNX_SINGLE_FILE_BYTES", 0)
    if config is None:
        source = authors_pth
        net = tridentnet.load(authors_pth).net
        weights = tmp_path / "m.safetensors"
        save_model(net, weights)
    else:
        torch.manual_seed(1)
        net = build_model(config).eval()
        weights = tmp_path / "m.safetensors"
        save_model(net, weights)
        source = weights
    assert source.exists()
    onnx_file, ts_file = tmp_path / "m.onnx", tmp_path / "m.pt"
    assert main(["export", str(weights), "--out", str(onnx_file)]) == 0
    if config is None:  # external weights, named finally (not after the temporary file the model was written to)
        assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("m.onnx")) == ["m.onnx", "m.onnx.data"]
        graph = onnx.load(str(onnx_file), load_external_data=False).graph
        assert {e.value for t in graph.initializer for e in t.external_data if e.key == "location"} == {"m.onnx.data"}
    assert main(["export", str(weights), "--format", "torchscript", "--out", str(ts_file)]) == 0
    session = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    scripted = torch.jit.load(str(ts_file))
    g = torch.Generator().manual_seed(5)
    for batch in (1, 3):  # exported with a batch of 2: the batch is dynamic
        semantic = torch.randint(0, 6, (batch, 400, 400), generator=g, dtype=torch.uint8)
        plan = torch.cat([torch.randn(batch, 40, 2, generator=g) * 15, torch.ones(batch, 40, 1)], -1)
        outs = session.run(None, {"semantic": semantic.numpy(), "plan": plan.numpy()})
        with torch.no_grad():
            gen = net.generate({"semantic": semantic, "plan": plan})
            traced = scripted(semantic, plan)
        for got, want in zip(outs, (gen.means, gen.covariances, gen.probabilities, gen.trajectory), strict=True):
            np.testing.assert_allclose(got, want.numpy(), atol=1e-4)
        for got, want in zip(traced, (gen.means, gen.covariances, gen.probabilities, gen.trajectory), strict=True):
            np.testing.assert_allclose(got.numpy(), want.numpy(), atol=1e-5)


def test_a_model_file_loads_and_predicts_without_lightning(model_file: Path, fixture_dataset: Path) -> None:
    """``tridentnet.load`` of a ``.safetensors`` and ``predict`` import no Lightning, and build the network once
    (the shapes check before it builds one on the meta device: no memory, no weights); nor does reading a dataset
    (``tridentnet.data``: its DataModule is the training code's)."""
    import subprocess
    import sys

    sample = next((fixture_dataset / "test").glob("*/graphs/*.json"))
    code = f"""
import sys
import tridentnet.models.networks as networks
built = []
original = networks.build_model
def counted(config):
    net = original(config)
    built.append(next(net.parameters()).device.type)
    return net
networks.build_model = counted
import tridentnet.models.io
tridentnet.models.io.build_model = networks.build_model
import tridentnet
model = tridentnet.load({str(model_file)!r})
model.predict(tridentnet.read_sample({str(sample)!r}))
import tridentnet.data.dataset, tridentnet.data.cache, tridentnet.data.info
print(built.count("cpu"), sorted(m for m in sys.modules if m.split(".")[0] in ("lightning", "pytorch_lightning")))
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "1 []"
