"""``tridentnet experiment paper``: the paper's study (Tables 1 and 2) from its committed experiment files.

The files are in ``tridentnet/experiments/``: ``data.yaml`` (the data sets, as ``generate``'s options) and one file
per table (its data set, its models, the train config every run shares, and the paper's numbers). Every run is
``tridentnet train`` on a resolved config; its identity (the whole config and the data's fingerprint) is saved
beside its folder, so a run whose identity matches is reused or resumed from ``last.ckpt``, never retrained, and
a folder made by another config is refused. The study can so be carried on over days, a command at a time.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from importlib.resources import files
from pathlib import Path
from typing import Any

import yaml

from tridentnet.cli import command, resolve, run_resolved
from tridentnet.cli.types import Seeds
from tridentnet.errors import TridentError
from tridentnet.files import read_json, write_json, write_text

PAPER_FILES = ("table1-nominal", "table2-intersection")
COLUMNS = ("ade_full", "ade_half", "fde", "mde", "dac_full", "dac_half")
SELECTIONS = ("prior", "drivable")  # the paper's arg-max, and ours
REFERENCE_ROWS = ("ground truth", "follow the plan", "constant velocity")
# the paper's Table 3: parameters and average inference time (its machine, not named there)
PAPER_TABLE3 = {"TridentNetV2-STPF": ("11.5M", "6.18 ms"), "TridentNet (raster)": ("16.8M", "6.22 ms")}


def _spec(name: str) -> dict[str, Any]:
    text = (files("tridentnet") / "experiments" / f"{name}.yaml").read_text()
    return yaml.safe_load(text)


def _merge(base: dict[str, Any], more: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in more.items():
        out[key] = _merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def _data(out: Path, name: str, sets: dict[str, Any], quick: bool, map_: str | None) -> Path:
    """The data set ``name`` under OUT/data, generated once: an existing one is reused if its generator config is
    the one asked for, refused otherwise."""
    from dataclasses import asdict

    from tridentnet.cli.data import cmd_generate
    from tridentnet.generate.generator import preset_config

    options = _merge(sets[name], sets["quick"]["data"] if quick else {})
    if map_:
        options["map"] = map_
    config = preset_config(options["preset"], options.get("samples"), options["seed"], options["sample_every"],
                           options["warps"], options.get("train_samples"))
    folder = out / "data" / (f"{name}-quick" if quick else name)
    if (folder / "meta.json").is_file():
        recorded = read_json(folder / "meta.json", "meta.json").get("generator", {}).get("config")
        if recorded != json.loads(json.dumps(asdict(config))):
            raise TridentError(f"{folder}: a data set of another generator config; move it away (nothing removed)")
        return folder
    print(f"experiment: generating {folder} ({options})", file=sys.stderr, flush=True)
    folder.parent.mkdir(parents=True, exist_ok=True)
    cmd_generate(out=str(folder), **options)  # restarts its own killed run, refuses any other folder
    return folder


def _identity(values: dict[str, Any], data: Path) -> dict[str, Any]:
    """What makes a run the same run: its whole train config (without where it is written or resumed from) and
    the bytes of its data set's meta.json (its generator config, map hash and counts)."""
    config = {k: v for k, v in values.items() if k not in ("out", "resume", "cache_dir")}
    return {"train": config, "data_sha256": hashlib.sha256((data / "meta.json").read_bytes()).hexdigest()}


def _train_values(spec: dict[str, Any], model: dict[str, Any], seed: int, data: Path, run: Path,
                  cache: Path, quick: dict[str, Any]) -> dict[str, Any]:
    """The run's train config resolved by the train command itself (recipe defaults, then this config)."""
    config = _merge(_merge(_merge(spec["train"], model), quick), {"trainer": {"seed": seed}})
    config.update(data=str(data), out=str(run), cache_dir=str(cache))
    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as f:
        yaml.safe_dump(config, f)
    try:
        return resolve(("train",), ["--config", f.name])[1]
    finally:
        Path(f.name).unlink()


