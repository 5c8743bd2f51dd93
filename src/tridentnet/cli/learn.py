"""Commands that train and score: train, evaluate, aggregate, curves."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import yaml

from tridentnet.cli import UsageError, command
from tridentnet.cli.types import BatchSize, Window
from tridentnet.config import to_dict
from tridentnet.errors import TridentError
from tridentnet.files import check_output, read_bytes, shown, write_json
from tridentnet.models.config import (
    BackendChoice,
    ConvEncoderConfig,
    CVAEConfig,
    GraphEncoderConfig,
    Inputs,
    LossConfig,
    ModelConfig,
    ModelName,
    PrecisionChoice,
    Selection,
    Variant,
)
from tridentnet.models.recipes import RecipeName, recipe_length, recipe_model, recipe_part
from tridentnet.training.config import AugmentConfig, OptimConfig, TrainConfig

MODEL_GROUPS = ("semantic", "graph", "raster", "cvae", "loss")  # ModelConfig's parts that are option groups
TRAINER_ALIASES = {f"--{f.name}": f"--trainer.{f.name}" for f in dataclasses.fields(TrainConfig)}


def _recipe_given(rest: list[str]) -> str:
    """The recipe a command line names: the last ``--recipe`` or ``recipe:`` of a ``--config`` file, in order."""
    recipe = "default"
    for i, token in enumerate(rest):
        name, _, value = token.partition("=")
        if name not in ("--recipe", "--config"):
            continue
        value = value or (rest[i + 1] if i + 1 < len(rest) else "")
        if name == "--recipe":
            recipe = value
            continue
        try:
            text = Path(value).read_text() if Path(value).is_file() else value
            given = yaml.safe_load(text)
        except (OSError, yaml.YAMLError):
            continue  # the parser reports a config it cannot read
        if isinstance(given, dict) and isinstance(given.get("recipe"), str):
            recipe = given["recipe"]
    return recipe


def _recipe_parts(recipe: str, model: str = "tridentnet_v2", variant: str = "stpf") -> dict[str, Any]:
    """The configs recipe ``recipe`` trains with, by option group."""
    base = recipe_model(recipe, ModelConfig(model=model, variant=variant))  # type: ignore[arg-type]
    parts: dict[str, Any] = {group: getattr(base, group) for group in MODEL_GROUPS}
    parts["optim"] = recipe_part(recipe, "optim", OptimConfig())
    parts["augment"] = recipe_part(recipe, "augment", AugmentConfig())
    return parts


def _prepare_train(parser: Any, rest: list[str]) -> list[str]:
    """The recipe's choices become the defaults, so that a config file and the options override them."""
    recipe = _recipe_given(rest)
    try:
        parts = _recipe_parts(recipe)
    except TridentError:
        return rest  # the parser names the unknown recipe
    defaults: dict[str, Any] = {"selection": recipe_model(recipe).selection, "trainer.epochs": None,
                                "trainer.steps": None}
    for group, config in parts.items():
        defaults.update({f"{group}.{k}": v for k, v in to_dict(config).items()})
    parser.set_defaults(defaults)
    return rest


def _resolve_train(values: dict[str, Any]) -> dict[str, Any]:
    """The training length: the recipe's unless --epochs or --steps is given (not both)."""
    trainer = values["trainer"]
    if trainer["epochs"] is not None and trainer["steps"] is not None:
        raise UsageError("give --epochs or --steps, not both")
    if trainer["epochs"] is None and trainer["steps"] is None:
        trainer["epochs"], trainer["steps"] = recipe_length(values["recipe"])
    return values


def recipe_name(recipe: str, parts: dict[str, Any], base: dict[str, Any]) -> str:
    """``recipe`` and each option that departs from it: 'default', 'default+loss.kl_weight=0.5'."""
    changed = []
    for group, config in parts.items():
        if dataclasses.is_dataclass(config):
            ours, theirs = to_dict(config), to_dict(base[group])
            changed += [f"{group}.{k}={v}" for k, v in ours.items() if v != theirs[k]]
        elif config != base[group]:
            changed.append(f"{group}={config}")
    return "+".join([recipe, *changed])


