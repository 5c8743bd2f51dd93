"""Learning curves of training runs: the per-epoch values of a run's ``logs/metrics.csv`` (Lightning's CSV
logger), a plateau summary that says whether longer training could still gain, and a plot of several runs."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

from tridentnet.errors import TridentError
from tridentnet.files import write_atomic

DEFAULT_METRICS = ("val/ade_full", "val/fde", "val/dac_full", "val/min_ade_12", "train/loss_epoch",
                   "train/grad_norm_epoch")
MONITOR = "val/ade_full"  # what best.ckpt is picked on (training.train.build_trainer)


@dataclass(frozen=True)
class Curves:
    """One run's logged values, one per epoch (Lightning's 0-based epoch numbers, as in checkpoint names)."""

    name: str
    values: dict[str, dict[int, float]]  # metric -> {epoch: value}

    def epochs(self, metric: str) -> list[int]:
        return sorted(self.values.get(metric, {}))

    def series(self, metric: str) -> tuple[list[int], list[float]]:
        epochs = self.epochs(metric)
        return epochs, [self.values[metric][e] for e in epochs]


def metrics_files(run: Path) -> list[Path]:
    """A run folder's logs in the order they were written: ``RUN/logs/metrics.csv``, then those of each
    ``--resume`` in place (``RUN/logs/resumed-<n>/metrics.csv``); or one CSV named directly."""
    if run.suffix == ".csv":
        paths = [run]
    else:
        logs = run / "logs"
        resumed = sorted((p for p in logs.glob("resumed-*/metrics.csv") if p.parent.name[8:].isdigit()),
                         key=lambda p: int(p.parent.name[8:]))  # "resumed-<n>"
        paths = [logs / "metrics.csv", *resumed]
    if not paths[0].is_file():
        raise TridentError(f"{run}: no training log ({paths[0]} not found; is this a `tridentnet train` run "
                           "folder?)")
    return paths


def _read_csv(path: Path, values: dict[str, dict[int, float]]) -> None:
    try:
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                epoch = int(float(row["epoch"]))
                for key, text in row.items():
                    if key in ("epoch", "step") or text in ("", None):
                        continue
                    value = float(text)
                    if math.isfinite(value):
                        values.setdefault(key, {})[epoch] = value
    except (KeyError, ValueError, TypeError, csv.Error, UnicodeDecodeError) as err:
        raise TridentError(f"{path}: not a Lightning metrics.csv ({err})") from err


def read_curves(run: Path, name: str | None = None) -> Curves:
    """Every metric's value per epoch. A metric logged more than once in an epoch (step values, or an epoch
    repeated after ``--resume``) keeps its last value: the one the run ended that epoch with."""
    values: dict[str, dict[int, float]] = {}
    for path in metrics_files(run):
        _read_csv(path, values)
    if not values:
        raise TridentError(f"{run}: its training log holds no logged values yet")
    if name is None:  # the run folder's name; a CSV renamed on its own (seed0.csv) names itself
        name = run.name if run.suffix != ".csv" else run.parent.parent.name if run.name == "metrics.csv" else run.stem
    return Curves(name, values)


@dataclass(frozen=True)
class Plateau:
    """How the monitored metric (lower is better) ended: its best value and epoch, its last value, and what the
    last ``window`` epochs gained over the best before them (0: no gain, a plateau)."""

    epochs: int
    best: float
    best_epoch: int
    last: float
    recent_gain: float | None  # None when the run has no more than ``window`` epochs
    window: int


def plateau(curves: Curves, metric: str = MONITOR, window: int = 5) -> Plateau:
    epochs, vals = curves.series(metric)
    if not epochs:
        raise TridentError(f"{curves.name}: no {metric} logged (no validation epoch finished?)")
    best_i = min(range(len(vals)), key=vals.__getitem__)
    gain = None
    if len(vals) > window:
        gain = min(vals[:-window]) - min(vals)
    return Plateau(len(epochs), vals[best_i], epochs[best_i], vals[-1], gain, window)


def format_plateaus(runs: list[Curves], metric: str = MONITOR, window: int = 5) -> str:
    lines = [f"{'run':<44} {'epochs':>6} {'best ' + metric:>20} {'at epoch':>8} {'last':>8} "
             f"{'gain, last ' + str(window):>14}"]
    for curves in runs:
        p = plateau(curves, metric, window)
        gain = "-" if p.recent_gain is None else f"{p.recent_gain:.4f}"
        lines.append(f"{curves.name:<44} {p.epochs:>6} {p.best:>20.4f} {p.best_epoch:>8} {p.last:>8.4f} {gain:>14}")
    return "\n".join(lines)


def plot_curves(runs: list[Curves], out: Path, metrics: tuple[str, ...] = DEFAULT_METRICS,
                force: bool = False) -> list[str]:
    """One panel per metric that some run logged, one line per run; written to ``out`` (PNG, or any format
    matplotlib knows by the suffix) through a temporary file, so a failed plot leaves nothing. Returns the
    metrics drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn = [m for m in metrics if any(c.epochs(m) for c in runs)]
    if not drawn:
        logged = sorted({m for c in runs for m in c.values})
        raise TridentError(f"none of {', '.join(metrics)} was logged; logged: {', '.join(logged)}")
    cols = min(3, len(drawn))
    rows = math.ceil(len(drawn) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for ax, metric in zip(axes.flat, drawn, strict=False):  # spare panels stay blank
        for curves in runs:
            epochs, vals = curves.series(metric)
            if epochs:
                ax.plot(epochs, vals, marker=".", label=curves.name)
        ys = [v for c in runs for v in c.series(metric)[1]]
        if min(ys) > 0 and max(ys) / min(ys) > 20:
            ax.set_yscale("log")
        ax.set_title(metric)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(drawn):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    try:
        write_atomic(out, lambda tmp: fig.savefig(tmp, dpi=110), force=force, what="the plot")
    except TridentError:  # the writer's own refusal (exists, a link, ...), as it is
        raise
    except ValueError as err:  # a suffix matplotlib cannot write
        raise TridentError(f"{out}: {err}") from err
    finally:
        plt.close(fig)
    return drawn
