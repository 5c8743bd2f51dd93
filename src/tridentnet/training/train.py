"""``tridentnet train``: Lightning training on one CPU, one GPU, or DDP across GPUs and nodes."""

from __future__ import annotations

import logging
import math
import os
import random
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.fabric.utilities.exceptions import MisconfigurationException
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import CSVLogger, Logger

from tridentnet.config import from_dict, to_dict
from tridentnet.data.config import LoaderConfig
from tridentnet.data.meta import DatasetMeta, check_geometry
from tridentnet.errors import Option, TridentError
from tridentnet.files import LOCK_FILE, folder_lock, is_empty_folder, shown, write_json
from tridentnet.interrupts import CtrlC
from tridentnet.models import ModelConfig
from tridentnet.models.io import save_model
from tridentnet.training.config import AugmentConfig, OptimConfig, TrainConfig, recipe_augment, recipe_optim
from tridentnet.training.datamodule import TrajectoryDataModule
from tridentnet.training.diagnostics import StepLog
from tridentnet.training.module import TrajectoryModule, loader_for, read_checkpoint
from tridentnet.version import __version__


def _devices(value: str) -> int | str | list[int]:
    if value == "auto":
        return value
    if "," in value:
        return [int(v) for v in value.split(",") if v]
    try:
        return int(value)
    except ValueError as err:
        raise TridentError(f"devices: expected auto, a count or a list like 0,1; got {value!r}") from err


RUN_FILE = "run.json"  # written first into a run folder: what the run is (its configs, data, version)
HALF_PRECISIONS = ("16-mixed", "16-true", "16")


def is_secondary_process() -> bool:
    """A DDP process other than the first of the first node (Lightning starts them with these variables): it
    writes into the run folder the first process has already checked and locked."""
    return any(os.environ.get(name, "0") != "0" for name in ("LOCAL_RANK", "NODE_RANK", "GROUP_RANK"))


def check_machine(config: TrainConfig) -> None:
    """Devices and precision against this machine, before any data is read or any folder made."""
    import torch

    accelerator = config.accelerator
    gpu = torch.cuda.is_available() or (hasattr(torch.backends, "mps") and torch.backends.mps.is_available())
    on_cpu = accelerator == "cpu" or (accelerator == "auto" and not gpu)
    if on_cpu and str(config.precision) in HALF_PRECISIONS:
        raise TridentError(f"precision {config.precision}: float16 needs a GPU; on a CPU use bf16-mixed (fast "
                           "where the CPU has AMX or AVX512-BF16) or 32-true")
    devices = _devices(config.devices)
    if on_cpu and devices != "auto":
        cores = os.cpu_count() or 1
        if not isinstance(devices, int) or not 1 <= devices <= cores:
            raise TridentError(f"devices {config.devices}: on a CPU, give a process count of 1..{cores} (this "
                               "machine's cores) or auto")
    elif accelerator in ("gpu", "cuda") and torch.cuda.is_available() and isinstance(devices, int | list):
        count = torch.cuda.device_count()
        wanted = devices if isinstance(devices, list) else list(range(devices))
        if (devices == -1 and count) or not wanted:
            return
        if len(wanted) > count or max(wanted) >= count:
            raise TridentError(f"devices {config.devices}: this machine has {count} GPU(s)")


def check_run_folder(out: Path, resume: Path | None) -> None:
    """A run owns its folder: a new run needs a new or empty folder; --resume continues the run it names, in its
    own folder (or in a new, empty one). A folder that holds something else is refused, naming what is there."""
    if out.exists() and not out.is_dir():
        raise TridentError(f"{shown(out)}: is a file; a run needs a folder")
    if not out.is_dir() or is_empty_folder(out):
        return
    if resume is not None and resume.resolve().parent.parent == out.resolve():
        return  # the run's own folder
    is_run = (out / RUN_FILE).is_file() or (out / "checkpoints").is_dir()
    if is_run and resume is None and not any((out / "checkpoints").glob("*.ckpt")):
        raise TridentError(f"{shown(out)}: holds a run that stopped before its first checkpoint (nothing to resume); "
                           f"remove the folder (rm -r {shown(out)}) to train it again, or choose a new ", Option("out"))
    if is_run:
        last = shown(out / "checkpoints" / "last.ckpt")
        hint: tuple[str | Option, ...] = (
            ("choose a new ", Option("out"), ", or continue it with ", Option("resume", last)) if resume is None
            else ("a resumed run goes on in its own folder (leave out ", Option("out"), ") or in an empty one",))
        raise TridentError(f"{shown(out)}: holds a previous run; ", *hint)
    names = sorted(p.name for p in out.iterdir() if p.name != LOCK_FILE)
    shown_names = ", ".join(names[:4]) + (f" and {len(names) - 4} more" if len(names) > 4 else "")
    raise TridentError(f"{shown(out)}: holds files that are not a run ({shown_names}); choose a new or empty ",
                       Option("out"), " (nothing was overwritten)")