@command(aliases={**TRAINER_ALIASES, "--lr": "--optim.lr"})
def cmd_train(*, data: str, out: str | None = None, recipe: RecipeName = "default", resume: str | None = None,
              cache_dir: str | None = None, model: ModelName = "tridentnet_v2", variant: Variant = "stpf",
              selection: Selection = "drivable", trainer: TrainConfig = TrainConfig(),
              optim: OptimConfig = OptimConfig(), augment: AugmentConfig = AugmentConfig(),
              loss: LossConfig = LossConfig(), cvae: CVAEConfig = CVAEConfig(),
              graph: GraphEncoderConfig = GraphEncoderConfig(), semantic: ConvEncoderConfig = ConvEncoderConfig(),
              raster: ConvEncoderConfig = ConvEncoderConfig(), inputs: Inputs = "both") -> None:
    """
    Args:
        data: dataset root (<split>/<segment>/graphs, semantic[, routed])
        out: run folder (default runs/<model>-<variant>; with --resume alone, the resumed run's)
        recipe: default: soft bounds, scaled plan, cosine schedule over 4,900 steps in whole epochs; reference: the
            authors' math exactly, 35 epochs. Its choices are the defaults of every option below
        resume: checkpoint to resume from (e.g. RUN/checkpoints/last.ckpt)
        cache_dir: processed-dataset cache (default ~/.cache/tridentnet)
        model: tridentnet_v2 (graph plan) or tridentnet (raster plan baseline)
        variant: the plan graph's node features (TridentNetV2)
        selection: which mode is the trajectory: the prior's arg-max, or the most likely drivable mode
        trainer: the length, batch, seed and machine (also as --epochs, --steps, --batch-size, --seed,
            --accelerator, --devices, --num-nodes, --strategy, --precision, ...)
        optim: the optimiser (also --lr)
        augment: training-time augmentation
        loss: the terms of the loss (paper Eq. 1 and ours)
        cvae: the CVAE head
        graph: the plan graph encoder
        semantic: the semantic crop's conv encoder
        raster: the rasterized plan's conv encoder (TridentNet)
        inputs: what the network reads: both (the paper's), plan (no semantic map) or map (no plan): the study's
            ablations
    """
    parts = {"selection": selection, "semantic": semantic, "graph": graph, "raster": raster, "cvae": cvae,
             "loss": loss, "optim": optim, "augment": augment}
    start = recipe_model(recipe, ModelConfig(model=model, variant=variant))
    base = {"selection": start.selection, **_recipe_parts(recipe, model, variant)}  # what the recipe alone gives
    config = dataclasses.replace(start, selection=selection, semantic=semantic, graph=graph, raster=raster, cvae=cvae,
                                 loss=loss, recipe=recipe_name(recipe, parts, base), inputs=inputs)
    default_out = f"runs/{model}-{variant}" if model == "tridentnet_v2" else f"runs/{model}"
    if resume and not out:  # a resumed run goes on in its own folder
        checkpoint = Path(resume)
        default_out = str(checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else checkpoint.parent)
    from tridentnet.training.train import train  # Lightning: after the config is known to be valid

    summary = train(Path(data), Path(out or default_out), config, optim, trainer,
                    cache_dir=Path(cache_dir) if cache_dir else None, resume=Path(resume) if resume else None,
                    augment=augment)
    print(f"trained {summary['epochs']} epochs, {summary['steps']} steps; "
          f"best checkpoint: {summary['best_checkpoint']}")


cmd_train.prepare = _prepare_train  # type: ignore[attr-defined]
cmd_train.resolve = _resolve_train  # type: ignore[attr-defined]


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


def _check_device(device: str) -> None:
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise TridentError(f"--device {device}: this torch build sees no CUDA device (try --device cpu)")
    if device.startswith("mps") and not torch.backends.mps.is_available():
        raise TridentError(f"--device {device}: no Apple MPS device here (try --device cpu)")


@command()
def cmd_evaluate(*, checkpoint: list[str], data: str, split: str = "test", json: str | None = None,
                 json_dir: str | None = None, batch_size: BatchSize = 64, device: str = "cpu",
                 cache_dir: str | None = None, precision: PrecisionChoice = "fp32", backend: BackendChoice = "eager",
                 selection: Selection | None = None, force: bool = False) -> None:
    """
    Args:
        checkpoint: a .ckpt or model.safetensors; several (e.g. RUN/checkpoints/epoch*.ckpt) print one row each
        data: the dataset
        split: the dataset split
        json: also write the results to this JSON file (one checkpoint)
        json_dir: also write one report per checkpoint into this folder, as RUN-NAME.json
        batch_size: samples per batch
        device: cpu, cuda, cuda:1, ...
        cache_dir: processed-dataset cache (default ~/.cache/tridentnet)
        precision: inference precision of the model (tridentnet.models.fast)
        backend: inference backend (tridentnet.models.fast)
        selection: which mode is the trajectory: the prior's arg-max, or the most likely mode that stays off
            sidewalk and vegetation (default: the checkpoint's)
        force: replace existing reports
    """
    from tridentnet.training.evaluate import evaluate, format_checkpoints, format_report

    checkpoints = [Path(c) for c in checkpoint]
    if json and len(checkpoints) > 1:
        raise TridentError("--json: one checkpoint only; --json-dir DIR writes one report per checkpoint")
    if json:
        check_output(Path(json), "--json", force)
    files = _report_files(checkpoints, Path(json_dir), force) if json_dir else []
    for path in checkpoints:
        if not path.is_file():
            raise TridentError(f"{path}: no such checkpoint")
    _check_device(device)
    if json_dir:
        Path(json_dir).mkdir(parents=True, exist_ok=True)
    reports = {}
    for i, path in enumerate(checkpoints):
        report = evaluate(path, Path(data), split=split, batch_size=batch_size, device=device,
                          cache_dir=Path(cache_dir) if cache_dir else None, precision=precision, backend=backend,
                          selection=selection)
        reports[_report_name(path)] = report
        if len(checkpoints) == 1:
            print(format_report(report))
        for target in ([Path(json)] if json else []) + files[i : i + 1]:
            write_json(target, report, force=force, allow_nan=True)
            print(f"wrote {target}")
    if len(checkpoints) > 1:
        print(f"{split} split of {data}; min_ade_12_ratio: minADE_12 / ADE_FULL, spread_m: how far apart the "
              "modes end, entropy: the prior's (nats)")
        print(format_checkpoints(reports))


