"""The generator as an ONNX graph, run by ONNX Runtime: the fast path on CPUs without bfloat16 hardware.

``OnnxGenerator(net, precision="fp32" | "int8")`` is called like ``FastGenerator`` on (semantic, plan). The
graph is the whole ``generate`` (class-id lookup, both encoders, the CVAE's 12 modes, the mode selection), so
one ``InferenceSession.run`` replaces a few hundred PyTorch calls; ONNX Runtime's graph optimisations fuse
its layers (convolutions with their activations, in its blocked NCHWc layout).

``int8`` is ONNX Runtime's static quantisation (``onnxruntime.quantization.quantize_static``, QDQ format) of
the encoders' large layers only -- the four convolutions, the 7,744 x 1,024 layer and the plan MLP -- with
per-channel weights at 7 bits (``reduce_range``: AVX2's ``vpmaddubsw`` adds pairs of u8 x s8 products in 16
bits and saturates with full 8-bit weights) and activation ranges calibrated on class-id crops and plans
(``tridentnet.models.calibration``: crops of the embedded Helsinki map, or a dataset's own). The CVAE stays
float32: its waypoints are metres up to 30 m.

Building a graph takes half a minute (the export ~25 s, the int8 calibration ~15 s more), so the files are kept in the
user cache (``tridentnet.files.user_cache_dir``), named by a digest of the weights, the config and the
library versions.
"""

from __future__ import annotations

import hashlib
import json
import logging
import tempfile
import warnings
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tridentnet.errors import TridentError
from tridentnet.files import user_cache_dir, write_atomic
from tridentnet.models.networks import Generation, TrajectoryGenerator

INPUTS = ("semantic", "plan")
OUTPUTS = ("modes", "covariances", "probabilities", "trajectory")
OPSET = 18
ONNX_PRECISIONS = ("fp32", "int8")
CALIBRATION_SAMPLES = 64
# the layers int8 quantises, by their module path in the exported graph's node names
QUANTISED_SCOPES = ("net.semantic_encoder", "net.plan_encoder.mlp")


class ExportedGenerator(nn.Module):
    """(semantic, plan) -> (modes, covariances, probabilities, trajectory[, chosen]): ``generate`` with plain
    tensors, the graph ``tridentnet export`` writes and ``OnnxGenerator`` runs (``chosen``: the mode's index)."""

    def __init__(self, net: TrajectoryGenerator, with_chosen: bool = False) -> None:
        super().__init__()
        if net.config.model != "tridentnet_v2":
            raise TridentError(f"export: {net.config.name} takes a rasterized plan; export supports TridentNetV2")
        self.net = net.eval()
        self.with_chosen = with_chosen

    def forward(self, semantic: torch.Tensor, plan: torch.Tensor) -> tuple[torch.Tensor, ...]:
        gen = self.net.generate_from_context(self.net.context({"semantic": semantic, "plan": plan}), semantic)
        out = (gen.means, gen.covariances, gen.probabilities, gen.trajectory)
        return (*out, gen.chosen) if self.with_chosen else out


def model_digest(net: TrajectoryGenerator) -> str:
    """sha256 of the weights, the config and the versions a built graph depends on (its cache key)."""
    import onnxruntime

    h = hashlib.sha256()
    h.update(json.dumps(asdict(net.config), sort_keys=True, default=str).encode())
    h.update(f"torch {torch.__version__} onnxruntime {onnxruntime.__version__} opset {OPSET}".encode())
    for name, tensor in sorted(net.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:24]


def onnx_program(net: TrajectoryGenerator, with_chosen: bool = False) -> Any:
    """The dynamo exporter's ``ONNXProgram`` of ``generate`` with a dynamic batch size (optimised: constants
    folded, ~350 nodes; ~25 s on two cores). ``tridentnet export`` saves it; the onnx backend caches it."""
    from tridentnet.models.fast import example_inputs

    module = ExportedGenerator(net, with_chosen=with_chosen)
    for p in module.parameters():
        p.requires_grad_(False)
    batch = torch.export.Dim("batch", min=1, max=4096)
    outputs = [*OUTPUTS, "chosen"] if with_chosen else list(OUTPUTS)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.onnx.export(module, example_inputs(net), None, input_names=list(INPUTS), output_names=outputs,
                                    dynamic_shapes={"semantic": {0: batch}, "plan": {0: batch}},
                                    opset_version=OPSET, dynamo=True, verbose=False, optimize=True)
    assert program is not None  # the dynamo exporter returns the program it built
    return program


def write_onnx(net: TrajectoryGenerator, out: Path) -> None:
    """The float32 graph, with ``chosen`` as a fifth output, as one file (46 MB of weights inside)."""
    onnx_program(net, with_chosen=True).save(str(out), external_data=False)


