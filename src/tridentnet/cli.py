"""The ``tridentnet`` command line."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

from tridentnet.data.meta import INCOMPLETE_MARK
from tridentnet.errors import TridentError
from tridentnet.files import (
    check_output,
    clear_folder,
    folder_lock,
    is_empty_folder,
    read_json,
    shown,
    write_atomic,
    write_json,
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, not a usage block
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def _int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: a whole number in lo..hi (a count that could exhaust the machine has a ceiling)."""
    def parse(text: str) -> int:
        value = int(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected a whole number in {lo}..{hi:,}, got {text}")
        return value
    parse.__name__ = f"whole number in {lo}..{hi}"
    return parse


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected 0 or more, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def _probability(text: str) -> float:
    value = float(text)
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text}")
    return value


MAX_SEED = 2**32 - 1  # NumPy's and torch's seeds alike


def _seed(text: str) -> int:
    value = int(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"expected a seed in 0..{MAX_SEED}, got {text}")
    return value


def _batches(text: str) -> int | float:
    """Lightning's limit: a whole number is a count of batches ("1", "2"), a decimal a fraction ("0.5", "1.0")."""
    if text.strip().lstrip("+").isdigit():
        value = int(text)
        if value < 1:
            raise argparse.ArgumentTypeError(f"expected a batch count >= 1 or a fraction in (0, 1], got {text}")
        return value
    fraction = float(text)
    if not 0 < fraction <= 1:
        raise argparse.ArgumentTypeError(f"expected a batch count >= 1 or a fraction in (0, 1], got {text}")
    return fraction


PRECISIONS = ("64-true", "32-true", "16-mixed", "bf16-mixed", "16-true", "bf16-true", "64", "32", "16", "bf16")


def _new_file(path: Path, what: str, force: bool = False) -> None:
    """A file we are about to write (tridentnet.files.check_output): its folder exists, it is no folder, link or
    device, and it does not exist unless ``--force``. Checked before any work starts."""
    check_output(path, what, force)


def _new_folder(path: Path) -> None:
    """A dataset folder we are about to fill: not a file, and empty if it exists (a lock beside it aside)."""
    if path.is_symlink() and not path.exists():
        return  # a link to a folder not made yet (data/x -> /scratch/x): the writer follows it
    if path.exists() and not path.is_dir():
        raise TridentError(f"{shown(path)}: is a file; choose a folder")
    if path.is_dir() and not is_empty_folder(path):
        raise TridentError(f"{shown(path)}: exists and is not empty; choose a new folder")


def _replace_dataset(path: Path, force: bool) -> None:
    """With --force, empty a folder that holds a dataset we wrote (its meta.json says so, or it is an unfinished
    one of ours), so that it is written anew; any other folder is never emptied."""
    if not force or not path.is_dir() or is_empty_folder(path):
        return
    meta = path / "meta.json"
    ours = (path / INCOMPLETE_MARK).is_file()
    if meta.is_file():
        try:
            ours = ours or read_json(meta, "meta.json").get("format") == "tridentnet"
        except (TridentError, AttributeError):
            ours = False
    if not ours:
        raise TridentError(f"{shown(path)}: --force replaces only a dataset tridentnet wrote (its meta.json says "
                           "so); this folder holds something else (nothing was removed)")
    clear_folder(path)


def cmd_params(args: argparse.Namespace) -> None:
    from tridentnet.models import ModelConfig, build_model, count_parameters

    counts = {name: count_parameters(build_model(ModelConfig(model=name, variant=args.variant)))
              for name in ("tridentnet_v2", "tridentnet")}
    if args.json:
        print(json.dumps(counts))
    else:
        for name, n in counts.items():
            print(f"{name:<14} {n:>12,d} parameters")


def cmd_dataset_info(args: argparse.Namespace) -> None:
    from tridentnet.data.info import dataset_info, format_info

    info = dataset_info(Path(args.dir))
    print(json.dumps(info, indent=2) if args.json else format_info(info))


def cmd_dataset_fixture(args: argparse.Namespace) -> None:
    from tridentnet.data.fixture import FixtureConfig, write_fixture

    out = Path(args.out)
    if not args.force:
        _new_folder(out)
    config = FixtureConfig(splits={"train": args.train_segments, "test": args.test_segments}, seed=args.seed,
                           wander=args.wander)
    with folder_lock(out, "dataset fixture"):
        _replace_dataset(out, args.force)
        _new_folder(out)  # again, under the lock: another writer may have begun
        frames = write_fixture(out, config)
    print(f"wrote {out}: " + ", ".join(f"{split} {n} frames" for split, n in frames.items()))


