"""``tridentnet bench``: the speed table of results/speed/README.md, measured on the machine it runs on.

Every line is timed after a warm-up, as the median of repeated runs (the spread is the interquartile range),
with its baselines measured in the same process and interleaved with it, so the ratios hold even on a busy
machine. It reports; it never fails on timing.
"""

from __future__ import annotations

import functools
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tridentnet.data.dataset import SplitCache, TrajectoryDataset
from tridentnet.devices import cpu_has_bf16, cpu_identity
from tridentnet.models import ModelConfig, TrajectoryGenerator, build_model
from tridentnet.models.fast import FastGenerator
from tridentnet.models.recipes import recipe_model
from tridentnet.training.calibration import MapInputs


def forward_macs(config: ModelConfig) -> int:
    """Multiply-accumulates of one forward pass (``generate``) per sample, layer by layer."""
    macs, size, ch = 0, config.semantic.input_size, config.semantic.in_channels
    for out, k, s in zip(config.semantic.channels, config.semantic.kernels, config.semantic.strides, strict=True):
        size = (size - k) // s + 1
        macs += size * size * out * ch * k * k
        ch = out
    macs += size * size * ch * config.semantic.out_dim
    g = config.graph
    macs += 3 * g.nodes * g.node_dim ** 2 + 2 * g.nodes ** 2 * g.node_dim + g.nodes * g.node_dim * g.hidden
    macs += g.hidden * g.out_dim
    c = config.cvae
    macs += (g.out_dim + config.semantic.out_dim) * c.fusion_hidden + c.fusion_hidden * c.context_dim
    macs += c.context_dim * c.modes
    h = c.decoder_hidden  # the decoder: h_m's share of the initial state and of the input gates once per sample,
    macs += c.context_dim * h + c.context_dim * 3 * h  # then per mode and step the previous waypoint's share,
    macs += c.modes * c.horizon * (2 * 3 * h + h * 3 * h + h * 5)  # the hidden gates and the heads
    return macs


def _timing(quick: bool) -> tuple[int, int, int]:
    """(rounds, timed calls a round, warm-up calls) of ``compare``: --quick shows every line once, it measures
    nothing."""
    return (2, 5, 1) if quick else (7, 30, 3)