@command(positional=("reports",))
def cmd_aggregate(*, reports: list[str], json: str | None = None, force: bool = False) -> None:
    """
    Args:
        reports: eval.json files written by evaluate --json
        json: also write the aggregate here
        force: replace an existing output file
    """
    from tridentnet.files import loads_json
    from tridentnet.training.evaluate import PAPER_COLUMNS, aggregate, format_aggregate

    if json:
        check_output(Path(json), "--json", force)
    read: list[dict] = []
    seen: dict[bytes, Path] = {}
    for path in map(Path, reports):
        data = read_bytes(path, "evaluation report")
        if data in seen:  # the same run twice would count as two seeds
            raise TridentError(f"{shown(path)}: the same report as {shown(seen[data])}; give each run once")
        seen[data] = path
        try:
            read.append(loads_json(data, shown(path)))
        except TridentError as err:
            raise TridentError(f"{shown(path)}: not a readable evaluation report ({err})") from err
        if not isinstance(read[-1], dict) or not isinstance(read[-1].get("results"), dict) or not read[-1]["results"]:
            raise TridentError(f"{shown(path)}: not an evaluation report (no 'results')")
    summary = aggregate(read)
    print(format_aggregate(summary, (*PAPER_COLUMNS, "min_ade_12", "wrong_side")))
    if json:
        write_json(Path(json), {"reports": reports, "aggregate": summary}, force=force, what="--json",
                   allow_nan=True)
        print(f"wrote {json}")


@command(positional=("runs",))
def cmd_curves(*, runs: list[str], out: str | None = None, metrics: str | None = None,
               label: list[str] | None = None, window: Window = 5, force: bool = False) -> None:
    """
    Args:
        runs: run folders (RUN/logs/metrics.csv) or metrics.csv files
        out: also plot the curves here (PNG)
        metrics: comma-separated logged names to plot (default: validation ADE_FULL, FDE, DAC_FULL, minADE_12, the
            training loss and gradient norm)
        label: a name per run, in order (default: the folder name)
        window: epochs at the end over which the gain in validation ADE_FULL is measured
        force: replace an existing output file
    """
    from tridentnet.training.curves import DEFAULT_METRICS, format_plateaus, plot_curves, read_curves

    if label and len(label) != len(runs):
        raise TridentError(f"--label: {len(label)} labels for {len(runs)} runs")
    labels: list[str | None] = list(label) if label else [None] * len(runs)
    read = [read_curves(Path(run), name) for run, name in zip(runs, labels, strict=True)]
    print(format_plateaus(read, window=window))
    if out:
        target = Path(out)
        check_output(target, "the plot", force)
        drawn = plot_curves(read, target, tuple(metrics.split(",")) if metrics else DEFAULT_METRICS, force=force)
        print(f"wrote {target} ({', '.join(drawn)})")


@command(positional=("runs",))
def cmd_steps(*, runs: list[str], out: str | None = None, label: list[str] | None = None,
              force: bool = False) -> None:
    """
    Args:
        runs: run folders (RUN/logs/steps.csv), or steps.csv files (gzipped too: NAME.csv.gz)
        out: also plot each run's gradient norms by module, loss terms and bound shares over steps here (PNG)
        label: a name per run, in order (default: the folder name)
        force: replace an existing output file
    """
    from tridentnet.training.diagnostics import plot_steps, read_steps, spike_summary

    if label and len(label) != len(runs):
        raise TridentError(f"--label: {len(label)} labels for {len(runs)} runs")
    names = list(label) if label else [Path(r).name.split(".")[0] if r.endswith((".csv", ".gz")) else Path(r).name
                                       for r in runs]
    read = {name: read_steps(Path(run)) for name, run in zip(names, runs, strict=True)}
    for name, columns in read.items():
        print(spike_summary(columns, name).line())
    if out:
        target = Path(out)
        check_output(target, "the plot", force)
        plot_steps(read, target, force=force)
        print(f"wrote {target}")
