"""``tridentnet export``: the model with its preprocessing as one ONNX or TorchScript file.

Inputs: ``semantic`` (B, S, S) uint8 class ids and ``plan`` (B, P + F, 3) float32 (px, py in the ego frame,
metres; the variant's feature code). Outputs: ``modes`` (B, K, H, 2), ``covariances`` (B, K, H, 2, 2),
``probabilities`` (B, K) and ``trajectory`` (B, H, 2) (the mode the model's selection rule picks), all in the
ego frame. The batch size is dynamic.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path

import torch
from torch import nn

from tridentnet.errors import TridentError
from tridentnet.files import check_output, write_atomic
from tridentnet.models import TrajectoryGenerator
from tridentnet.models.fast import example_inputs
from tridentnet.runtime.config import FORMATS

INPUTS = ("semantic", "plan")
OUTPUTS = ("modes", "covariances", "probabilities", "trajectory")
OPSET = 18


class ExportedGenerator(nn.Module):
    """(semantic, plan) -> (modes, covariances, probabilities, trajectory): ``generate`` with plain tensors."""

    def __init__(self, net: TrajectoryGenerator) -> None:
        super().__init__()
        if net.config.model != "tridentnet_v2":
            raise TridentError(f"export: {net.config.name} takes a rasterized plan; export supports TridentNetV2")
        self.net = net.eval()

    def forward(self, semantic: torch.Tensor, plan: torch.Tensor) -> tuple[torch.Tensor, ...]:
        gen = self.net.generate_from_context(self.net.context({"semantic": semantic, "plan": plan}), semantic)
        return gen.means, gen.covariances, gen.probabilities, gen.trajectory


ONNX_SINGLE_FILE_BYTES = 1_500_000_000  # below ONNX's 2 GB protobuf limit, the weights stay inside the file


def export(net: TrajectoryGenerator, out: Path, fmt: str, force: bool = False) -> None:
    """Write the model to ``out`` through tridentnet.files.write_atomic (no half-written file under the final
    name, no link followed). An ONNX model under 1.5 GB of weights (ours: 46 MB) is one self-contained file;
    a larger one keeps its weights in ``out.data`` beside it, under that final name."""
    if fmt not in FORMATS:
        raise TridentError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    module = ExportedGenerator(net)
    for p in module.parameters():
        p.requires_grad_(False)
    inputs = example_inputs(net)
    weight_bytes = sum(p.numel() * p.element_size() for p in module.parameters())

    def write(tmp: Path) -> None:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if fmt == "torchscript":
                torch.jit.save(torch.jit.trace(module, inputs, check_trace=False), str(tmp))
                return
            batch = torch.export.Dim("batch", min=1, max=4096)
            program = torch.onnx.export(module, inputs, None, input_names=list(INPUTS), output_names=list(OUTPUTS),
                                        dynamic_shapes={"semantic": {0: batch}, "plan": {0: batch}},
                                        opset_version=OPSET, dynamo=True, verbose=False, optimize=True)
        assert program is not None  # the dynamo exporter returns the program it built
        if weight_bytes < ONNX_SINGLE_FILE_BYTES:
            program.save(str(tmp), external_data=False)
        else:  # saved under the final name in a private folder, so the model file names its weights file rightly
            with tempfile.TemporaryDirectory(dir=out.parent, prefix=f".{out.name}.") as folder:
                program.save(str(Path(folder) / out.name), external_data=True)
                for data in Path(folder).iterdir():
                    if data.name != out.name:
                        check_output(out.parent / data.name, "the ONNX weights", force)
                        os.replace(data, out.parent / data.name)
                os.replace(Path(folder) / out.name, tmp)

    write_atomic(out, write, force=force, what="--out")