def _timed(fn: Callable[[], Any], repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        out.append(time.perf_counter() - start)
    return out


def compare(fns: dict[str, Callable[[], Any]], warmup: int, rounds: int, repeats: int,
            settle: int = 3) -> dict[str, dict[str, float]]:
    """Median and interquartile range (seconds) of each function, interleaved round by round, each round's
    block of ``repeats`` timed calls after ``settle`` untimed ones."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            for _ in range(settle):  # the previous path's library may leave its threads spinning (PyTorch's
                fn()  # OpenMP pool after a parallel operation slows ONNX Runtime's next call by ~4 ms on two cores)
            samples[name] += _timed(fn, repeats)
    stats = {}
    for name, values in samples.items():
        q = np.percentile(values, [25, 50, 75, 99])
        stats[name] = {"median_s": float(q[1]), "iqr_s": float(q[2] - q[0]), "p99_s": float(q[3]), "n": len(values)}
    return stats


def example_batch(config: ModelConfig, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Crops with road-like structure (bands of classes, not noise) and plans along the road."""
    g = torch.Generator().manual_seed(seed)
    size, nodes = config.crop_size, config.graph.nodes
    cols = torch.arange(size)
    semantic = torch.zeros(batch, size, size, dtype=torch.uint8)
    for b in range(batch):
        half = int(torch.randint(30, 60, (1,), generator=g))
        row = torch.where((cols - size // 2).abs() < half, 1, torch.where((cols - size // 2).abs() < half + 12, 4, 5))
        semantic[b] = row.to(torch.uint8)[None, :].expand(size, size)
    x = torch.linspace(-60, 60, nodes)
    plan = torch.stack([x, torch.randn(nodes, generator=g) * 0.5, (x > 0).float() * 0 + (x <= 0).float()], -1)
    target = torch.stack([torch.arange(1, 11) * 3.0, torch.zeros(10)], -1)
    return {"semantic": semantic, "plan": plan.expand(batch, nodes, 3).contiguous(),
            "target": target.expand(batch, 10, 2).contiguous()}


def _per_sample_reference(net: TrajectoryGenerator) -> Callable[[dict[str, torch.Tensor]], Any]:
    """The eager model as a per-sample loop with the three-step preprocessing (palette, area resize,
    normalise): the way the authors' code runs, written with our layers."""
    enc = net.semantic_encoder

    def run(batch: dict[str, torch.Tensor]) -> None:
        with torch.inference_mode():
            for i in range(batch["semantic"].shape[0]):
                rgb = enc.palette[batch["semantic"][i : i + 1].long()].permute(0, 3, 1, 2)
                h_sem = enc.encoder.embed(enc.encoder.normalise(rgb))
                h_m = net.cvae.context(net.plan_encoder(batch["plan"][i : i + 1]), h_sem)
                net.generate_from_context(h_m, batch["semantic"][i : i + 1])

    return run


def bench_inference(net: TrajectoryGenerator, quick: bool, device: torch.device,
                    paths: list[tuple[str, str]]) -> dict[str, Any]:
    eager_batched = lambda b: net.generate(b)  # noqa: E731
    reference = _per_sample_reference(net)
    fast = {f"{p}/{b}": FastGenerator(net, precision=p, backend=b, calibration=MapInputs()) for p, b in paths}
    rounds, repeats, warmup = _timing(quick)
    out: dict[str, Any] = {}
    for batch_size in (1, 32):
        batch = {k: v.to(device) for k, v in example_batch(net.config, batch_size).items()}
        fns: dict[str, Callable[[], Any]] = {"per-sample reference (eager)": functools.partial(reference, batch),
                                             "eager batched": functools.partial(eager_batched, batch)}
        for name, f in fast.items():
            fns[name] = functools.partial(f, batch["semantic"], batch["plan"])
        reps = repeats if batch_size == 1 else max(2, repeats // 10)
        out[f"batch{batch_size}"] = compare(fns, warmup=warmup, rounds=rounds, repeats=reps,
                                            settle=3 if batch_size == 1 else 1)
    return out


def example_raster(config: ModelConfig, batch: int) -> torch.Tensor:
    """Rasterized plans (B, 3, R, R) uint8 as the baseline reads them: a white road with the green route along it."""
    size = config.raster_size
    raster = torch.zeros(batch, 3, size, size, dtype=torch.uint8)
    road = slice(size // 2 - 8, size // 2 + 8)
    raster[:, :, :, road] = 255
    raster[:, 0, : size // 2 + 1, size // 2 - 4: size // 2 + 4] = 0
    raster[:, 2, : size // 2 + 1, size // 2 - 4: size // 2 + 4] = 0
    return raster


def bench_models(quick: bool, device: torch.device) -> dict[str, dict[str, float]]:
    """The paper's Table 3: each model's parameters and its eager float32 batch-1 ``generate`` (the default
    recipe; TridentNetV2-STPF and the rasterized TridentNet, timed interleaved)."""
    from tridentnet.models.networks import count_parameters

    fns: dict[str, Callable[[], Any]] = {}
    params: dict[str, int] = {}
    for config in (recipe_model("default"), recipe_model("default", ModelConfig(model="tridentnet"))):
        torch.manual_seed(0)
        net = build_model(config).eval().to(device)
        batch = {k: v.to(device) for k, v in example_batch(config, 1).items()}
        if config.model == "tridentnet":
            batch["raster"] = example_raster(config, 1).to(device)
        params[config.name] = count_parameters(net)

        def run(net: TrajectoryGenerator = net, batch: dict[str, torch.Tensor] = batch) -> None:
            with torch.inference_mode():
                net.generate(batch)

        fns[config.name] = run
    rounds, repeats, warmup = _timing(quick)
    stats = compare(fns, warmup=warmup, rounds=rounds, repeats=repeats)
    return {name: {"parameters": params[name], "batch1_ms": stats[name]["median_s"] * 1e3,
                   "iqr_ms": stats[name]["iqr_s"] * 1e3} for name in fns}


def bench_training(config: ModelConfig, quick: bool, precision: str, cache: SplitCache) -> dict[str, float]:
    """Samples per second of Adam steps at batch 32 with the loader's batched reads from a memory-mapped cache
    and the recipe's augmentation and gradient clip, as a training step runs them."""
    from tridentnet.training.augment import augment_batch
    from tridentnet.training.config import recipe_augment, recipe_optim

    torch.manual_seed(0)
    augment, clip = recipe_augment(config.recipe), recipe_optim(config.recipe).grad_clip
    net = build_model(config).train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4, fused=True)  # as training.module configures it
    data = TrajectoryDataset(cache, config.variant)
    rng = np.random.default_rng(0)
    steps = 6 if quick else 30

    def step() -> None:
        batch = augment_batch(data.__getitems__(rng.choice(len(data), 32, replace=False).tolist()), augment)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16-mixed"):
            loss = net(batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        grads = [p.grad for p in net.parameters() if p.grad is not None]
        torch.nn.utils.get_total_norm(grads)  # training logs it every step
        if clip > 0:
            torch.nn.utils.clip_grad_norm_(net.parameters(), clip)
        opt.step()

    for _ in range(2):
        step()
    times = _timed(step, steps)
    return {"samples_per_s": 32 / statistics.median(times), "step_median_s": statistics.median(times)}


def synthetic_cache(folder: Path, config: ModelConfig, samples: int) -> SplitCache:
    """A split cache of ``samples`` road-like samples, in the loader's own format (memory-mapped .npy)."""
    batch = example_batch(config, samples)
    nodes = config.graph.nodes
    np.save(folder / "semantic.npy", batch["semantic"].numpy())
    np.save(folder / "target.npy", batch["target"].numpy())
    np.save(folder / "history.npy", np.zeros((samples, 2), np.float32))
    np.save(folder / "plan_xy.npy", batch["plan"][..., :2].numpy())
    np.save(folder / "plan_flags.npy", np.ones((samples, nodes), np.uint8))
    np.save(folder / "pose.npy", np.zeros((samples, 3)))
    info = {"samples": samples, "has_raster": False, "segment": [0] * samples, "sample": list(range(samples)),
            "segments": ["synthetic"], "meta": {"conventions": {"resolution": config.resolution}}}
    (folder / "info.json").write_text(json.dumps(info))
    return SplitCache(folder)


def bench_assembly(cache: SplitCache, variant: str, quick: bool) -> dict[str, float]:
    """Samples per second of batch assembly (crop + plan graph + targets) from the cache, on one core."""
    data = TrajectoryDataset(cache, variant)
    rng = np.random.default_rng(1)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        times = _timed(lambda: data.__getitems__(rng.choice(len(data), 32, replace=False).tolist()),
                       10 if quick else 100)
    finally:
        torch.set_num_threads(threads)
    return {"samples_per_s_per_core": 32 / statistics.median(times)}


def bench_online(net: TrajectoryGenerator, quick: bool, backend: str, precision: str) -> dict[str, Any]:
    """Latency of ``OnlineGenerator.step`` (pose -> plan graph, crop, 12 modes) along a route of a generated
    town, every 1 m; the world raster and the route are in memory, as in a car."""
    from tridentnet.api import Model
    from tridentnet.osm.ingest import read_map
    from tridentnet.osm.town import TownConfig, write_town
    from tridentnet.runtime.online import OnlineGenerator
    from tridentnet.world.geometry import resample
    from tridentnet.world.render import build_world

    with tempfile.TemporaryDirectory() as tmp:
        write_town(Path(tmp) / "town.osm", TownConfig(blocks_x=3, blocks_y=3, seed=0))
        road_map = read_map(Path(tmp) / "town.osm")
    world = build_world(road_map)
    ids = sorted(road_map.xy)
    online = OnlineGenerator(Model(net, backend=backend, precision=precision), road_map, world,
                             start=ids[0], destination=ids[-1])
    path = resample(online.route.xy, 1.0)
    heading = np.arctan2(np.gradient(path[:, 1]), np.gradient(path[:, 0]))
    count = min(len(path), 60 if quick else 400)
    for i in range(5):  # warm-up
        online.step(np.array([*path[i], heading[i]]), path[i], float(heading[i]), 0.1 * i)
    online.s = None
    latencies = np.array([online.step(np.array([*path[i], heading[i]]), path[i], float(heading[i]),
                                      0.1 * i).latency_s for i in range(count)])
    q = np.percentile(latencies, [50, 99])
    return {"p50_s": float(q[0]), "p99_s": float(q[1]), "max_s": float(latencies.max()), "steps": count,
            "backend": backend, "precision": precision}


def run_bench(*, quick: bool = False, device: str = "cpu", threads: int = 0,
              paths: list[tuple[str, str]] | None = None) -> dict[str, Any]:
    if threads:
        torch.set_num_threads(threads)
    dev = torch.device(device)
    config = recipe_model("default")
    torch.manual_seed(0)
    net = build_model(config).eval().to(dev)
    bf16 = [("bf16", "jit")] if cpu_has_bf16() else []  # --quick: bfloat16 only where the CPU has it in hardware
    # bf16 compiled only where the CPU has it in hardware: emulated (AVX2) it is slower than float32 and
    # autotuning it takes many minutes; traced bf16 shows that cost cheaply
    compiled_bf16 = [("bf16", "compile"), ("bf16", "autotune")] if cpu_has_bf16() else [("bf16", "jit")]
    paths = paths or ([("fp32", "jit"), *bf16, ("fp32", "onnx"), ("int8", "onnx")] if quick else
                      [("fp32", "jit"), ("fp32", "compile"), ("fp32", "autotune"), *compiled_bf16, ("int8", "jit"),
                       ("fp32", "onnx"), ("int8", "onnx")])
    if dev.type != "cpu":
        paths = [(p, b) for p, b in paths if p != "int8" and b != "onnx"]
    cpu = cpu_identity()
    result: dict[str, Any] = {
        "device": torch.cuda.get_device_name(dev) if dev.type == "cuda" else cpu["model"],
        "cpu_flags": cpu["flags"], "threads": torch.get_num_threads(), "torch": torch.__version__,
        "date": time.strftime("%Y-%m-%d"), "forward_gflop_per_sample": 2 * forward_macs(config) / 1e9,
        "inference": bench_inference(net, quick, dev, paths),
        "models": bench_models(quick, dev),
    }
    if dev.type == "cpu":
        from tridentnet.models.auto import ROUNDS, candidates, measure

        # measured now, as a first load on this machine would (--quick: two rounds, not the eight of a first load)
        choice = measure(net, candidates(), MapInputs(), rounds=2 if quick else ROUNDS)
        result["auto"] = {"precision": choice.precision, "backend": choice.backend, "reason": choice.reason,
                          "timings_ms": choice.timings_ms, "rejected": choice.rejected, "busy": choice.busy}
        from tridentnet.models.auto import _key, _read_cache  # what a load would use: the cached choice

        kept = _read_cache().get(_key(net, "auto", "auto"))
        if isinstance(kept, dict):
            result["auto"]["cached"] = {k: kept.get(k) for k in ("precision", "backend", "measured", "busy")}
        result["online"] = {"eager": bench_online(net, quick, "eager", "fp32")}
        if choice.path != "fp32/eager":
            result["online"]["auto"] = bench_online(net, quick, choice.backend, choice.precision)
    with tempfile.TemporaryDirectory() as tmp:
        cache = synthetic_cache(Path(tmp), config, 512 if quick else 2048)
        result["assembly"] = bench_assembly(cache, config.variant, quick)
        if dev.type == "cpu":
            precisions = ("32-true", "bf16-mixed") if cpu_has_bf16() or not quick else ("32-true",)
            result["training"] = {p: bench_training(config, quick, p, cache) for p in precisions}
    return result


def format_bench(result: dict[str, Any]) -> str:
    flags = f" ({' '.join(result['cpu_flags'])})" if result.get("cpu_flags") else ""
    lines = [f"device: {result['device']}{flags}, {result['threads']} threads, torch {result['torch']}; one forward "
             f"pass {result['forward_gflop_per_sample']:.3f} GFLOP per sample"]
    for key, title in (("batch1", "batch-1 generate (12 modes + arg-max, from the class-id crop)"),
                       ("batch32", "batch-32 generate")):
        stats = result["inference"][key]
        n = 1 if key == "batch1" else 32
        base = stats["eager batched"]["median_s"]
        lines.append(f"{title}:")
        for name, s in stats.items():
            gflops = result["forward_gflop_per_sample"] * n / s["median_s"]
            lines.append(f"  {name:32s} {s['median_s'] * 1e3:8.2f} ms  (IQR {s['iqr_s'] * 1e3:5.2f})  "
                         f"{n / s['median_s']:8.0f} samples/s  {base / s['median_s']:5.2f}x eager  "
                         f"{gflops:6.1f} GFLOP/s")
    if "auto" in result:
        auto = result["auto"]
        lines.append(f"auto chose {auto['precision']}/{auto['backend']}: {auto['reason']}")
        kept = auto.get("cached")
        if kept:
            lines.append(f"  the cached choice a load uses: {kept['precision']}/{kept['backend']}, measured "
                         f"{kept['measured']}" + (f", busy ({kept['busy']}): measured again on a quiet load"
                                                  if kept.get("busy") else ", on a quiet machine"))
        lines.append("  timed (batch 1, ms): " + ", ".join(f"{k} {v:.2f}" for k, v in auto["timings_ms"].items()))
        for name, why in auto["rejected"].items():
            lines.append(f"  rejected {name}: {why}")
    for name, o in result.get("online", {}).items():
        lines.append(f"online step ({name}: {o['precision']}/{o['backend']}, {o['steps']} steps): p50 "
                     f"{o['p50_s'] * 1e3:.2f} ms, p99 {o['p99_s'] * 1e3:.2f} ms, max {o['max_s'] * 1e3:.2f} ms")
    for name, m in result.get("models", {}).items():
        lines.append(f"model {name:22s} {m['parameters'] / 1e6:6.2f} M parameters, batch-1 generate (eager fp32) "
                     f"{m['batch1_ms']:6.2f} ms (IQR {m['iqr_ms']:.2f})")
    a = result["assembly"]["samples_per_s_per_core"]
    lines.append(f"sample assembly from the cache: {a:,.0f} samples/s on one core")
    for precision, t in result.get("training", {}).items():
        lines.append(f"training, batch 32, loading included, {precision:10s}: {t['samples_per_s']:6.1f} samples/s "
                     f"({t['step_median_s'] * 1e3:.0f} ms a step)")
    return "\n".join(lines)