def cmd_train(args: argparse.Namespace) -> None:
    import dataclasses

    later = any(v is not None for v in (args.ll_closest_from, args.ll_closest_ramp, args.ll_pull_floor))
    if args.ll_modes == "all" and later:  # the cut: later, gradual or partial
        raise TridentError("--ll-closest-from, --ll-closest-ramp and --ll-pull-floor cut the likelihood's pull on "
                           "the losing modes; they cannot go with --ll-modes all")
    from tridentnet.models import ModelConfig
    from tridentnet.models.recipes import recipe_length, recipe_model, recipe_part
    from tridentnet.training.augment import AugmentConfig
    from tridentnet.training.module import OptimConfig
    from tridentnet.training.train import TrainConfig, train

    model = recipe_model(args.recipe, ModelConfig(model=args.model, variant=args.variant))
    optim = recipe_part(args.recipe, "optim", OptimConfig(lr=args.lr))
    augment = recipe_part(args.recipe, "augment", AugmentConfig())
    # ablation switches on top of the recipe; the recipe's name records them
    changed = [f"{name}={value}" for name, value in (
        ("no_mse", args.no_mse or None), ("no_ll_clamp", args.no_ll_clamp or None), ("mse_mode", args.mse_mode),
        ("bounds", args.bounds), ("position_scale", args.position_scale), ("schedule", args.schedule),
        ("rotate_deg", args.rotate_deg), ("offroad", args.offroad), ("offroad_margin", args.offroad_margin),
        ("posterior_ce", args.posterior_ce), ("prior_ce", args.prior_ce), ("wta_top_k", args.wta_top_k),
        ("kl_weight", args.kl_weight), ("dropout", args.dropout), ("weight_decay", args.weight_decay),
        ("plan_shift", args.plan_shift), ("plan_rotate_deg", args.plan_rotate_deg), ("grad_clip", args.grad_clip),
        ("ll_modes", args.ll_modes), ("ll_closest_from", args.ll_closest_from),
        ("ll_closest_ramp", args.ll_closest_ramp), ("ll_pull_floor", args.ll_pull_floor))
        if value is not None]
    loss = dataclasses.replace(model.loss, ll_clamp=None if args.no_ll_clamp else model.loss.ll_clamp,
                               mse=not args.no_mse, mse_mode=args.mse_mode or model.loss.mse_mode,
                               offroad_weight=model.loss.offroad_weight if args.offroad is None else args.offroad,
                               offroad_margin=model.loss.offroad_margin if args.offroad_margin is None
                               else args.offroad_margin,
                               posterior_ce_weight=model.loss.posterior_ce_weight if args.posterior_ce is None
                               else args.posterior_ce,
                               prior_ce_weight=model.loss.prior_ce_weight if args.prior_ce is None else args.prior_ce,
                               kl_weight=model.loss.kl_weight if args.kl_weight is None else args.kl_weight,
                               wta_top_k_start=model.loss.wta_top_k_start if args.wta_top_k is None
                               else args.wta_top_k,
                               ll_modes=args.ll_modes or ("closest" if later else model.loss.ll_modes),
                               ll_closest_from=model.loss.ll_closest_from if args.ll_closest_from is None
                               else args.ll_closest_from,
                               ll_closest_ramp=model.loss.ll_closest_ramp if args.ll_closest_ramp is None
                               else args.ll_closest_ramp,
                               ll_pull_floor=model.loss.ll_pull_floor if args.ll_pull_floor is None
                               else args.ll_pull_floor)
    cvae = dataclasses.replace(model.cvae, bounds=args.bounds or model.cvae.bounds)
    semantic, raster = model.semantic, model.raster
    if args.dropout is not None:
        cvae = dataclasses.replace(cvae, dropout=args.dropout)
        semantic = dataclasses.replace(semantic, dropout=args.dropout)
        raster = dataclasses.replace(raster, dropout=args.dropout)
    graph = dataclasses.replace(model.graph, position_scale=model.graph.position_scale if args.position_scale is None
                                else args.position_scale)
    recipe = "+".join([args.recipe, *changed])
    model = dataclasses.replace(model, loss=loss, cvae=cvae, graph=graph, semantic=semantic, raster=raster,
                                recipe=recipe)
    optim = dataclasses.replace(optim, schedule=args.schedule or optim.schedule,
                                weight_decay=optim.weight_decay if args.weight_decay is None else args.weight_decay,
                                grad_clip=optim.grad_clip if args.grad_clip is None else args.grad_clip)
    for field, value in (("rotation_deg", args.rotate_deg), ("plan_shift_m", args.plan_shift),
                         ("plan_rotation_deg", args.plan_rotate_deg)):
        if value is not None:
            augment = dataclasses.replace(augment, **{field: value})
    epochs, steps = (args.epochs, args.steps) if args.epochs or args.steps else recipe_length(args.recipe)
    config = TrainConfig(
        epochs=epochs, steps=steps, batch_size=args.batch_size, seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        deterministic=args.deterministic,
        num_workers=args.num_workers, accelerator=args.accelerator, devices=args.devices,
        num_nodes=args.num_nodes, strategy=args.strategy, precision=args.precision,
        limit_train_batches=args.limit_train_batches, limit_val_batches=args.limit_val_batches,
    )
    default_out = f"runs/{args.model}-{args.variant}" if args.model == "tridentnet_v2" else f"runs/{args.model}"
    if args.resume and not args.out:  # a resumed run goes on in its own folder
        resume = Path(args.resume)
        default_out = str(resume.parent.parent if resume.parent.name == "checkpoints" else resume.parent)
    out = Path(args.out or default_out)
    summary = train(Path(args.data), out, model, optim, config,
                    cache_dir=Path(args.cache_dir) if args.cache_dir else None,
                    resume=Path(args.resume) if args.resume else None, augment=augment)
    print(f"trained {summary['epochs']} epochs, {summary['steps']} steps; "
          f"best checkpoint: {summary['best_checkpoint']}")


def _report_name(checkpoint: Path) -> str:
    """The report file stem of a checkpoint: RUN/checkpoints/epoch004.ckpt -> RUN-epoch004, RUN/model.safetensors
    -> RUN-model."""
    folder = checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else checkpoint.parent
    return f"{folder.resolve().name}-{checkpoint.stem}"


