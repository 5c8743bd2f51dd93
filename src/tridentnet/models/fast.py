"""Fast inference: the trained generator in an inference precision and a graph backend.

``FastGenerator(net, precision=..., backend=...)`` is called like ``net.generate`` on (semantic, plan) and
returns the same :class:`~tridentnet.models.Generation`, in float32:

- precision ``fp32`` (the weights as trained), ``bf16`` (the encoders' weights and activations in bfloat16:
  oneDNN runs the convolutions and matrix products on AMX / AVX512-BF16 where the CPU has them; the CVAE in
  float32) or ``int8`` (dynamic int8 quantisation of the large Linear layers, encoders and fusion; activations
  quantised per call);
- backend ``eager`` (plain PyTorch, inference mode), ``jit`` (a traced, frozen TorchScript graph) or
  ``compile`` (``torch.compile`` with Inductor and frozen weights; the first call compiles, ~10-30 s) or
  ``autotune`` (the same with ``mode="max-autotune"``: Inductor times its own GEMM templates, AMX for bf16,
  against the library kernels and keeps the fastest; compiling takes minutes), or ``onnx`` (the whole
  graph in ONNX Runtime, float32 or static int8: ``tridentnet.models.onnx``; the fastest path on AVX2 CPUs).

``tridentnet.models.auto`` picks among them for the CPU it runs on (``backend="auto"``).

Every combination is checked against the eager float32 model (``tests/test_fast.py``); ``results/speed/README.md``
gives their speed and the test-set metrics of the reduced precisions.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable
from typing import Any, get_args

import torch
from torch import nn

from tridentnet.errors import TridentError
from tridentnet.models import Generation, TrajectoryGenerator
from tridentnet.models.config import Backend, Precision
from tridentnet.models.inputs import Inputs, InputSource

PRECISIONS: tuple[str, ...] = get_args(Precision)
BACKENDS: tuple[str, ...] = get_args(Backend)
# the accuracy a path must keep against eager float32: (metres on every waypoint of every mode, probability).
# float32: 1 mm, float32 rounding in another summation order (ONNX Runtime's blocked convolutions) carried
# through the decoder's 10 steps reaches 0.13 mm on 25-m waypoints; reduced precisions: a quarter metre.
TOLERANCE: dict[str, tuple[float, float]] = {"fp32": (1e-3, 1e-4), "bf16": (0.25, 0.02), "int8": (0.25, 0.02)}


def example_inputs(net: TrajectoryGenerator, batch: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    """Random but fixed inputs of ``net``'s shapes: semantic (batch, S, S) uint8 class ids and the plan:
    (batch, N, 3) float32 for TridentNetV2, (batch, 3, R, R) uint8 (roads and a route) for the raster baseline."""
    g = torch.Generator().manual_seed(0)
    size, nodes = net.config.crop_size, net.config.graph.nodes
    semantic = torch.randint(0, 6, (batch, size, size), generator=g, dtype=torch.uint8)
    if net.plan_key == "raster":
        r = net.config.raster_size
        raster = torch.zeros(batch, 3, r, r, dtype=torch.uint8)
        raster[:, :, :, r // 2 - 6: r // 2 + 6] = 255  # a road up the middle, the route on it to the centre
        raster[:, 0::2, : r // 2, r // 2 - 3: r // 2 + 3] = 0
        raster[:, :, torch.randint(0, r, (r // 4,), generator=g)] = 255  # crossing streets
        return semantic, raster
    plan = torch.cat([torch.randn(batch, nodes, 2, generator=g) * 20, torch.randint(0, 3, (batch, nodes, 1),
                                                                                  generator=g).float()], -1)
    return semantic, plan


class _Generate(nn.Module):
    """(semantic, plan) -> (means, covariances, probabilities, trajectory, chosen), float32 out (chosen: long)."""

    def __init__(self, net: TrajectoryGenerator) -> None:
        super().__init__()
        self.net = net

    def forward(self, semantic: torch.Tensor, plan: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.decode(self.net.context({"semantic": semantic, self.net.plan_key: plan}), semantic)

    def decode(self, h_m: torch.Tensor, semantic: torch.Tensor) -> tuple[torch.Tensor, ...]:
        gen = self.net.generate_from_context(h_m, semantic)
        return (gen.means.float(), gen.covariances.float(), gen.probabilities.float(), gen.trajectory.float(),
                gen.chosen)


class _Context(nn.Module):
    def __init__(self, net: TrajectoryGenerator) -> None:
        super().__init__()
        self.net = net

    def forward(self, semantic: torch.Tensor, plan: torch.Tensor) -> torch.Tensor:
        return self.net.context({"semantic": semantic, self.net.plan_key: plan})


class _Decode(_Generate):
    def forward(self, h_m: torch.Tensor, semantic: torch.Tensor) -> tuple[torch.Tensor, ...]:  # type: ignore[override]
        return self.decode(h_m, semantic)


class FastGenerator:
    """An inference-only copy of ``net`` (the original is left untouched)."""

    def __init__(self, net: TrajectoryGenerator, *, precision: str = "fp32", backend: str = "jit",
                 calibration: Inputs | InputSource | None = None) -> None:
        """``calibration`` (int8 on the onnx backend, needed there): inputs whose activation ranges set the
        quantisation, or a source of them (``models.inputs``; ``training.calibration.MapInputs``)."""
        if precision not in PRECISIONS:
            raise TridentError(f"unknown precision {precision!r}; choose one of {', '.join(PRECISIONS)}")
        if backend not in BACKENDS:
            raise TridentError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        self.config, self.precision, self.backend = net.config, precision, backend
        self.module: Callable[[torch.Tensor, torch.Tensor], Any]
        if backend == "onnx":
            from tridentnet.models.onnx import OnnxGenerator

            self._onnx: OnnxGenerator | None = OnnxGenerator(net, precision=precision, calibration=calibration)
            return
        self._onnx = None
        work = copy.deepcopy(net).eval()
        for p in work.parameters():
            p.requires_grad_(False)
        if precision == "bf16":  # the encoders; the CVAE stays float32 (TrajectoryGenerator.context)
            work.semantic_encoder.to(torch.bfloat16)
            work.plan_encoder.to(torch.bfloat16)
        elif precision == "int8":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                # the large layers only: the decoder reads its weights directly (precomputed input gates)
                spec = {name: torch.ao.quantization.default_dynamic_qconfig for name, m in work.named_modules()
                        if (isinstance(m, nn.Linear) and not name.startswith("cvae."))
                        or name.startswith("cvae.fusion.")}
                work = torch.ao.quantization.quantize_dynamic(work, spec, dtype=torch.qint8)
        module = _Generate(work).eval()
        if backend == "jit":
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                traced = torch.jit.trace(module, example_inputs(net, batch=1), check_trace=False)
                self.module = torch.jit.freeze(traced)
        elif backend in ("compile", "autotune"):
            import torch._dynamo.config as dynamo
            import torch._inductor.config as inductor

            inductor.freezing = True  # weights become constants: oneDNN prepacks them once
            # max-autotune writes a table to stderr for every kernel it times (hundreds of lines): keep it quiet
            inductor.autotune_num_choices_displayed = 0
            inductor.max_autotune_report_choices_stats = False
            # every FastGenerator and batch size compiles the same forward code once; past dynamo's default
            # limit (8) a new one would silently run eager
            dynamo.recompile_limit = max(dynamo.recompile_limit, 256)
            dynamo.accumulated_recompile_limit = max(dynamo.accumulated_recompile_limit, 4096)
            if backend == "compile":
                self.module = torch.compile(module, dynamic=False)
            else:  # max-autotune for the encoders only: its GEMM templates miscompiled the decoder's small
                # products (waypoints off by up to 25 m on a trained model; results/speed/README.md)
                context = torch.compile(_Context(work).eval(), dynamic=False, mode="max-autotune")
                decode = torch.compile(_Decode(work).eval(), dynamic=False)
                self.module = lambda semantic, plan: decode(context(semantic, plan), semantic)
        else:
            self.module = module

    def __call__(self, semantic: torch.Tensor, plan: torch.Tensor) -> Generation:
        """semantic (B, S, S) uint8 class ids, plan (B, P + F, 3) float32 (the raster baseline: (B, 3, R, R)
        uint8) -> the modes, as ``net.generate``."""
        if self._onnx is not None:
            return self._onnx(semantic, plan)
        with torch.inference_mode():
            means, covariances, probabilities, trajectory, chosen = self.module(semantic, plan)
        return Generation(means, covariances, probabilities, trajectory, chosen)
