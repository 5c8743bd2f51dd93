"""``tridentnet export``: the model with its preprocessing as one ONNX or TorchScript file.

Inputs: ``semantic`` (B, S, S) uint8 class ids and ``plan`` (B, P + F, 3) float32 (px, py in the ego frame,
metres; the variant's feature code). Outputs: ``modes`` (B, K, H, 2), ``covariances`` (B, K, H, 2, 2),
``probabilities`` (B, K) and ``trajectory`` (B, H, 2) (the mode the model's selection rule picks), all in the
ego frame. The batch size is dynamic.
"""

from __future__ import annotations

import io
import os
import tempfile
import warnings
from pathlib import Path

import torch

from tridentnet.errors import Option, TridentError
from tridentnet.files import check_output, write_atomic
from tridentnet.models import TrajectoryGenerator
from tridentnet.models.fast import example_inputs
from tridentnet.models.onnx import ExportedGenerator, onnx_program
from tridentnet.runtime.config import FORMATS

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
    weight_bytes = sum(p.numel() * p.element_size() for p in module.parameters())

    def write(tmp: Path) -> None:
        if fmt == "torchscript":
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                buffer = io.BytesIO()  # torch's own file writer aborts the process on a failed write
                torch.jit.save(torch.jit.trace(module, example_inputs(net), check_trace=False), buffer)
            tmp.write_bytes(buffer.getvalue())  # a full disk or a capped size: an OSError, one line
            return
        program = onnx_program(net)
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

    write_atomic(out, write, force=force, what=Option("out"))
