"""Training keeps its work: last.ckpt is written at every epoch end, so a crashed run resumes from it."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal, cast

import lightning as L
import pytest
import torch

from tridentnet.models.recipes import recipe_model
from tridentnet.training.config import OptimConfig, TrainConfig
from tridentnet.training.curves import read_curves
from tridentnet.training.train import train


class _Crash(L.Callback):
    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.current_epoch == 1:
            raise RuntimeError("simulated crash in the second epoch")


def test_a_crashed_run_resumes_from_its_last_epoch(fixture_dataset: Path, shared_cache: Path, tmp_path: Path) -> None:
    """A length in steps, 5 at 2 batches an epoch, trains 3 whole epochs (6 steps), resumed or not."""
    config = TrainConfig(epochs=None, steps=5, batch_size=16, accelerator="cpu", devices="1", limit_train_batches=2,
                         limit_val_batches=1, checkpoint_every=5)
    model = recipe_model("default")
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(fixture_dataset, tmp_path / "run", model, OptimConfig(), config, cache_dir=shared_cache,
              extra_callbacks=[_Crash()])
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    state = torch.load(last, map_location="cpu", weights_only=True)
    assert state["epoch"] == 0 and state["global_step"] == 2 and "optimizer_states" in state
    logged_before = (tmp_path / "run" / "logs" / "metrics.csv").read_text()
    summary = train(fixture_dataset, tmp_path / "run", model, OptimConfig(), config, cache_dir=shared_cache,
                    resume=last)  # in its own folder, as `tridentnet train --resume RUN/checkpoints/last.ckpt`
    assert (summary["epochs"], summary["steps"]) == (3, 6)
    resumed = torch.load(last, map_location="cpu", weights_only=True)
    assert resumed["global_step"] == 6
    # the log of the epoch before the crash survives the resume (Lightning's CSV logger would delete it)
    assert (tmp_path / "run" / "logs" / "metrics.csv").read_text() == logged_before
    curves = read_curves(tmp_path / "run")
    assert curves.epochs("val/ade_full") == [0, 1, 2] and curves.epochs("train/loss_epoch") == [0, 1, 2]
    # the per-step log covers the run once: the resume appends its steps after the crashed run's two
    steps = _steps(tmp_path / "run")
    assert [int(r["step"]) for r in steps] == [1, 2, 3, 4, 5, 6]


def _steps(run: Path) -> list[dict[str, str]]:
    import csv

    with open(run / "logs" / "steps.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_the_step_log_splits_the_gradient_by_module(fixture_dataset: Path, shared_cache: Path,
                                                    tmp_path: Path) -> None:
    """logs/steps.csv: every step's module norms are a partition of the total norm (their squares sum to its
    square, so no parameter is left out or counted twice), the terms and bound shares are there, and the learning
    rate is the one the step used (the warm-up's first step: a quarter of 2e-3 for 4 warm-up steps)."""
    import math

    config = TrainConfig(epochs=1, batch_size=16, accelerator="cpu", devices="1", limit_train_batches=3,
                         limit_val_batches=1)
    train(fixture_dataset, tmp_path / "run", recipe_model("default"),
          OptimConfig(lr=2e-3, warmup_steps=4, schedule="constant"), config, cache_dir=shared_cache)
    rows = _steps(tmp_path / "run")
    assert [int(r["step"]) for r in rows] == [1, 2, 3]
    parts = ("plan_encoder", "semantic_encoder", "fusion", "prior", "posterior", "decoder")
    for row in rows:
        total = math.sqrt(sum(float(row[f"grad_{k}"]) ** 2 for k in parts))
        assert total == pytest.approx(float(row["grad_norm"]), rel=1e-4)
        assert 0.0 <= float(row["diag_var_at_bound"]) <= 1.0 and float(row["diag_attention_score_max"]) > 0
        assert {"loss", "log_likelihood", "kl", "mse", "prior_ce", "posterior_ce"} <= set(row)
    assert [float(r["lr"]) for r in rows] == pytest.approx([5e-4, 8.75e-4, 1.25e-3])


def test_spikes_are_found_by_step_module_and_term(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`tridentnet steps`: a hand-made step log with one step at 500x the median norm, most of it in the plan
    encoder and its MSE 50x its median, is reported as one spike at that step, by that module and term."""
    import csv

    from tridentnet.cli import main

    path = tmp_path / "run" / "logs" / "steps.csv"
    path.parent.mkdir(parents=True)
    columns = ["step", "grad_norm", "grad_plan_encoder", "grad_decoder", "mse", "kl"]
    with path.open("w", newline="") as f:
        out = csv.writer(f)
        out.writerow(columns)
        for step in range(1, 401):
            spike = step == 300
            out.writerow([step, 5000.0 if spike else 10.0, 4990.0 if spike else 6.0, 99.0 if spike else 8.0,
                          50.0 if spike else 1.0, 2.0 if spike else 1.0])
    assert main(["steps", str(tmp_path / "run"), "--out", str(tmp_path / "steps.png")]) == 0
    line = capsys.readouterr().out.splitlines()[0]
    assert "largest 500x it at step 300 (1 spike(s) over 100x)" in line
    assert "plan_encoder holds 100 % of the squared norm and mse is 50x its median" in line
    assert (tmp_path / "steps.png").stat().st_size > 10_000


def test_warm_up_then_schedule() -> None:
    """The rate over steps with a 4-step warm-up at lr 1: 1/4 rising linearly to 1 at step 4, then constant, or
    a cosine over the 4 steps left (a hand-worked table)."""
    from tridentnet.models import ModelConfig
    from tridentnet.training.module import TrajectoryModule

    def rates(schedule: Literal["constant", "cosine"]) -> list[float]:
        module = TrajectoryModule.create(ModelConfig(), OptimConfig(lr=1.0, warmup_steps=4, schedule=schedule))
        module._trainer = type("T", (), {"estimated_stepping_batches": 8, "precision": "32-true"})()
        out = module.configure_optimizers()
        optimizer, scheduler = out["optimizer"], out["lr_scheduler"]["scheduler"]
        seen = []
        for _ in range(8):
            seen.append(optimizer.param_groups[0]["lr"])
            optimizer.step()
            scheduler.step()
        return seen

    warm = [0.25, 0.4375, 0.625, 0.8125]
    assert rates("constant") == pytest.approx(warm + [1.0] * 4)
    # cosine over T = 4 steps: (1 + cos(pi t / 4)) / 2 for t = 0..3
    assert rates("cosine") == pytest.approx([*warm, 1.0, 0.853553, 0.5, 0.146447], abs=1e-6)


def test_a_length_in_steps_is_whole_epochs() -> None:
    from tridentnet.training.train import epochs_for_steps

    # the stretched intersection set: 10,626 training samples in 333 batches of 32; 14 epochs are 4,662 steps
    assert epochs_for_steps(4900, 10626, 32) == 15
    assert epochs_for_steps(4995, 10626, 32) == 15 and epochs_for_steps(4996, 10626, 32) == 16
    assert epochs_for_steps(4900, 22152, 32) == 8  # the nominal set: 693 batches, 7 epochs are 4,851 steps
    # two processes: 5,313 samples each, 167 batches (166 full and one of 1); 29 epochs are 4,843 steps
    assert epochs_for_steps(4900, 10626, 32, world_size=2) == 30
    assert epochs_for_steps(4, 65, 32, world_size=2) == 2  # 33 samples a rank, one padded: 2 batches an epoch
    assert epochs_for_steps(10, 10626, 32, limit_batches=3) == 4  # at most 3 batches an epoch
    assert epochs_for_steps(10, 640, 32, limit_batches=0.25) == 2  # a quarter of 20 batches: 5
    assert epochs_for_steps(1, 5, 32) == 1


def test_a_non_finite_loss_stops_training_before_the_weights_change() -> None:
    from tridentnet import TridentError
    from tridentnet.training.module import TrajectoryModule

    module = TrajectoryModule.create(recipe_model("default"))
    batch = {"semantic": torch.ones(2, 400, 400, dtype=torch.uint8), "plan": torch.zeros(2, 40, 3),
             "target": torch.cumsum(torch.full((2, 10, 2), 3.0), 1)}
    batch["plan"][1, 25, 0] = float("nan")  # one bad plan node
    before = [p.detach().clone() for p in module.parameters()]
    with pytest.raises(TridentError, match="non-finite loss"):
        module.training_step(batch, 0)
    assert all(torch.equal(a, b) for a, b in zip(before, module.parameters(), strict=True))


def test_a_run_carries_its_loader_config_and_provenance(fixture_dataset: Path, shared_cache: Path,
                                                        tmp_path: Path) -> None:
    """Targets built 2.5 m apart in training are rebuilt 2.5 m apart by evaluate, from the checkpoint alone; with
    no optimiser config, the model's recipe's is trained and saved."""
    from tridentnet import __version__
    from tridentnet.data.config import LoaderConfig
    from tridentnet.training.evaluate import evaluate
    from tridentnet.training.module import load_checkpoint

    config = TrainConfig(epochs=1, batch_size=16, accelerator="cpu", devices="1", limit_train_batches=1,
                         limit_val_batches=1)
    run = tmp_path / "run"
    train(fixture_dataset, run, recipe_model("default"), None, config, cache_dir=shared_cache,
          loader=LoaderConfig(spacing=2.5))
    for path in (run / "checkpoints" / "last.ckpt", run / "model.safetensors"):
        module = load_checkpoint(path)
        assert module.loader_config is not None and module.loader_config.spacing == 2.5
    hparams = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["hyper_parameters"]
    assert hparams["provenance"]["version"] == __version__ and hparams["provenance"]["train_cache"].startswith("train-")
    assert (hparams["optim"]["schedule"], hparams["optim"]["grad_clip"]) == ("cosine", 10.0)
    report = evaluate(run / "model.safetensors", fixture_dataset, cache_dir=shared_cache)
    assert report["loader"]["spacing"] == 2.5


def test_a_resumed_run_ends_bit_identical_to_an_uninterrupted_one(fixture_dataset: Path, shared_cache: Path,
                                                                  tmp_path: Path) -> None:
    """Shuffling and rotation augmentation draw from the global generators: their state travels in last.ckpt."""
    from tridentnet.training.config import AugmentConfig

    def config(epochs: int) -> TrainConfig:
        return TrainConfig(epochs=epochs, batch_size=8, accelerator="cpu", devices="1", limit_train_batches=3,
                           limit_val_batches=1, seed=5)

    model, augment = recipe_model("default"), AugmentConfig(rotation_deg=5.0)
    train(fixture_dataset, tmp_path / "whole", model, OptimConfig(), config(2), cache_dir=shared_cache,
          augment=augment)
    with pytest.raises(RuntimeError, match="simulated crash"):  # killed at the start of its second epoch
        train(fixture_dataset, tmp_path / "half", model, OptimConfig(), config(2), cache_dir=shared_cache,
              augment=augment, extra_callbacks=[_Crash()])
    torch.manual_seed(123)  # whatever happened in between
    train(fixture_dataset, tmp_path / "resumed", model, OptimConfig(), config(2), cache_dir=shared_cache,
          augment=augment, resume=tmp_path / "half" / "checkpoints" / "last.ckpt")
    whole = torch.load(tmp_path / "whole" / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    resumed = torch.load(tmp_path / "resumed" / "checkpoints" / "last.ckpt", weights_only=True)["state_dict"]
    assert whole.keys() == resumed.keys()
    assert all(torch.equal(whole[k], resumed[k]) for k in whole)


def test_weight_decay_is_decoupled() -> None:
    """--weight-decay W shrinks every weight by lr * W per step whatever its gradient (AdamW), which a zero
    gradient shows: Adam's own update is then 0, and an L2 term added to the gradient would move the weight by
    the full Adam step (~lr) instead of by the product lr * W * weight."""
    from tridentnet.models import ModelConfig
    from tridentnet.training.module import TrajectoryModule

    module = TrajectoryModule.create(ModelConfig(), OptimConfig(lr=1e-2, weight_decay=0.5, schedule="constant"))
    optimizer = module.configure_optimizers()
    weight = module.net.cvae.prior.weight
    before = weight.detach().clone()
    for p in module.parameters():
        p.grad = torch.zeros_like(p)
    optimizer.step()
    torch.testing.assert_close(weight.detach(), before * (1 - 1e-2 * 0.5), rtol=1e-6, atol=1e-9)


def test_evolving_winner_takes_all_schedule() -> None:
    """--wta-top-k 12 over 10 epochs: 12 ** (1 - e / 5) rounded (worked by hand), then plain winner-takes-all
    from the halfway epoch on; without the option (or a trainer) it is 1 throughout."""
    import dataclasses
    from types import SimpleNamespace

    from tridentnet.training.module import TrajectoryModule

    config = recipe_model("default")
    evolving = dataclasses.replace(config, loss=dataclasses.replace(config.loss, wta_top_k_start=12))
    module, plain = TrajectoryModule.create(evolving), TrajectoryModule.create(config)
    assert module.wta_top_k() == 1  # no trainer: an evaluation or export forward
    got = []
    for epoch in range(10):
        for m in (module, plain):
            m._trainer = cast(Any, SimpleNamespace(max_epochs=10, current_epoch=epoch))
        got.append(module.wta_top_k())
        assert plain.wta_top_k() == 1
    assert got == [12, 7, 4, 3, 2, 1, 1, 1, 1, 1]


def test_likelihood_cut_schedule() -> None:
    """The losing modes' share of the likelihood's gradient per epoch, over 10 epochs: --ll-closest-from 0.4
    gives 1 in epochs 0-3 and 0 from epoch 4 on; with --ll-closest-ramp 0.4 from 0.2 it is 1 up to epoch 2,
    then falls by 1/4 per epoch to 0 at epoch 6, and with --ll-pull-floor 0.5 as well by 1/8 to 0.5; the floor
    alone is 0.5 throughout; --ll-modes closest with a floor of 0 is 0 throughout; the default recipe's 0.9
    throughout; --ll-modes all (the paper) 1 throughout."""
    import dataclasses
    from types import SimpleNamespace

    from tridentnet.training.module import TrajectoryModule

    config = recipe_model("default")

    def variant(**loss: Any) -> TrajectoryModule:
        return TrajectoryModule.create(dataclasses.replace(config, loss=dataclasses.replace(config.loss, **loss)))

    modules = [variant(ll_modes="closest", ll_closest_from=0.4, ll_pull_floor=0.0),
               variant(ll_modes="closest", ll_pull_floor=0.0), variant(ll_modes="all", ll_pull_floor=0.0),
               variant(ll_modes="closest", ll_closest_from=0.2, ll_closest_ramp=0.4, ll_pull_floor=0.0),
               variant(ll_modes="closest", ll_closest_from=0.2, ll_closest_ramp=0.4, ll_pull_floor=0.5),
               variant(ll_modes="closest", ll_pull_floor=0.5), TrajectoryModule.create(config)]
    assert [m.ll_pull() for m in modules] == [0.0, 0.0, 1.0, 0.0, 0.5, 0.5, 0.9]  # no trainer: the config's
    got: list[list[float]] = [[] for _ in modules]
    for epoch in range(10):
        for m, seen in zip(modules, got, strict=True):
            m._trainer = cast(Any, SimpleNamespace(max_epochs=10, current_epoch=epoch))
            seen.append(m.ll_pull())
    assert got[:3] == [[1.0] * 4 + [0.0] * 6, [0.0] * 10, [1.0] * 10]
    assert got[3] == pytest.approx([1.0, 1.0, 1.0, 0.75, 0.5, 0.25, 0.0, 0.0, 0.0, 0.0], abs=1e-12)
    assert got[4] == pytest.approx([1.0, 1.0, 1.0, 0.875, 0.75, 0.625, 0.5, 0.5, 0.5, 0.5], abs=1e-12)
    assert got[5] == [0.5] * 10 and got[6] == [0.9] * 10


def test_grad_clip_cuts_the_norm_the_optimizer_sees(fixture_dataset: Path, shared_cache: Path, tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """--grad-clip C: inside every Adam step the gradients' total norm is at most C (measured there, after
    Lightning's clipping, by summing squares in float64), while train/grad_norm logs the norm before the cut."""
    import csv
    import math

    seen: list[float] = []
    step = torch.optim.Adam.step

    def spying_step(self: torch.optim.Adam, closure: Any = None) -> Any:
        loss = closure() if closure is not None else None
        grads = [p.grad for group in self.param_groups for p in group["params"] if p.grad is not None]
        seen.append(math.sqrt(sum(float(g.double().pow(2).sum()) for g in grads)))
        step(self)
        return loss

    monkeypatch.setattr(torch.optim.Adam, "step", spying_step)
    config = TrainConfig(epochs=1, batch_size=16, accelerator="cpu", devices="1", limit_train_batches=2,
                         limit_val_batches=1)
    train(fixture_dataset, tmp_path / "run", recipe_model("default"), OptimConfig(grad_clip=0.5), config,
          cache_dir=shared_cache)
    with open(tmp_path / "run" / "logs" / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    before = [float(r["train/grad_norm_epoch"]) for r in rows if r.get("train/grad_norm_epoch")]
    # torch takes the norm it cuts by in float32 over 11.5 M parameters: within 1e-3 of the float64 sum here
    assert len(seen) == 2 and all(n <= 0.5 * (1 + 1e-3) for n in seen)
    assert len(before) == 1 and before[0] > 2.0  # the cut did something: the raw norm is far above it