def _csv_version(out: Path) -> str:
    """``logs/metrics.csv`` for a new run. Lightning's CSV logger deletes the file it finds, so a run resumed in
    its own folder logs to ``logs/resumed-<n>/metrics.csv`` instead and keeps the epochs before it
    (``training.curves`` reads them all, in order)."""
    logs = out / "logs"
    if not (logs / "metrics.csv").exists():
        return ""
    n = 1
    while (logs / f"resumed-{n}").exists():
        n += 1
    return f"resumed-{n}"


def _loggers(out: Path) -> list[Logger]:
    loggers: list[Logger] = [CSVLogger(out, name="logs", version=_csv_version(out))]
    try:
        import tensorboard  # noqa: F401
        from lightning.pytorch.loggers import TensorBoardLogger

        loggers.append(TensorBoardLogger(out, name="tensorboard", version=""))
    except ImportError:
        pass
    return loggers


class RandomState(L.Callback):
    """Saves the global random generators (torch, NumPy, Python) in every checkpoint and restores them on
    --resume, so the shuffling and augmentation of the epochs after a resume are those of an uninterrupted
    run: resumed and uninterrupted runs end with the same weights, bit for bit (``tests/test_training.py``).
    Plain lists and a uint8 tensor: loadable with ``weights_only=True``."""

    def state_dict(self) -> dict[str, Any]:
        kind, keys, pos, has_gauss, gauss = np.random.get_state()
        version, internal, py_gauss = random.getstate()
        return {"torch": torch.get_rng_state(), "numpy": [kind, np.asarray(keys).tolist(), pos, has_gauss, gauss],
                "python": [version, list(internal), py_gauss]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        torch.set_rng_state(state["torch"])
        kind, keys, pos, has_gauss, gauss = state["numpy"]
        np.random.set_state((kind, np.array(keys, dtype=np.uint32), pos, has_gauss, gauss))
        version, internal, py_gauss = state["python"]
        random.setstate((version, tuple(internal), py_gauss))


class LastCheckpoint(ModelCheckpoint):
    """``last.ckpt`` with optimizer and loop state, rewritten at the end of every epoch, so a killed run loses at
    most one epoch (its own class: its own state key, even when --checkpoint-every is 1)."""


class CtrlCCallback(L.Callback):
    """Training stops on Ctrl-C even where Python loses the KeyboardInterrupt (tridentnet.interrupts): the next
    batch end raises again from the loop, where Lightning's graceful shutdown handles it."""

    def __init__(self) -> None:
        self.ctrl_c = CtrlC()

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.ctrl_c.install()

    def on_train_batch_end(self, *args: Any, **kwargs: Any) -> None:
        self.ctrl_c.check()

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.ctrl_c.restore()


def _about(seconds: float) -> str:
    """A time left, as a person reads it: 45 s, 12 min, 2 h 05 min."""
    if not math.isfinite(seconds):
        return "?"
    minutes = round(seconds / 60)
    return f"{seconds:.0f} s" if seconds < 60 else f"{minutes} min" if minutes < 60 else \
        f"{minutes // 60} h {minutes % 60:02d} min"


class LineProgress(L.Callback):
    """Training's progress as plain lines on stderr, where stderr is no terminal (a log file, a batch job's output,
    each run of ``experiment --jobs``), and the progress bar draws nothing: a line every ``every_s`` seconds and
    at each epoch's end, from the first process only."""

    def __init__(self, every_s: float = 60.0) -> None:
        self.every_s = every_s
        self.total = self.first = 0
        self.began = self.last = 0.0

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.first = trainer.global_step  # a resumed run counts its speed from here
        per_epoch = int(trainer.num_training_batches) if math.isfinite(trainer.num_training_batches) else 0
        self.total = self.first + max(0, (trainer.max_epochs or 1) - trainer.current_epoch) * per_epoch
        if trainer.max_steps > 0:
            self.total = min(self.total, trainer.max_steps)
        self.began = self.last = time.monotonic()

    def on_train_batch_end(self, trainer: L.Trainer, *args: Any, **kwargs: Any) -> None:
        if time.monotonic() - self.last >= self.every_s:
            self._line(trainer)

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._line(trainer)

    def _line(self, trainer: L.Trainer) -> None:
        now = self.last = time.monotonic()
        if not trainer.is_global_zero:
            return
        step = trainer.global_step
        rate = (step - self.first) / (now - self.began) if now > self.began else 0.0
        left = (self.total - step) / rate if rate > 0 else math.inf
        loss = trainer.callback_metrics.get("train/loss_step")
        shown_loss = f", loss {float(loss):.3f}" if loss is not None else ""
        print(f"epoch {trainer.current_epoch + 1}/{trainer.max_epochs}, step {step}/{self.total}"
              f"{shown_loss}, {rate:.2f} steps/s, about {_about(left)} left", file=sys.stderr, flush=True)


def build_trainer(out: Path, config: TrainConfig, extra_callbacks: list[Any] | None = None) -> L.Trainer:
    checkpoints = out / "checkpoints"
    # periodic and best: weights and config (46 MB each); last: everything --resume needs (138 MB with Adam state)
    periodic = ModelCheckpoint(dirpath=checkpoints, filename="epoch{epoch:03d}", auto_insert_metric_name=False,
                               every_n_epochs=config.checkpoint_every, save_top_k=-1, save_weights_only=True)
    # best.ckpt is overwritten, never versioned: a run resumed from a moved folder (whose restored state does not
    # know the best.ckpt there) would otherwise write best-v1.ckpt beside it
    best = ModelCheckpoint(dirpath=checkpoints, filename="best", monitor="val/ade_full", mode="min",
                           save_top_k=1, auto_insert_metric_name=False, save_weights_only=True,
                           enable_version_counter=False)
    last = LastCheckpoint(dirpath=checkpoints, filename="last", save_top_k=1, every_n_epochs=1,
                          enable_version_counter=False)
    terminal = sys.stderr.isatty()  # else plain lines (LineProgress): a progress bar draws nothing in a log file
    return L.Trainer(
        default_root_dir=out,
        max_epochs=config.epochs or 1,  # a length in steps sets it once the data is known (train)
        accelerator=config.accelerator,
        devices=_devices(config.devices),
        num_nodes=config.num_nodes,
        strategy=config.strategy,
        precision=config.precision,
        logger=_loggers(out),
        callbacks=[periodic, best, last, RandomState(), CtrlCCallback(), StepLog(out),
                   *([] if terminal else [LineProgress()]),
                   *(extra_callbacks or [])],
        enable_progress_bar=terminal,
        limit_train_batches=config.limit_train_batches,
        limit_val_batches=config.limit_val_batches,
        log_every_n_steps=config.log_every_n_steps,
        deterministic=config.deterministic,
    )


def epochs_for_steps(steps: int, samples: int, batch_size: int, world_size: int = 1,
                     limit_batches: int | float = 1.0) -> int:
    """The fewest whole epochs that make at least ``steps`` optimiser steps on ``samples`` training samples.

    Each of the ``world_size`` processes sees ceil(samples / world_size) of them (the distributed sampler pads the
    ranks to equal length) in batches of ``batch_size``, the last one short; ``limit_batches`` is Lightning's
    ``limit_train_batches`` (an int caps the batches per epoch, a float keeps that fraction of them).
    """
    batches = math.ceil(math.ceil(samples / world_size) / batch_size)
    batches = min(batches, limit_batches) if isinstance(limit_batches, int) else max(1, int(batches * limit_batches))
    return max(1, math.ceil(steps / max(1, batches)))


def _flatten(prefix: str, value: Any) -> dict[str, Any]:
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, sub in value.items():
            out.update(_flatten(f"{prefix}.{key}" if prefix else key, sub))
        return out
    return {prefix: list(value) if isinstance(value, tuple) else value}


def _check_same_run(resume: Path, hparams: dict[str, Any], model: ModelConfig, optim: OptimConfig,
                    augment: AugmentConfig, loader: LoaderConfig) -> None:
    """--resume continues the run it names: a command line whose model, loss, optimiser or augmentation
    differs from the checkpoint's is refused, naming the first differences (the recipe's name aside)."""
    # the saved configs with today's defaults for fields added since the run began
    saved = _flatten("", {"model": ModelConfig.from_dict(hparams.get("model") or {}).to_dict(),
                          "optim": to_dict(from_dict(OptimConfig, hparams.get("optim") or {})),
                          "augment": to_dict(from_dict(AugmentConfig, hparams.get("augment") or {})),
                          "loader": hparams.get("loader") or {}})
    wanted = _flatten("", {"model": model.to_dict(), "optim": to_dict(optim), "augment": to_dict(augment),
                           "loader": to_dict(loader) if hparams.get("loader") else {}})
    # the recipe's name is a label of the fields compared here: a command line that spells the saved config under
    # another name (a recipe that has since taken in the run's change, say) continues the same run
    diff = [f"{k} {saved.get(k)!r} -> {wanted.get(k)!r}" for k in sorted(set(saved) | set(wanted))
            if saved.get(k) != wanted.get(k) and k != "model.recipe"]
    if diff:
        raise TridentError(f"{resume}: this command line differs from the run it resumes ({'; '.join(diff[:3])}"
                           f"{'; ...' if len(diff) > 3 else ''}); repeat the run's own options")


def train(data: str | Path, out: str | Path, model: ModelConfig, optim: OptimConfig | None, config: TrainConfig, *,
          loader: LoaderConfig | None = None, cache_dir: str | Path | None = None, resume: str | Path | None = None,
          extra_callbacks: list[Any] | None = None, augment: AugmentConfig | None = None) -> dict[str, Any]:
    """Train and return a summary (the best checkpoint, the last epoch's validation metrics).

    ``optim`` and ``augment`` None: those of the recipe the model config was made from (``model.recipe``), as
    the CLI trains it; the authors' (no clip, no augmentation) for a custom config. An ``OptimConfig()`` passed
    in is used as it is: with ``recipe_model("default")`` that drops the recipe's gradient clip.
    """
    data, out = Path(data), Path(out)
    cache_dir = Path(cache_dir) if cache_dir is not None else None
    resume = Path(resume) if resume is not None else None
    if optim is None:
        optim = recipe_optim(model.recipe)
    if augment is None:
        augment = recipe_augment(model.recipe)
    check_geometry(DatasetMeta.load(data), model.geometry, model.geometry_fields, model_name=model.name,
                   data_name=str(data))  # before anything is read or written
    if is_secondary_process():
        return _train(data, out, model, optim, config, loader, cache_dir, resume, extra_callbacks, augment)
    check_run_folder(out, resume)
    check_machine(config)
    with folder_lock(out, "train"):
        check_run_folder(out, resume)  # again, under the lock
        return _train(data, out, model, optim, config, loader, cache_dir, resume, extra_callbacks, augment)


def _check_resume(resume: Path, model: ModelConfig, optim: OptimConfig, augment: AugmentConfig,
                  loader: LoaderConfig) -> None:
    """A checkpoint to resume from: the same model, with its optimiser's state, of the same run."""
    raw = read_checkpoint(resume)
    resumed = ModelConfig.from_dict(raw["hyper_parameters"]["model"])
    if (resumed.model, resumed.variant) != (model.model, model.variant):
        raise TridentError(f"{resume}: holds a {resumed.name} model, not {model.name}")
    if "optimizer_states" not in raw:
        raise TridentError(f"{resume}: holds weights only; resume from RUN/checkpoints/last.ckpt")
    _check_same_run(resume, raw["hyper_parameters"], model, optim, augment, loader)


def _set_epochs_for_steps(trainer: L.Trainer, datamodule: TrajectoryDataModule, config: TrainConfig) -> None:
    """A length given in steps as the fewest whole epochs that make it, on this data set and these devices."""
    if not config.steps:
        raise TridentError("train: give a training length, in epochs or in steps")
    datamodule.setup("fit")
    samples = len(datamodule.datasets["train"])
    epochs = epochs_for_steps(config.steps, samples, config.batch_size, trainer.world_size,
                              config.limit_train_batches)
    trainer.fit_loop.max_epochs = epochs
    if trainer.is_global_zero:
        print(f"training {epochs} epochs: the fewest that make {config.steps} steps of {config.batch_size} "
              f"on {samples} samples and {trainer.world_size} device(s)", file=sys.stderr)


def _fit(trainer: L.Trainer, module: TrajectoryModule, datamodule: TrajectoryDataModule, resume: Path | None,
         out: Path) -> None:
    """``trainer.fit``: a write the machine refused names the run's folder; Ctrl-C is an interrupt."""
    # weights_only: Lightning reloads the file itself; never let it unpickle arbitrary objects
    try:
        trainer.fit(module, datamodule=datamodule, ckpt_path=str(resume) if resume else None, weights_only=True)
    except OSError as err:  # a checkpoint or a log that could not be written: name the run's folder
        err.filename = err.filename or str(out)
        raise
    except SystemExit as exc:  # Lightning's own Ctrl-C handling ends in sys.exit(1): report it as an interrupt
        if trainer.interrupted:
            raise KeyboardInterrupt(f"training interrupted; {out / 'checkpoints' / 'last.ckpt'} holds the last "
                                    "finished epoch (resume from it)") from exc
        raise
    finally:
        for callback in getattr(trainer, "callbacks", []):  # set by Lightning at run time
            if isinstance(callback, CtrlCCallback):
                callback.ctrl_c.restore()


def load_best(net: torch.nn.Module, best: str | Path) -> None:
    """The weights of checkpoint ``best`` into ``net`` (a run's ``model.safetensors`` holds its best epoch, as
    ``best.ckpt`` does); nothing where there is no best checkpoint (a run without validation)."""
    if not best:
        return
    state = read_checkpoint(best)["state_dict"]
    net.load_state_dict({k.removeprefix("net."): v for k, v in state.items() if k.startswith("net.")})


def _train(data: Path, out: Path, model: ModelConfig, optim: OptimConfig, config: TrainConfig,
           loader: LoaderConfig | None, cache_dir: Path | None, resume: Path | None,
           extra_callbacks: list[Any] | None, augment: AugmentConfig) -> dict[str, Any]:
    if resume is not None:
        _check_resume(resume, model, optim, augment, loader_for(model, loader))
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)
    for noise in (".*LeafSpec.*", ".*smaller than the logging interval.*", ".*does not have many workers.*"):
        warnings.filterwarnings("ignore", message=noise)
    L.seed_everything(config.seed, workers=True, verbose=False)
    try:  # a bad accelerator, strategy or precision is an error before any data is read or folder written
        trainer = build_trainer(out, config, extra_callbacks)
    except (MisconfigurationException, ValueError, RuntimeError) as err:
        raise TridentError(f"trainer: {str(err).splitlines()[0]}") from err
    datamodule = TrajectoryDataModule(
        data, variant=model.variant, batch_size=config.batch_size, num_workers=config.num_workers,
        config=loader_for(model, loader), cache_dir=cache_dir, need_raster=model.model == "tridentnet",
    )
    try:
        datamodule.prepare_data()  # build caches up front so errors surface before any process is launched
    except OSError as err:
        err.filename = err.filename or str(cache_dir or "the cache folder")
        raise
    if config.epochs is None:
        _set_epochs_for_steps(trainer, datamodule, config)
    loader_config = loader_for(model, loader)
    provenance = {"version": __version__, "data": str(Path(data).resolve()),
                  "train_cache": datamodule._cache(datamodule.train_split).path.name}  # split-<content hash>
    module = TrajectoryModule.create(model, optim, augment, loader=loader_config, provenance=provenance)
    out.mkdir(parents=True, exist_ok=True)
    if trainer.is_global_zero and not (out / RUN_FILE).exists():
        write_json(out / RUN_FILE, {"kind": "tridentnet run", "model": model.to_dict(), "optim": to_dict(optim),
                                    "augment": to_dict(augment), "loader": to_dict(loader_config),
                                    "train": to_dict(config), "provenance": provenance}, what="the run file")
    _fit(trainer, module, datamodule, resume, out)
    summary: dict[str, Any] = {"model": model.name, "epochs": trainer.current_epoch, "steps": trainer.global_step,
                               "out": str(out)}
    best = trainer.checkpoint_callbacks[1]
    summary["best_checkpoint"] = getattr(best, "best_model_path", "")
    summary["val"] = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
    if trainer.is_global_zero:  # the weights best.ckpt holds: what evaluate reports, not the last epoch's
        load_best(module.net, summary["best_checkpoint"])
        save_model(module.net, out / "model.safetensors", loader=to_dict(loader_config), force=True)
        write_json(out / "summary.json", summary, force=True, what="the run summary", allow_nan=True)
    return summary
