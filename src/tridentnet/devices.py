"""What a torch device can do: float64 everywhere but on Apple's MPS.

Metrics and pixel lookups prefer float64; on a device without it they compute per-sample values in float32 and
the metric classes sum them in float64 on the CPU (``metrics.classes``)."""

from __future__ import annotations

import functools
from pathlib import Path

import torch


def has_float64(device: torch.device) -> bool:
    """Whether tensors on ``device`` can be float64 (every device but Apple's MPS)."""
    return device.type != "mps"


def wide(x: torch.Tensor) -> torch.Tensor:
    """``x`` as float64 where its device has float64, else as float32."""
    return x.double() if has_float64(x.device) else x.float()


@functools.cache
def cpu_has_bf16() -> bool:
    """Whether this CPU computes bfloat16 in hardware (AVX512-BF16 or AMX: Sapphire Rapids and later, Zen 4 and
    later). Elsewhere (AVX2 machines) torch emulates it, slower than float32, so a quick measurement and the tests
    of bfloat16 paths that only compile skip it there. Linux's /proc/cpuinfo flags; False where they cannot be read."""
    try:
        flags = Path("/proc/cpuinfo").read_text(errors="replace").split()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


CPU_FLAGS_OF_INTEREST = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "avx_vnni", "amx_bf16", "amx_int8")


@functools.cache
def cpu_identity() -> dict[str, object]:
    """The CPU model and the vector flags that decide which inference path is fastest (Linux's /proc/cpuinfo;
    ``platform`` elsewhere)."""
    import platform

    name, flags = "", set[str]()
    try:
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and not name:
                name = value.strip()
            elif key.strip() == "flags" and not flags:
                flags = set(value.split())
    except OSError:
        pass
    return {"model": name or platform.processor() or platform.machine() or "cpu",
            "flags": [f for f in CPU_FLAGS_OF_INTEREST if f in flags]}