def _quantised_nodes(model: Any) -> list[str]:
    """The encoders' convolutions and large products, found by the module path the exporter records."""
    nodes = []
    for n in model.graph.node:
        scope = next((p.value for p in n.metadata_props if p.key == "pkg.torch.onnx.name_scopes"), "")
        if n.op_type in ("Conv", "Gemm", "MatMul") and any(s in scope for s in QUANTISED_SCOPES):
            nodes.append(n.name)
    return nodes


def quantise(source: Path, out: Path, calibration: tuple[torch.Tensor, torch.Tensor]) -> None:
    """Static int8 (QDQ) of the encoders' convolutions and large products, calibrated on ``calibration``
    (semantic (N, S, S) uint8, plan (N, P + F, 3)), one sample a step as the graph runs online."""
    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    nodes = _quantised_nodes(onnx.load(str(source)))
    if len(nodes) < 7:  # 4 convolutions, the 7,744 x 1,024 layer, the plan MLP's two
        raise TridentError(f"int8: found {len(nodes)} of the encoders' 7 large layers in the exported graph")
    semantic, plan = calibration

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.items = iter(range(len(semantic)))

        def get_next(self) -> dict[str, np.ndarray] | None:
            i = next(self.items, None)
            return None if i is None else {"semantic": semantic[i : i + 1].numpy(), "plan": plan[i : i + 1].numpy()}

    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # the quantiser logs advice on the root logger
    try:
        quantize_static(str(source), str(out), Reader(), quant_format=QuantFormat.QDQ, nodes_to_quantize=nodes,
                        per_channel=True, reduce_range=True, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8)
    finally:
        root.setLevel(level)


def onnx_file(net: TrajectoryGenerator, precision: str,
              calibration: tuple[torch.Tensor, torch.Tensor] | None = None) -> Path:
    """The graph of ``net`` in ``precision`` from the user cache, built there first if missing. ``calibration``
    (int8 only): inputs whose activation ranges the quantiser reads; None: crops of the embedded map."""
    if precision not in ONNX_PRECISIONS:
        raise TridentError(f"the onnx backend runs precision {' or '.join(ONNX_PRECISIONS)}, not {precision!r}")
    folder = user_cache_dir() / "onnx"
    folder.mkdir(parents=True, exist_ok=True)
    digest = model_digest(net)
    fp32 = folder / f"{digest}-fp32.onnx"
    if not fp32.exists():
        write_atomic(fp32, lambda tmp: write_onnx(net, tmp), force=True, what="the ONNX cache")
    if precision == "fp32":
        return fp32
    tag = "helsinki" if calibration is None else _inputs_digest(calibration)
    int8 = folder / f"{digest}-int8-{tag}.onnx"
    if not int8.exists():
        if calibration is None:
            from tridentnet.models.calibration import map_inputs

            calibration = map_inputs(net.config, CALIBRATION_SAMPLES)
        data = calibration
        with tempfile.TemporaryDirectory() as tmp:  # the quantiser writes its own scratch files beside it
            def write(path: Path) -> None:
                quantise(fp32, Path(tmp) / "q.onnx", data)
                Path(tmp, "q.onnx").replace(path)

            write_atomic(int8, write, force=True, what="the ONNX cache")
    return int8


def _inputs_digest(inputs: tuple[torch.Tensor, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for t in inputs:
        h.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()[:12]


class OnnxGenerator:
    """``net``'s generate in ONNX Runtime on the CPU, float32 or int8 (the original ``net`` is untouched)."""

    def __init__(self, net: TrajectoryGenerator, *, precision: str = "fp32", threads: int = 0,
                 calibration: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
        import onnxruntime as ort

        if net.config.model != "tridentnet_v2":
            raise TridentError("the onnx backend runs TridentNetV2 (graph plan)")
        self.config, self.precision = net.config, precision
        self.path = onnx_file(net, precision, calibration)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.log_severity_level = 3  # no warnings about the quantiser's unused initialisers
        self.session = ort.InferenceSession(str(self.path), options, providers=["CPUExecutionProvider"])

    def __call__(self, semantic: torch.Tensor, plan: torch.Tensor) -> Generation:
        """semantic (B, S, S) uint8 class ids, plan (B, P + F, 3) float32 -> the modes, as ``net.generate``."""
        feed: dict[str, Any] = {"semantic": np.ascontiguousarray(semantic.cpu().numpy(), np.uint8),
                                "plan": np.ascontiguousarray(plan.detach().cpu().numpy(), np.float32)}
        means, covariances, probabilities, trajectory, chosen = (torch.from_numpy(a)
                                                                 for a in self.session.run(None, feed))
        return Generation(means, covariances, probabilities, trajectory, chosen)