def _run(values: dict[str, Any], run: Path, data: Path, cache: Path) -> str:
    """Train (or resume, or reuse) one run and score its best checkpoint under both selections."""
    from tridentnet.cli.learn import cmd_train
    from tridentnet.training.evaluate import evaluate

    stamp = run.with_name(run.name + ".json")
    identity = _identity(values, data)
    if stamp.is_file():
        if read_json(stamp, "run identity") != json.loads(json.dumps(identity)):
            raise TridentError(f"{run}: made by another config or data (see {stamp.name}); move both away to run "
                               "it again (nothing removed)")
    elif run.exists():
        raise TridentError(f"{run}: exists without {stamp.name}; not a run of this study (nothing removed)")
    else:
        run.parent.mkdir(parents=True, exist_ok=True)
        write_json(stamp, identity, what="the run's identity")
    reports = [run / f"eval-{s}.json" for s in SELECTIONS]
    if all(r.is_file() for r in reports):
        return "reused"
    state = "evaluated"
    if not (run / "summary.json").is_file():
        last = run / "checkpoints" / "last.ckpt"
        state = "resumed" if last.is_file() else "trained"
        run_resolved(cmd_train, {**values, "resume": str(last) if last.is_file() else None})
    for selection, report in zip(SELECTIONS, reports, strict=True):
        if not report.is_file():
            result = evaluate(run / "checkpoints" / "best.ckpt", data, cache_dir=cache, selection=selection)
            write_json(report, result, allow_nan=True)
    return state


def _cell(values: dict[str, Any] | None, ci: list[list[float]] | None) -> str:
    if values is None:
        return "-"
    text = f"{values['mean']:.3f}" + (f" ± {values['std']:.3f}" if values["std"] is not None else "")
    if ci:
        text += f" [{sum(c[0] for c in ci) / len(ci):.2f}, {sum(c[1] for c in ci) / len(ci):.2f}]"
    return text


def _table(title: str, spec: dict[str, Any], reports: dict[str, list[dict[str, Any]]], selection: str) -> str:
    """One Markdown table: each model mean ± sd over seeds [mean drive-level 95 % interval], the reference rows,
    and the paper's number under each model's row."""
    from tridentnet.training.evaluate import aggregate

    lines = [f"### {title}: selection `{selection}`", "",
             "| method | runs | " + " | ".join(c.upper() for c in COLUMNS) + " |", "|---|---|" + "---|" * len(COLUMNS)]
    first: list[dict[str, Any]] = []
    for runs in reports.values():
        if not runs:
            continue
        first = first or runs
        summary = aggregate(runs)
        name = next(iter(summary))
        row = [_cell(summary[name].get(c), [r["results"][name]["ci95"][c] for r in runs
                                            if c in r["results"][name].get("ci95", {})]) for c in COLUMNS]
        lines.append(f"| {name} | {len(runs)} | " + " | ".join(row) + " |")
        paper = spec.get("paper", {}).get(name)
        if paper:
            lines.append("| *paper* | | " + " | ".join(f"*{paper[c]:.3f}*" for c in COLUMNS) + " |")
    if first:
        summary = aggregate(first)
        for name in REFERENCE_ROWS:
            lines.append(f"| {name} | {len(first)} | " + " | ".join(_cell(summary[name].get(c), None)
                                                                    for c in COLUMNS) + " |")
    return "\n".join(lines)