def _report_files(checkpoints: list[Path], folder: Path, force: bool = False) -> list[Path]:
    """One new report file per checkpoint in ``folder``; refused before any work if two would share a name or one
    exists already."""
    if folder.exists() and not folder.is_dir():
        raise TridentError(f"{folder}: is a file; --json-dir needs a folder")
    files = [folder / f"{_report_name(c)}.json" for c in checkpoints]
    for file in files:
        if files.count(file) > 1:
            raise TridentError(f"{file}: two checkpoints would write this report; score them in two commands")
        if file.exists() and not force:
            raise TridentError(f"{file}: exists; choose a new --json-dir, or --force (nothing was overwritten)")
        if folder.is_dir():
            check_output(file, "--json-dir", force)
    return files


def cmd_evaluate(args: argparse.Namespace) -> None:
    import torch

    from tridentnet.training.evaluate import evaluate, format_checkpoints, format_report

    checkpoints = [Path(c) for c in args.checkpoint]
    if args.json and len(checkpoints) > 1:
        raise TridentError("--json: one checkpoint only; --json-dir DIR writes one report per checkpoint")
    if args.json:
        _new_file(Path(args.json), "--json", args.force)
    files = _report_files(checkpoints, Path(args.json_dir), args.force) if args.json_dir else []
    for checkpoint in checkpoints:
        if not checkpoint.is_file():
            raise TridentError(f"{checkpoint}: no such checkpoint")
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise TridentError(f"--device {args.device}: this torch build sees no CUDA device (try --device cpu)")
    if args.device.startswith("mps") and not torch.backends.mps.is_available():
        raise TridentError(f"--device {args.device}: no Apple MPS device here (try --device cpu)")
    if args.json_dir:
        Path(args.json_dir).mkdir(parents=True, exist_ok=True)
    reports = {}
    for i, checkpoint in enumerate(checkpoints):
        report = evaluate(checkpoint, Path(args.data), split=args.split, batch_size=args.batch_size,
                          device=args.device, cache_dir=Path(args.cache_dir) if args.cache_dir else None,
                          precision=args.precision, backend=args.backend, selection=args.selection)
        reports[_report_name(checkpoint)] = report
        if len(checkpoints) == 1:
            print(format_report(report))
        for path in ([Path(args.json)] if args.json else []) + files[i : i + 1]:
            write_json(path, report, force=args.force, allow_nan=True)
            print(f"wrote {path}")
    if len(checkpoints) > 1:
        print(f"{args.split} split of {args.data}; min_ade_12_ratio: minADE_12 / ADE_FULL, spread_m: how far apart the "
              "modes end, entropy: the prior's (nats)")
        print(format_checkpoints(reports))


def cmd_aggregate(args: argparse.Namespace) -> None:
    from tridentnet.files import loads_json, read_bytes
    from tridentnet.training.evaluate import PAPER_COLUMNS, aggregate, format_aggregate

    if args.json:
        _new_file(Path(args.json), "--json", args.force)
    reports: list[dict] = []
    seen: dict[bytes, Path] = {}
    for path in map(Path, args.reports):
        data = read_bytes(path, "evaluation report")
        if data in seen:  # the same run twice would count as two seeds
            raise TridentError(f"{shown(path)}: the same report as {shown(seen[data])}; give each run once")
        seen[data] = path
        try:
            reports.append(loads_json(data, shown(path)))
        except TridentError as err:
            raise TridentError(f"{shown(path)}: not a readable evaluation report ({err})") from err
        if not isinstance(reports[-1], dict) or not isinstance(reports[-1].get("results"), dict) \
                or not reports[-1]["results"]:
            raise TridentError(f"{shown(path)}: not an evaluation report (no 'results')")
    summary = aggregate(reports)
    print(format_aggregate(summary, (*PAPER_COLUMNS, "min_ade_12", "wrong_side")))
    if args.json:
        write_json(Path(args.json), {"reports": args.reports, "aggregate": summary}, force=args.force,
                   allow_nan=True)
        print(f"wrote {args.json}")


def cmd_curves(args: argparse.Namespace) -> None:
    from tridentnet.training.curves import DEFAULT_METRICS, format_plateaus, plot_curves, read_curves

    if args.label and len(args.label) != len(args.runs):
        raise TridentError(f"--label: {len(args.label)} labels for {len(args.runs)} runs")
    labels = args.label or [None] * len(args.runs)
    runs = [read_curves(Path(run), label) for run, label in zip(args.runs, labels, strict=True)]
    print(format_plateaus(runs, window=args.window))
    if args.out:
        out = Path(args.out)
        _new_file(out, "the plot", args.force)
        metrics = tuple(args.metrics.split(",")) if args.metrics else DEFAULT_METRICS
        drawn = plot_curves(runs, out, metrics, force=args.force)
        print(f"wrote {out} ({', '.join(drawn)})")


def cmd_show(args: argparse.Namespace) -> None:
    import dataclasses

    import torch

    from tridentnet.data.config import LoaderConfig
    from tridentnet.data.dataset import TrajectoryDataset, open_split
    from tridentnet.training.module import load_checkpoint, loader_for
    from tridentnet.viz import render_sample

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise TridentError(f"{shown(out)}: show writes a PNG; name the file .png")
    if not out.parent.exists():
        out.parent.mkdir(parents=True)
    _new_file(out, "--out", args.force)
    module = load_checkpoint(args.checkpoint) if args.checkpoint else None
    if module is not None and args.selection:
        module.net.config = dataclasses.replace(module.net.config, selection=args.selection)
    loader = loader_for(module.model_config, module.loader_config) if module else LoaderConfig()
    cache = open_split(Path(args.dir), args.split, loader, Path(args.cache_dir) if args.cache_dir else None)
    if len(cache) == 0:
        raise TridentError(f"{args.dir}/{args.split}: {cache.why_empty()}")
    if not 0 <= args.index < len(cache):
        raise TridentError(f"--index {args.index}: the {args.split} split has samples 0..{len(cache) - 1}")
    dataset = TrajectoryDataset(cache, module.model_config.variant if module else "stcpf")
    batch = dataset.__getitems__([args.index])
    means = probabilities = chosen = None
    if module is not None:
        with torch.inference_mode():
            gen = module.net.generate(batch)
        means, probabilities, chosen = gen.means[0].numpy(), gen.probabilities[0].numpy(), int(gen.chosen[0])
    image = render_sample(batch["semantic"][0].numpy(), cache.resolution, batch["plan_xy"][0].numpy(),
                          batch["plan_flags"][0].numpy(), batch["target"][0].numpy(), means, probabilities,
                          chosen=chosen)
    write_atomic(out, lambda tmp: image.save(tmp, format="PNG"), force=args.force, what="--out")
    print(f"wrote {out}")


