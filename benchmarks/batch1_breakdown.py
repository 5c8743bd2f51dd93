"""Where the batch-1 time of the fastest inference path goes (results/speed/README.md, "What stands in the way").

    .venv/bin/python benchmarks/batch1_breakdown.py        (~20 s; run it on an otherwise idle machine)

Times each piece of the default TridentNetV2-STPF at batch 1 on its own, median of 5 x 50 calls after a
warm-up: the four convolutions in eager PyTorch (oneDNN) at float32 and bfloat16 with 1 and 2 threads, the
7,744 x 1,024 layer as a bf16 product and with int8 weights (``aten._weight_int8pack_mm``, weight-only), and
the compiled bf16 model's parts (Inductor, frozen weights, as ``FastGenerator(precision="bf16",
backend="compile")``).
"""

from __future__ import annotations

import copy
import statistics
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F
from tridentnet.runtime.fast import _Context, _Decode

from tridentnet.models import build_model
from tridentnet.models.recipes import recipe_model
from tridentnet.runtime.bench import example_batch


def median_ms(fn: Callable[[], object], rounds: int = 5, calls: int = 50) -> float:
    for _ in range(20):
        fn()
    times = []
    for _ in range(rounds * calls):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def convolutions(net: torch.nn.Module) -> None:
    convs = [m for m in net.semantic_encoder.encoder.convs if isinstance(m, torch.nn.Conv2d)]
    size = net.config.semantic.input_size
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for dtype in (torch.float32, torch.bfloat16):
            side, row = size, []
            for conv in convs:
                layer = copy.deepcopy(conv).to(dtype).to(memory_format=torch.channels_last)
                x = torch.randn(1, conv.in_channels, side, side, dtype=dtype).contiguous(
                    memory_format=torch.channels_last)
                macs = conv.out_channels * conv.in_channels * conv.kernel_size[0] ** 2
                side = (side - conv.kernel_size[0]) // conv.stride[0] + 1
                ms = median_ms(lambda layer=layer, x=x: layer(x))
                row.append(f"{ms:.3f} ms ({macs * side * side / 1e6:.0f} M MAC)")
            print(f"convolutions, {str(dtype)[6:]}, {threads} thread(s): " + ", ".join(row))
    torch.set_num_threads(2)


def large_layer(net: torch.nn.Module) -> None:
    fc = net.semantic_encoder.encoder.fc
    weight = fc.weight.detach()
    scale = weight.abs().amax(1) / 127.0
    w_int8 = torch.round(weight / scale[:, None]).clamp(-127, 127).to(torch.int8)
    x = torch.randn(1, fc.in_features, dtype=torch.bfloat16)
    w_bf16, scale_bf16 = weight.to(torch.bfloat16), scale.to(torch.bfloat16)
    bf16 = median_ms(lambda: F.linear(x, w_bf16))
    int8 = median_ms(lambda: torch.ops.aten._weight_int8pack_mm(x, w_int8, scale_bf16))
    mb = weight.numel() / 1e6
    print(f"7,744 x 1,024 layer at batch 1: bf16 weights {bf16:.3f} ms ({2 * mb / bf16:.0f} GB/s), int8 weights "
          f"{int8:.3f} ms ({mb / int8:.0f} GB/s)")


def compiled_parts(net: torch.nn.Module) -> None:
    import torch._inductor.config as inductor

    inductor.freezing = True
    work = copy.deepcopy(net).eval()
    work.semantic_encoder.to(torch.bfloat16)
    work.plan_encoder.to(torch.bfloat16)
    batch = example_batch(net.config, 1)
    semantic, plan = batch["semantic"], batch["plan"]

    class Convs(torch.nn.Module):
        def forward(self, s: torch.Tensor) -> torch.Tensor:
            enc = work.semantic_encoder
            return enc.encoder.convs(enc.preprocess(s))

    class Semantic(torch.nn.Module):
        def forward(self, s: torch.Tensor) -> torch.Tensor:
            return work.semantic_encoder(s)

    class Plan(torch.nn.Module):
        def forward(self, p: torch.Tensor) -> torch.Tensor:
            return work.plan_encoder(p.to(torch.bfloat16))

    class Nothing(torch.nn.Module):
        def forward(self, p: torch.Tensor) -> torch.Tensor:
            return p + 1

    compiled = {name: torch.compile(m.eval(), dynamic=False) for name, m in (
        ("context (both encoders + fusion)", _Context(work)), ("decoder (12 modes x 10 steps)", _Decode(work)),
        ("semantic encoder", Semantic()), ("its four convolutions", Convs()), ("plan encoder", Plan()),
        ("a compiled x + 1 (the call's fixed cost)", Nothing()))}
    with torch.inference_mode():
        h_m = compiled["context (both encoders + fusion)"](semantic, plan).clone()
        args = {"decoder (12 modes x 10 steps)": (h_m,), "plan encoder": (plan,),
                "a compiled x + 1 (the call's fixed cost)": (plan,)}
        for name, fn in compiled.items():
            a = args.get(name, (semantic,) if name != "context (both encoders + fusion)" else (semantic, plan))
            print(f"compiled bf16, {name}: {median_ms(lambda fn=fn, a=a: fn(*a)):.3f} ms")


def main() -> None:
    torch.set_num_threads(2)
    torch.manual_seed(0)
    net = build_model(recipe_model("default")).eval()
    with torch.inference_mode():
        convolutions(net)
        large_layer(net)
    compiled_parts(net)


if __name__ == "__main__":
    main()