def _table3(quick: bool) -> dict[str, Any]:
    """Table 3 measured here by the bench's own timing (``runtime.bench.bench_models``), beside the paper's."""
    import time

    import torch

    from tridentnet.devices import cpu_identity
    from tridentnet.runtime.bench import bench_models

    measured = bench_models(quick, torch.device("cpu"))
    device = f"{cpu_identity()['model']}, {torch.get_num_threads()} threads, torch {torch.__version__}"
    lines = [f"### Table 3: size and batch-1 inference ({device}, {time.strftime('%Y-%m-%d')})", "",
             "| model | parameters | batch-1 generate, eager fp32 (median) | paper: parameters | paper: inference |",
             "|---|---|---|---|---|"]
    for name, m in measured.items():
        paper = PAPER_TABLE3.get(name, ("-", "-"))
        lines.append(f"| {name} | {m['parameters']:,} | {m['batch1_ms']:.2f} ms | {paper[0]} | {paper[1]} |")
    reduction = 1 - measured["TridentNetV2-STPF"]["parameters"] / measured["TridentNet (raster)"]["parameters"]
    lines += ["", f"The graph plan's model has {100 * reduction:.1f} % fewer parameters (the paper: 31 %). The "
              "fastest path on this CPU is in `tridentnet bench` (results/bench.md)."]
    return {"markdown": "\n".join(lines), "measured": {"device": device, **measured}}


@command()
def cmd_experiment_paper(*, out: str, seeds: Seeds = 3, quick: bool = False,
                         only: list[str] | None = None, map: str | None = None) -> None:
    """
    Args:
        out: the study's folder: data/, runs/ and the tables (paper.md, paper.json)
        seeds: seeds per model (0 .. seeds - 1)
        quick: a few hundred samples and a few steps per run: tries the whole pipeline in minutes (no numbers
            to keep)
        only: these tables only (table1-nominal, table2-intersection)
        map: generate the data sets from this OSM file instead of the embedded Helsinki map
    """
    root = Path(out)
    sets = _spec("data")
    quick_train = sets["quick"]["train"] if quick else {}
    names = list(only or PAPER_FILES)
    for name in names:
        if name not in PAPER_FILES:
            raise TridentError(f"--only {name}: choose among {', '.join(PAPER_FILES)}")
    specs = {name: _spec(name) for name in names}
    jobs = [(name, label, seed) for name in names for label in specs[name]["models"] for seed in range(seeds)]
    cache = root / "cache"
    reports: dict[str, dict[str, dict[str, list[dict[str, Any]]]]] = {
        name: {s: {label: [] for label in specs[name]["models"]} for s in SELECTIONS} for name in names}
    for i, (name, label, seed) in enumerate(jobs):
        spec = specs[name]
        data = _data(root, spec["data"], sets, quick, map)
        run = root / "runs" / data.name / f"{label}-seed{seed}"
        print(f"experiment [{i}/{len(jobs)} done] {name} {label} seed {seed}: {run}", file=sys.stderr, flush=True)
        values = _train_values(spec, spec["models"][label], seed, data, run, cache, quick_train)
        state = _run(values, run, data, cache)
        print(f"experiment [{i + 1}/{len(jobs)} done] {name} {label} seed {seed}: {state}", file=sys.stderr,
              flush=True)
        for selection in SELECTIONS:
            reports[name][selection][label].append(read_json(run / f"eval-{selection}.json", "evaluation report"))
    note = " (--quick: not numbers to keep)" if quick else ""
    sections = ["# The paper's study", "",
                f"{seeds} seed(s) per model{note}; each cell: mean ± standard deviation over seeds [the mean of the "
                "drive-level 95 % intervals]. Helsinki has traffic signals and crossings but no stop signs: STPF's "
                "stop/signal code carries signals only. The experiment files, as run:", ""]
    for name in names:
        sections += [f"```yaml\n# {name}.yaml\n{yaml.safe_dump(specs[name], sort_keys=False)}```", ""]
        for selection in SELECTIONS:
            sections += [_table(name, specs[name], reports[name][selection], selection), ""]
    table3 = _table3(quick)
    sections += [table3["markdown"], ""]
    write_text(root / "paper.md", "\n".join(sections), force=True, what="the study's tables")
    write_json(root / "paper.json", {"seeds": seeds, "quick": quick, "experiments": specs, "reports": {
        name: {s: {label: [r["results"] for r in runs] for label, runs in by.items()} for s, by in sel.items()}
        for name, sel in reports.items()}, "table3": table3["measured"]}, force=True, allow_nan=True)
    print(f"wrote {root / 'paper.md'} and {root / 'paper.json'}")