def cmd_map_semantic(args: argparse.Namespace) -> None:
    from tridentnet.maps import ODBL_NOTICE, resolve_map
    from tridentnet.osm.ingest import read_map
    from tridentnet.world.config import WorldConfig
    from tridentnet.world.raster import GEOTIFF_SUFFIXES, SemanticRaster
    from tridentnet.world.render import build_world

    out = Path(args.out)
    geotiff = out.suffix.lower() in GEOTIFF_SUFFIXES
    if not geotiff and out.suffix.lower() != ".png":
        raise TridentError(f"{out}: write a .tif (GeoTIFF) or a .png (with its .pgw world file)")
    _new_file(out, "--out", args.force)
    if not geotiff:
        _new_file(out.with_suffix(".pgw"), "--out's world file", args.force)
    road_map = read_map(resolve_map(args.map))
    if args.data:
        from tridentnet.data.meta import DatasetMeta
        from tridentnet.runtime.replay import dataset_world

        world = dataset_world(DatasetMeta.load(Path(args.data)), road_map)[0]
    else:
        world = build_world(road_map, WorldConfig(seed=args.seed))
    raster = SemanticRaster(world.raster, world.origin, world.config.resolution)
    if geotiff:
        write_atomic(out, lambda tmp: raster.write_geotiff(tmp, road_map.frame, notice=ODBL_NOTICE),
                     force=args.force, what="--out")
    else:  # the world file first: a PNG is never there without the file that places it
        write_atomic(out.with_suffix(".pgw"), lambda tmp: tmp.write_text(raster.world_file()), force=args.force,
                     what="--out's world file")
        write_atomic(out, raster.write_png, force=args.force, what="--out")
    h, w = world.raster.shape
    print(f"{out}: {w} x {h} px at {world.config.resolution} m/px, "
          f"{'GeoTIFF in the map frame (' + road_map.frame.proj4 + ')' if geotiff else 'PNG + .pgw (map frame)'}\n"
          f"  {ODBL_NOTICE.replace('This dataset', 'This raster')} Keep this attribution with the file.")


def cmd_map_info(args: argparse.Namespace) -> None:
    from tridentnet.maps import resolve_map
    from tridentnet.osm.ingest import map_summary, read_map

    summary = map_summary(read_map(resolve_map(args.map)))
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    on = summary["features_on_roads"]
    print(f"{summary['source']}\n  drivable graph: {summary['nodes']} nodes, {summary['edges']} edges, "
          f"{summary['drivable_ways']} ways, {summary['road_km']} km, {summary['connected_components']} components\n"
          f"  tagged nodes: {summary['traffic_signals']} traffic signals, {summary['stops']} stops, "
          f"{summary['crossings']} crossings (on roads: {on['traffic_signals']}, {on['stops']}, {on['crossings']})\n"
          f"  {summary['sidewalk_ways']} sidewalk ways, {summary['vegetation_polygons']} vegetation polygons, "
          f"extent {summary['extent_m'][0]} x {summary['extent_m'][1]} m")


def _latlon_or_node(text: str) -> int | tuple[float, float]:
    try:
        if "," in text:
            lat, lon = (float(v) for v in text.split(",", 1))
            if math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180:
                return (lat, lon)
        else:
            return int(text)
    except ValueError:
        pass
    raise TridentError(f"expected lat,lon in degrees (-90..90, -180..180) or an OSM node id, got {text!r}")


MAX_TOWN_BLOCKS = 40  # a 40 x 40 town is ~5 km across and takes seconds; beyond, a real OSM map is the tool


def _town_blocks(text: str) -> int:
    value = _positive_int(text)
    if value > MAX_TOWN_BLOCKS:
        raise argparse.ArgumentTypeError(f"at most {MAX_TOWN_BLOCKS} blocks a side, got {text}")
    return value


def cmd_route(args: argparse.Namespace) -> None:
    from tridentnet.maps import resolve_map
    from tridentnet.osm.ingest import read_map
    from tridentnet.osm.planner import Planner

    road_map = read_map(resolve_map(args.map))
    try:
        start, goal = _latlon_or_node(args.start), _latlon_or_node(args.to)
    except ValueError as err:
        raise TridentError("--from/--to take 'lat,lon' or an OSM node id") from err
    route = Planner(road_map).route(start, goal)
    lat, lon = road_map.frame.to_latlon(route.xy)
    payload = {"nodes": route.nodes, "length_m": round(route.length, 2),
               "latlon": [[round(a, 7), round(b, 7)] for a, b in zip(lat.tolist(), lon.tolist(), strict=True)]}
    if args.json:
        print(json.dumps(payload))
    else:
        print(f"{len(route.nodes)} nodes, {route.length:.1f} m: {route.nodes[0]} -> {route.nodes[-1]}")


