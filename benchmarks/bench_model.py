"""Model speed on this machine: training throughput and batch-1 inference latency (medians after warm-up).

    python benchmarks/bench_model.py [--model tridentnet_v2|tridentnet] [--threads N] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from tridentnet.models import ModelConfig, build_model


def batch_of(size: int, model: str) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    batch = {
        "semantic": torch.randint(0, 6, (size, 400, 400), generator=g, dtype=torch.uint8),
        "target": torch.cumsum(torch.rand(size, 10, 2, generator=g) * 3, 1),
    }
    if model == "tridentnet":
        batch["raster"] = torch.randint(0, 256, (size, 3, 200, 200), generator=g, dtype=torch.uint8)
    else:
        batch["plan"] = torch.randn(size, 40, 3, generator=g) * 10
    return batch


def timed(fn, warmup: int, repeats: int) -> float:  # type: ignore[no-untyped-def]
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--model", default="tridentnet_v2", choices=("tridentnet_v2", "tridentnet"))
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net = build_model(ModelConfig(model=args.model))
    opt = torch.optim.Adam(net.parameters(), lr=9e-4)
    train_batch = batch_of(args.batch_size, args.model)

    def train_step() -> None:
        loss = net(train_batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step = timed(train_step, warmup=3, repeats=10)
    net.eval()
    one = batch_of(1, args.model)
    with torch.inference_mode():
        latency = timed(lambda: net.generate(one), warmup=10, repeats=100)
    result = {
        "model": args.model,
        "threads": torch.get_num_threads(),
        "train_samples_per_s": args.batch_size / step,
        "train_step_ms": step * 1e3,
        "batch1_generate_ms": latency * 1e3,
    }
    print(json.dumps(result) if args.json else "\n".join(f"{k:>22}: {v}" for k, v in result.items()))


if __name__ == "__main__":
    main()
