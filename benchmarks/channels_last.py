"""A training step with the conv stacks reading their input as given (as before) against channels-last (what
training does now), interleaved in one process on the default recipe's models, batch 32 (medians after warm-up).

    python benchmarks/channels_last.py [--threads N] [--rounds R]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import torch

from tridentnet.models import build_model, encoders
from tridentnet.models.recipes import recipe_model
from tridentnet.runtime.bench import example_batch

CHANNELS_LAST = encoders.ConvEncoder.embed


def as_given_embed(self: encoders.ConvEncoder, x: torch.Tensor) -> torch.Tensor:
    """The embedding as it ran before: the convs read their input in the layout it arrives in (the raster NCHW,
    the semantic crop already channels-last from its table lookup)."""
    x = self.convs(x).flatten(1)
    return torch.nn.functional.leaky_relu(self.fc(x))


def step(net: torch.nn.Module, opt: torch.optim.Optimizer, batch: dict[str, torch.Tensor], layout: str) -> float:
    """One training step's seconds, the convs reading ``layout``."""
    embed = CHANNELS_LAST if layout == "channels-last" else as_given_embed
    encoders.ConvEncoder.embed = embed  # type: ignore[method-assign]
    start = time.perf_counter()
    net(dict(batch))["loss"].backward()
    opt.step()
    opt.zero_grad()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--rounds", type=int, default=8)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for model in ("tridentnet", "tridentnet_v2"):
        config = dataclasses.replace(recipe_model("default"), model=model)
        assert config.raster.dropout == 0 and config.semantic.dropout == 0  # as_given_embed leaves dropout out
        torch.manual_seed(0)
        net = build_model(config).train()
        opt = torch.optim.Adam(net.parameters(), lr=1e-4, fused=True)
        batch = example_batch(config, 32)
        batch["raster"] = torch.randint(0, 256, (32, 3, config.raster_size, config.raster_size), dtype=torch.uint8)

        times: dict[str, list[float]] = {"as given": [], "channels-last": []}
        for layout in [*times, *times]:  # warm-up
            step(net, opt, batch, layout)
        for _ in range(args.rounds):
            for layout, samples in times.items():
                samples.append(step(net, opt, batch, layout))
        encoders.ConvEncoder.embed = CHANNELS_LAST  # type: ignore[method-assign]
        before, after = (statistics.median(t) for t in times.values())
        print(f"{config.name:22s} training step, batch 32, {args.threads} threads: as given {before:.3f} s, "
              f"channels-last {after:.3f} s ({before / after:.2f}x)")


if __name__ == "__main__":
    main()