def cmd_generate(args: argparse.Namespace) -> None:
    from tridentnet.generate.generator import generate, preset_config
    from tridentnet.maps import resolve_map

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise TridentError(f"{shown(out)}: is a file; choose a folder")
    config = preset_config(args.preset, args.samples, args.seed, args.sample_every, args.warps, args.train_samples)
    map_path = resolve_map(args.map)
    with folder_lock(out, "generate"):  # a second generate into the same folder stops here, naming the first
        if (out / INCOMPLETE_MARK).is_file():  # our own killed run: start it again (same command, same bytes)
            print(f"{shown(out)}: an unfinished generation (killed?); starting it again", file=sys.stderr)
            clear_folder(out)
        _replace_dataset(out, args.force)
        _new_folder(out)
        meta = generate(map_path, out, config, workers=args.workers)
    counts = ", ".join(f"{split} {c['samples']} samples in {c['drives']} drives" for split, c in meta["counts"].items())
    print(f"wrote {args.out}: {counts}")


def cmd_town(args: argparse.Namespace) -> None:
    from tridentnet.osm.town import TownConfig, write_town

    out = Path(args.out)
    _new_file(out, "town --out", args.force)
    summary = write_town(out, TownConfig(blocks_x=args.blocks, blocks_y=args.blocks, seed=args.seed), force=args.force)
    print(f"wrote {out}: " + ", ".join(f"{v} {k}" for k, v in summary.items()))


def cmd_predict(args: argparse.Namespace) -> None:
    import numpy as np

    import tridentnet

    if args.json:
        _new_file(Path(args.json), "--json", args.force)
    model = tridentnet.load(args.checkpoint)
    try:
        sample = tridentnet.read_sample(args.sample)
        pred = model.predict(sample)
    except ValueError as err:
        raise TridentError(str(err)) from err
    assert isinstance(pred, tridentnet.Prediction)
    result = {"sample": str(args.sample), "model": model.config.name, "recipe": model.config.recipe,
              "selection": model.config.selection, "best_mode": pred.best,
              "probabilities": np.round(pred.probabilities, 5).tolist(),
              "trajectory": np.round(pred.trajectory, 3).tolist(), "modes": np.round(pred.modes, 3).tolist()}
    if args.json:
        write_json(Path(args.json), result, force=args.force)
    print(f"{model.config.name} ({model.config.recipe}) on {args.sample}: mode {pred.best} "
          f"(p = {pred.probabilities[pred.best]:.3f}, selection {model.config.selection}), ego frame x forward, "
          "y left, metres")
    for i, (x, y) in enumerate(pred.trajectory, 1):
        print(f"  waypoint {i:2d}: x {x:7.2f}  y {y:7.2f}")


def cmd_import_weights(args: argparse.Namespace) -> None:
    from tridentnet.models.io import save_model
    from tridentnet.models.reference import import_reference

    out = Path(args.out)
    _new_file(out, "--out", args.force)
    model = import_reference(args.weights)
    save_model(model, out, force=args.force)
    print(f"{args.weights}: the authors' {model.config.name} imported into {out} (recipe reference, "
          "their frame and PIL resize kept in its config; inputs and outputs in our ego frame)")


def cmd_export(args: argparse.Namespace) -> None:
    import logging

    from tridentnet.runtime.export import export
    from tridentnet.training.module import load_checkpoint

    out = Path(args.out)
    _new_file(out, "--out", args.force)
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    net = load_checkpoint(args.checkpoint).net
    export(net, out, args.format, force=args.force)
    print(f"{out}: {net.config.name} as {args.format} (inputs semantic (B, S, S) uint8, plan (B, N, 3) float32; "
          "outputs modes, covariances, probabilities, trajectory in the ego frame)")


def cmd_replay(args: argparse.Namespace) -> None:
    import numpy as np

    import tridentnet
    from tridentnet.maps import resolve_map
    from tridentnet.osm.ingest import read_map
    from tridentnet.runtime.replay import frame_strip, replay, replay_route
    from tridentnet.world.raster import read_semantic_map

    for flag in ("out", "json"):
        if getattr(args, flag):
            _new_file(Path(getattr(args, flag)), f"--{flag}", args.force)
    if bool(args.data) == bool(args.start):
        raise TridentError("replay: give --data DIR --segment SPLIT/NAME (a recorded drive) or --from A --to B "
                           "(a new drive)")
    if args.data and not args.segment or args.start and not args.to:
        raise TridentError("replay: --data needs --segment, and --from needs --to")
    model = tridentnet.load(args.checkpoint, backend=args.backend, precision=args.precision)
    road_map = read_map(resolve_map(args.map))
    semantic = read_semantic_map(args.semantic, road_map.frame, bounds=road_map.bounds()) if args.semantic else None
    if args.data:
        result = replay(model, road_map, Path(args.data), args.segment, realtime=args.realtime,
                        cache_dir=Path(args.cache_dir) if args.cache_dir else None, semantic=semantic)
    else:
        result = replay_route(model, road_map, _latlon_or_node(args.start), _latlon_or_node(args.to),
                              seed=args.seed, realtime=args.realtime, semantic=semantic)
    ms = result["latencies"] * 1e3
    p50, p99, worst = np.percentile(ms, 50), np.percentile(ms, 99), ms.max()
    scores = result["scores"]
    print(f"replay {result['segment']}: {len(ms)} frames, step latency p50 {p50:.2f} ms, p99 {p99:.2f} ms, "
          f"max {worst:.2f} ms ({model.config.name}, {torch_threads()} threads)")
    if scores.get("samples"):
        equal = (f"; crops equal to the dataset's: {100 * scores['crops_equal_to_dataset']:.0f} %"
                 if "crops_equal_to_dataset" in scores else "")
        print(f"  online on its {scores['samples']} samples: ADE {scores['ade_full']:.3f} m, "
              f"FDE {scores['fde']:.3f} m, DAC {scores['dac_full']:.3f}{equal}")
    if args.out:
        frame_strip(result, model.config.resolution, Path(args.out), force=args.force)
        print(f"  frames: {args.out}")
    if args.json:
        report = {"segment": result["segment"], "frames": len(ms), "latency_ms": {"p50": p50, "p99": p99, "max": worst},
                  "scores": scores}
        write_json(Path(args.json), report, force=args.force)


def torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def cmd_bench(args: argparse.Namespace) -> None:
    from tridentnet.runtime.bench import format_bench, run_bench

    if args.json:
        _new_file(Path(args.json), "--json", args.force)
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise TridentError(f"--device {args.device}: this torch build has no CUDA device")
    result = run_bench(quick=args.quick, device=args.device, threads=args.threads)
    print(format_bench(result))
    if args.json:
        write_json(Path(args.json), result, force=args.force)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="tridentnet", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("params", help="parameter counts of the default models")
    p.add_argument("--json", action="store_true")
    p.add_argument("--variant", default="stpf", choices=("pf", "stpf", "stcpf"))
    p.set_defaults(func=cmd_params)

    dataset = sub.add_parser("dataset", help="inspect or write datasets")
    dsub = dataset.add_subparsers(dest="dataset_command", required=True, parser_class=_Parser)
    p = dsub.add_parser("info", help="splits, segments, samples and skipped samples of a dataset")
    p.add_argument("dir")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_dataset_info)
    p = dsub.add_parser("fixture", help="write the small synthetic junction dataset (tests, demo)")
    p.add_argument("--out", required=True)
    p.add_argument("--train-segments", type=_int_in(1, 1000), default=9)
    p.add_argument("--test-segments", type=_int_in(1, 1000), default=6)
    p.add_argument("--wander", type=_non_negative_float, default=0.3, help="lateral wander amplitude, metres")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--force", action="store_true", help="replace a dataset tridentnet wrote there before")
    p.set_defaults(func=cmd_dataset_fixture)

    p = sub.add_parser("map", help="inspect OSM maps")
    msub = p.add_subparsers(dest="map_command", required=True, parser_class=_Parser)
    p = msub.add_parser("info", help="what an OSM file holds: drivable graph, signals, stops, crossings")
    p.add_argument("map", help="an .osm/.osm.bz2/.osm.pbf file, or 'helsinki' (embedded)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_map_info)
    p = msub.add_parser("semantic", help="the generated world's semantic map as a GeoTIFF or a PNG + world file")
    p.add_argument("map", help="an .osm/.osm.bz2/.osm.pbf file, or 'helsinki' (embedded)")
    p.add_argument("--out", required=True, help="FILE.tif (GeoTIFF, class ids + colour map) or FILE.png (+ .pgw)")
    p.add_argument("--seed", type=_seed, default=0, help="the world's seed (the generator's default world config)")
    p.add_argument("--data", help="or: the world of this generated dataset (its recorded world config)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_map_semantic)

    p = sub.add_parser("route", help="shortest drivable route between two points (lat,lon or node id)")
    p.add_argument("--map", default="helsinki")
    p.add_argument("--from", dest="start", required=True)
    p.add_argument("--to", required=True)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_route)

    p = sub.add_parser("generate", help="a NominalScenes-like dataset from an OSM map")
    p.add_argument("--map", default="helsinki", help="an OSM file, or 'helsinki' (embedded)")
    p.add_argument("--out", required=True)
    p.add_argument("--preset", default="nominal", choices=("nominal", "intersection"))
    p.add_argument("--samples", type=_int_in(1, 10_000_000), help="total samples (train + test in the preset's ratio)")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--sample-every", type=_int_in(1, 1000), default=1,
                   help="every n-th 10 Hz frame is a sample (fewer near copies); the rest only carry poses")
    p.add_argument("--train-samples", type=_int_in(1, 10_000_000),
                   help="the training split's size alone (the test split and the region split stay as they are)")
    p.add_argument("--warps", type=_int_in(0, 64), default=0,
                   help="spread the training drives over the map and this many stretched copies of it (new junction "
                        "angles from the same streets); test drives stay on the map as it is (default: 0)")
    p.add_argument("--workers", type=_int_in(0, 256), default=0, help="processes (default: all cores)")
    p.add_argument("--force", action="store_true", help="replace a dataset tridentnet wrote there before")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("town", help="write a generated town as OSM XML (stop signs, signals, crossings)")
    p.add_argument("--out", required=True)
    p.add_argument("--blocks", type=_town_blocks, default=6, help=f"blocks a side (1-{MAX_TOWN_BLOCKS})")
    p.add_argument("--seed", type=_seed, default=0)
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_town)

    p = sub.add_parser("train", help="train TridentNetV2 or the TridentNet baseline")
    p.add_argument("--data", required=True, help="dataset root (<split>/<segment>/graphs, semantic[, routed])")
    p.add_argument("--model", default="tridentnet_v2", choices=("tridentnet_v2", "tridentnet"))
    p.add_argument("--variant", default="stpf", choices=("pf", "stpf", "stcpf"))
    p.add_argument("--recipe", default="default", choices=("default", "reference"),
                   help="default: soft bounds, scaled plan, cosine schedule over 4,900 steps in whole epochs; "
                   "reference: the authors' math exactly, 35 epochs")
    p.add_argument("--out", help="run folder (default runs/<model>-<variant>)")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--epochs", type=_int_in(1, 100_000),
                        help="default: the recipe's length (default: 4,900 steps; reference: 35 epochs)")
    length.add_argument("--steps", type=_int_in(1, 100_000_000),
                        help="train the fewest whole epochs that make at least this many optimiser steps "
                        "(the default recipe's length: 4900, cosine-annealed)")
    p.add_argument("--batch-size", type=_int_in(1, 65_536), default=32)
    p.add_argument("--lr", type=_positive_float, default=9e-4)
    p.add_argument("--seed", type=_seed, default=0, help="fixes initialisation, shuffling and augmentation")
    p.add_argument("--deterministic", action="store_true",
                   help="deterministic kernels only (GPUs; CPU training is deterministic already)")
    p.add_argument("--checkpoint-every", type=_int_in(1, 100_000), default=5, help="epochs between checkpoints")
    p.add_argument("--resume", help="checkpoint to resume from (e.g. RUN/checkpoints/last.ckpt)")
    p.add_argument("--accelerator", default="auto", help="cpu, gpu, auto, ...")
    p.add_argument("--devices", default="auto", help="auto, a count, or a list such as 0,1")
    p.add_argument("--num-nodes", type=_int_in(1, 100_000), default=1)
    p.add_argument("--strategy", default="auto", help="auto, ddp, ddp_spawn, ...")
    p.add_argument("--precision", default="32-true", choices=PRECISIONS)
    p.add_argument("--num-workers", type=_int_in(0, 256), default=0, help="data loader worker processes")
    p.add_argument("--cache-dir", help="processed-dataset cache (default ~/.cache/tridentnet)")
    p.add_argument("--limit-train-batches", type=_batches, default=1.0,
                   help="a batch count (2) or a fraction of the epoch (0.5, 1.0)")
    p.add_argument("--limit-val-batches", type=_batches, default=1.0)
    p.add_argument("--no-mse", action="store_true", help="ablation: drop the MSE term of the loss")
    p.add_argument("--no-ll-clamp", action="store_true", help="ablation: do not clamp the log-likelihood")
    p.add_argument("--bounds", choices=("hard", "soft"), help="ablation: clamps or soft bounds (default: the recipe's)")
    p.add_argument("--position-scale", type=_positive_float, help="ablation: metres per plan-position unit (recipe's)")
    p.add_argument("--schedule", choices=("constant", "cosine"), help="ablation: learning-rate schedule (recipe's)")
    p.add_argument("--posterior-ce", type=_non_negative_float, help="ablation: weight of a cross-entropy teaching the "
                   "posterior the closest mode (default recipe: 1; reference: 0)")
    p.add_argument("--prior-ce", type=_non_negative_float, help="ablation: weight of a cross-entropy teaching the "
                   "prior the closest mode (with --mse-mode closest: winner-takes-all modes and a mode classifier)")
    p.add_argument("--wta-top-k", type=_int_in(1, 64), help="ablation: with --mse-mode closest, the MSE trains "
                   "this many nearest modes at the start, falling to 1 over the first half of the epochs "
                   "(evolving winner-takes-all; recipe's: 1)")
    p.add_argument("--kl-weight", type=_non_negative_float, help="ablation: weight of KL(q || p) (recipe's)")
    p.add_argument("--offroad", type=_non_negative_float, help="ablation: weight of the off-road loss term (recipe's)")
    p.add_argument("--offroad-margin", type=_non_negative_float, help="ablation: metres of road beside sidewalk "
                   "or vegetation the off-road term charges for (recipe's: 0)")
    p.add_argument("--dropout", type=_probability, help="ablation: dropout on the conv features and the fusion "
                   "input while training (recipe's)")
    p.add_argument("--weight-decay", type=_non_negative_float,
                   help="ablation: decoupled weight decay (AdamW; recipe's: 0)")
    p.add_argument("--grad-clip", type=_non_negative_float, help="ablation: cut the gradients' total norm to "
                   "this before each step (default recipe: 10; reference: 0, never)")
    p.add_argument("--rotate-deg", type=_non_negative_float, help="augment: turn each scene by up to this many "
                   "degrees (default recipe: 3; reference: 0, off)")
    p.add_argument("--plan-shift", type=_non_negative_float, help="augment: move each sample's plan alone by a "
                   "random offset of this standard deviation in metres (recipe's)")
    p.add_argument("--plan-rotate-deg", type=_non_negative_float, help="augment: turn each sample's plan alone "
                   "about the ego by up to this many degrees (recipe's)")
    p.add_argument("--mse-mode", choices=("posterior", "closest", "both"),
                   help="ablation: the mode the MSE term trains (default: the recipe's)")
    p.add_argument("--ll-modes", choices=("all", "closest"), help="ablation: the modes the mixture "
                   "log-likelihood trains: all (the paper) or only the one closest to the truth, the others keeping "
                   "--ll-pull-floor of its gradient (default recipe: closest, floor 0.9; reference: all)")
    p.add_argument("--ll-closest-from", type=_probability, metavar="FRACTION", help="ablation: --ll-modes closest "
                   "only after this fraction of the epochs, all modes before it (implies --ll-modes closest)")
    p.add_argument("--ll-closest-ramp", type=_probability, metavar="FRACTION", help="ablation: the losing modes' "
                   "share of the likelihood's gradient fades linearly to --ll-pull-floor over this fraction of the "
                   "epochs, from --ll-closest-from on, instead of the cut in one step (implies --ll-modes closest)")
    p.add_argument("--ll-pull-floor", type=_probability, metavar="FRACTION", help="ablation: the losing modes "
                   "keep this share of the likelihood's gradient after the cut (from the start without "
                   "--ll-closest-from: a weaker pull all along) (implies --ll-modes closest; default recipe: 0.9)")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("aggregate", help="mean and spread over runs (seeds) of evaluation reports")
    p.add_argument("reports", nargs="+", help="eval.json files written by evaluate --json")
    p.add_argument("--json", help="also write the aggregate here")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_aggregate)

    p = sub.add_parser("curves", help="learning curves of training runs: where each plateaued, and a plot")
    p.add_argument("runs", nargs="+", help="run folders (RUN/logs/metrics.csv) or metrics.csv files")
    p.add_argument("--out", help="also plot the curves here (PNG)")
    p.add_argument("--metrics", help="comma-separated logged names to plot (default: validation ADE_FULL, FDE, "
                   "DAC_FULL, minADE_12, the training loss and gradient norm)")
    p.add_argument("--label", action="append", help="a name per run, in order (default: the folder name)")
    p.add_argument("--window", type=_int_in(1, 100_000), default=5,
                   help="epochs at the end over which the gain in validation ADE_FULL is measured")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_curves)

    p = sub.add_parser("show", help="draw a sample (and a checkpoint's predicted modes) as a PNG")
    p.add_argument("dir")
    p.add_argument("--index", type=_non_negative_int, default=0)
    p.add_argument("--split", default="test")
    p.add_argument("--out", required=True)
    p.add_argument("--checkpoint")
    p.add_argument("--cache-dir")
    p.add_argument("--selection", choices=("prior", "drivable"),
                   help="the mode drawn as the trajectory (default: the checkpoint's; the prior's arg-max is drawn "
                   "red where it differs)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_show)

    p = sub.add_parser("evaluate", help="the paper's metrics for a checkpoint (or several) on a dataset split")
    p.add_argument("--checkpoint", required=True, nargs="+",
                   help="a .ckpt or model.safetensors; several (e.g. RUN/checkpoints/epoch*.ckpt) print one row each")
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--json", help="also write the results to this JSON file (one checkpoint)")
    p.add_argument("--json-dir", help="also write one report per checkpoint into this folder, as RUN-NAME.json")
    p.add_argument("--batch-size", type=_int_in(1, 65_536), default=64)
    p.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1, ...")
    p.add_argument("--cache-dir")
    p.add_argument("--precision", choices=("fp32", "bf16", "int8"), default="fp32",
                   help="inference precision of the model (tridentnet.runtime.fast)")
    p.add_argument("--backend", choices=("eager", "jit", "compile", "autotune"), default="eager")
    p.add_argument("--selection", choices=("prior", "drivable"),
                   help="which mode is the trajectory: the prior's arg-max, or the most likely mode that stays off "
                   "sidewalk and vegetation (default: the checkpoint's)")
    p.add_argument("--force", action="store_true", help="replace existing reports")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("predict", help="the modes and the chosen trajectory of one sample (JSON + its PNG)")
    p.add_argument("--checkpoint", required=True, help="model.safetensors, a .ckpt, or the authors' .pth")
    p.add_argument("--sample", required=True, help="<segment>/graphs/<j>.json")
    p.add_argument("--json", help="also write the prediction to this JSON file")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_predict)

    p = sub.add_parser("import-weights", help="the authors' published state_dict (.pth) as our model.safetensors")
    p.add_argument("weights")
    p.add_argument("--out", required=True)
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_import_weights)

    p = sub.add_parser("replay", help="a recorded or new drive through the online generator (10 Hz)")
    p.add_argument("--map", required=True, help="the OSM map the dataset was generated from (or: helsinki)")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--data", help="a generated dataset: replay one of its drives")
    p.add_argument("--segment", help="SPLIT/NAME, e.g. test/0003")
    p.add_argument("--from", dest="start", help="or a new drive: start lat,lon (or node id)")
    p.add_argument("--to", help="and destination lat,lon (or node id)")
    p.add_argument("--seed", type=_seed, default=0, help="of the new drive's world and simulation")
    p.add_argument("--backend", choices=("eager", "jit", "compile", "autotune"), default="eager")
    p.add_argument("--precision", choices=("fp32", "bf16", "int8"), default="fp32")
    p.add_argument("--realtime", action="store_true", help="hold the drive's own 10 Hz instead of full speed")
    p.add_argument("--out", help="a PNG strip of frames with the predicted modes")
    p.add_argument("--json", help="also write latency and scores to this JSON file")
    p.add_argument("--cache-dir")
    p.add_argument("--semantic", help="the semantic map to crop from: a GeoTIFF (any CRS) or a PNG + .pgw "
                   "(default: the drive's generated world)")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("bench", help="inference, training, loading and online speed on this machine")
    p.add_argument("--quick", action="store_true", help="fewer paths and repeats: under a minute")
    p.add_argument("--json", help="also write the measurements to this JSON file")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--threads", type=_int_in(0, 1024), default=0, help="torch threads (0: torch's default)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("export", help="a model with its preprocessing as ONNX or TorchScript (dynamic batch)")
    p.add_argument("checkpoint", help="model.safetensors or a .ckpt")
    p.add_argument("--format", choices=("onnx", "torchscript"), default="onnx")
    p.add_argument("--out", required=True)
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.set_defaults(func=cmd_export)
    return parser


def main(argv: list[str] | None = None) -> int:
    for stream in (sys.stdout, sys.stderr):  # a file name that is not UTF-8 prints as \x escapes, not a crash
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except TridentError as err:
        print(f"tridentnet: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        print(f"tridentnet: interrupted{': ' + str(err) if str(err) else ''}", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `tridentnet ... | head`: the reader left; no traceback at exit either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return 0


if __name__ == "__main__":
    sys.exit(main())
