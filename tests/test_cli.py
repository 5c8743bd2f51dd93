"""The command line end to end: params, dataset info, train, evaluate, and the errors a user can cause."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from tridentnet.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tridentnet.cli", *args], capture_output=True, text=True,
                          timeout=600)


def test_params_json(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["params", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"tridentnet_v2": 11482193, "tridentnet": 16771837}


def test_dataset_info_json(fixture_dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dataset", "info", str(fixture_dataset), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    for split in ("train", "test"):
        assert {"segments", "samples", "skipped"} <= set(info["splits"][split])


@pytest.fixture(scope="module")
def trained(fixture_dataset: Path, shared_cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    code = main(["train", "--data", str(fixture_dataset), "--out", str(out), "--epochs", "2", "--batch-size", "16",
                 "--checkpoint-every", "1", "--accelerator", "cpu", "--devices", "1", "--limit-train-batches", "3",
                 "--cache-dir", str(shared_cache), "--seed", "3"])
    assert code == 0
    return out


def test_train_writes_checkpoints_logs_and_weights(trained: Path) -> None:
    ckpts = {p.name for p in (trained / "checkpoints").iterdir()}
    assert {"best.ckpt", "last.ckpt", "epoch000.ckpt", "epoch001.ckpt"} <= ckpts
    metrics_csv = (trained / "logs" / "metrics.csv").read_text()
    assert "train/loss_epoch" in metrics_csv and "val/ade_full" in metrics_csv
    assert (trained / "model.safetensors").stat().st_size > 40e6
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["model"] == "TridentNetV2-STPF" and "val/ade_full" in summary["val"]
    # model.safetensors holds what best.ckpt holds (the epoch evaluate reports), not the last epoch's weights
    from safetensors.torch import load_file

    from tridentnet.training.module import read_checkpoint

    weights = load_file(trained / "model.safetensors")
    best = read_checkpoint(trained / "checkpoints" / "best.ckpt")["state_dict"]
    assert all(torch.equal(weights[k], best[f"net.{k}"]) for k in weights)


def test_load_best_puts_the_best_checkpoint_into_the_network(trained: Path) -> None:
    """Independent of which epoch was best in the run above: the first epoch's checkpoint, loaded into the
    last epoch's network, gives the first epoch's weights back (and the two epochs differ)."""
    from tridentnet.training.module import read_checkpoint
    from tridentnet.training.train import load_best

    first = read_checkpoint(trained / "checkpoints" / "epoch000.ckpt")["state_dict"]
    last = read_checkpoint(trained / "checkpoints" / "epoch001.ckpt")["state_dict"]
    net = build_model_of(trained / "checkpoints" / "epoch001.ckpt")
    assert any(not torch.equal(first[k], last[k]) for k in first if k.startswith("net."))
    load_best(net, trained / "checkpoints" / "epoch000.ckpt")
    assert all(torch.equal(v, first[f"net.{k}"]) for k, v in net.state_dict().items())


def build_model_of(checkpoint: Path) -> torch.nn.Module:
    from tridentnet.training.module import load_checkpoint

    return load_checkpoint(checkpoint).net


def test_resume_continues_from_a_checkpoint(trained: Path, fixture_dataset: Path, shared_cache: Path,
                                             tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["train", "--data", str(fixture_dataset), "--out", str(tmp_path), "--epochs", "3",
                 "--accelerator", "cpu", "--devices", "1", "--limit-train-batches", "2", "--cache-dir",
                 str(shared_cache), "--resume", str(trained / "checkpoints" / "last.ckpt")])
    assert code == 0
    last = torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)
    assert last["global_step"] == 2 * 3 + 2  # two resumed epochs of 3 steps, then one of 2
    progress = [line for line in capsys.readouterr().err.splitlines() if line.startswith("epoch ")]
    assert progress[-1].startswith("epoch 3/3, step 8/8, loss ") and progress[-1].endswith("about 0 s left")


def test_train_refuses_to_overwrite_a_run(trained: Path, fixture_dataset: Path) -> None:
    before = sorted(p.name for p in (trained / "checkpoints").iterdir())
    result = run_cli("train", "--data", str(fixture_dataset), "--out", str(trained), "--epochs", "1")
    assert result.returncode == 2 and "holds a previous run" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in (trained / "checkpoints").iterdir()) == before
    assert "train/loss_epoch" in (trained / "logs" / "metrics.csv").read_text()


def test_resume_refuses_another_models_checkpoint(trained: Path, fixture_dataset: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    def refused(*args: str) -> str:  # in this process: a second of imports saved per case
        capsys.readouterr()
        assert main(["train", "--data", str(fixture_dataset), "--out", str(tmp_path / "r"), *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1
        return err[0]

    assert "holds a TridentNetV2-STPF model" in refused("--model", "tridentnet", "--resume",
                                                        str(trained / "checkpoints" / "last.ckpt"))
    assert "weights only" in refused("--resume", str(trained / "checkpoints" / "best.ckpt"))
    err = refused("--recipe", "reference", "--resume", str(trained / "checkpoints" / "last.ckpt"))
    assert "differs from the run it resumes" in err and "model.cvae.bounds 'soft' -> 'hard'" in err
    assert not (tmp_path / "r").exists()


def test_evaluate_prints_table_and_writes_json(trained: Path, fixture_dataset: Path, shared_cache: Path,
                                               tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "eval.json"
    assert main(["evaluate", "--checkpoint", str(trained / "checkpoints" / "best.ckpt"), "--data",
                 str(fixture_dataset), "--json", str(out), "--cache-dir", str(shared_cache)]) == 0
    printed = capsys.readouterr().out
    for column in ("ADE_FULL", "ADE_HALF", "FDE", "MDE", "DAC_FULL", "DAC_HALF", "MIN_ADE_12", "NLL"):
        assert column in printed
    assert main(["evaluate", "--checkpoint", str(trained / "model.safetensors"), "--data", str(fixture_dataset),
                 "--cache-dir", str(shared_cache), "--json", str(tmp_path / "same.json")]) == 0
    report = json.loads(out.read_text())
    results = report["results"]
    # the default recipe drives its most likely drivable mode: the prior's arg-max is reported beside it
    assert set(results) == {"TridentNetV2-STPF", "prior arg-max", "follow the plan", "constant velocity",
                            "ground truth"}
    assert report["selection"] == "drivable"
    truth = results["ground truth"]
    assert truth["ade_full"] == 0.0 and truth["fde"] == 0.0 and 0.9 <= truth["dac_full"] <= 1.0
    assert report["recipe"] == "default" and report["drives"] >= 1
    modes = report["modes"]
    assert 0.0 <= modes["entropy_min"] <= modes["entropy_mean"] <= modes["entropy_max"] <= modes["entropy_uniform"]
    assert sum(modes["argmax_counts"]) == report["samples"] and modes["argmax_distinct"] >= 1
    lo, hi = results["TridentNetV2-STPF"]["ci95"]["ade_full"]
    assert lo <= results["TridentNetV2-STPF"]["ade_full"] <= hi
    assert sum(row["samples"] for row in report["by_maneuver"]["ground truth"].values()) == report["samples"]
    for column in ("WRONG_SIDE", "by maneuver", "prior entropy"):
        assert column in printed
    model = results["TridentNetV2-STPF"]
    assert 0.0 <= model["dac_full"] <= model["dac_half"] <= 1.0
    assert model["min_ade_12"] <= model["min_ade_1"] + 1e-9 and model["ade_half"] >= 0
    assert report["samples"] > 0
    last_epoch = json.loads((tmp_path / "same.json").read_text())["results"]["TridentNetV2-STPF"]
    assert set(last_epoch) == set(model)  # the exported weights evaluate like a checkpoint
    # sample by sample the drivable pick is compliant wherever the arg-max is; --selection prior is that row
    assert model["dac_full"] >= results["prior arg-max"]["dac_full"]
    assert main(["evaluate", "--checkpoint", str(trained / "checkpoints" / "best.ckpt"), "--data", str(fixture_dataset),
                 "--cache-dir", str(shared_cache), "--selection", "prior", "--json", str(tmp_path / "prior.json")]) == 0
    prior = json.loads((tmp_path / "prior.json").read_text())
    assert prior["selection"] == "prior" and "prior arg-max" not in prior["results"]
    for key in ("ade_full", "fde", "dac_full"):
        assert prior["results"]["TridentNetV2-STPF"][key] == pytest.approx(results["prior arg-max"][key])
    # two runs aggregate to their mean and sample standard deviation (a hand-made second report)
    other = json.loads(out.read_text())
    other["results"]["TridentNetV2-STPF"]["ade_full"] = model["ade_full"] + 2.0
    (tmp_path / "other.json").write_text(json.dumps(other))
    capsys.readouterr()
    assert main(["aggregate", str(out), str(tmp_path / "other.json"), "--json", str(tmp_path / "agg.json")]) == 0
    agg = json.loads((tmp_path / "agg.json").read_text())["aggregate"]["TridentNetV2-STPF"]["ade_full"]
    assert agg["mean"] == pytest.approx(model["ade_full"] + 1.0) and agg["std"] == pytest.approx(2 ** 0.5)
    assert "± " in capsys.readouterr().out
    assert main(["aggregate", str(tmp_path / "nope.json")]) == 2


def test_evaluate_scores_several_checkpoints_one_report_each(trained: Path, fixture_dataset: Path,
                                                             shared_cache: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    ckpts = [str(trained / "checkpoints" / f"epoch00{i}.ckpt") for i in (0, 1)]
    common = ["--data", str(fixture_dataset), "--cache-dir", str(shared_cache)]
    single = tmp_path / "single.json"
    assert main(["evaluate", "--checkpoint", ckpts[1], *common, "--json", str(single)]) == 0
    folder = tmp_path / "reports"
    capsys.readouterr()
    assert main(["evaluate", "--checkpoint", *ckpts, *common, "--json-dir", str(folder)]) == 0
    printed = capsys.readouterr().out
    names = [f"{trained.name}-epoch000.json", f"{trained.name}-epoch001.json"]
    assert sorted(p.name for p in folder.iterdir()) == names
    alone = json.loads(single.read_text())["results"]
    batch = json.loads((folder / names[1]).read_text())
    assert batch["checkpoint"] == ckpts[1]
    assert batch["results"]["TridentNetV2-STPF"]["ade_full"] == pytest.approx(alone["TridentNetV2-STPF"]["ade_full"])
    rows = {line.split()[0]: line.split()[1:] for line in printed.splitlines() if line.strip()}
    for name in names:
        model = json.loads((folder / name).read_text())["results"]["TridentNetV2-STPF"]
        row = rows[name.removesuffix(".json")]  # ADE_FULL, FDE, DAC_FULL, MIN_ADE_12, NLL, ratio, spread, entropy
        assert float(row[0]) == pytest.approx(model["ade_full"], abs=1e-4)
        assert float(row[5]) == pytest.approx(model["min_ade_12"] / model["ade_full"], abs=1e-4)
    assert float(rows["ground"][2]) == 0.0  # "ground truth": ADE_FULL, FDE 0
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    for args, message in (([*ckpts, "--json", str(tmp_path / "x.json")], "one checkpoint only"),
                          ([*ckpts, "--json-dir", str(folder)], "exists"),
                          ([ckpts[0], ckpts[0], "--json-dir", str(tmp_path / "twice")], "two checkpoints"),
                          ([ckpts[0], str(tmp_path / "nope.ckpt"), "--json-dir", str(tmp_path / "new")], "no such")):
        assert main(["evaluate", "--checkpoint", *args, *common]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert not (tmp_path / "new").exists() and not (tmp_path / "twice").exists() and not (tmp_path / "x.json").exists()


def test_raster_baseline_trains_and_evaluates(fixture_dataset: Path, shared_cache: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--data", str(fixture_dataset), "--model", "tridentnet", "--out", str(tmp_path),
                 "--epochs", "1", "--accelerator", "cpu", "--devices", "1", "--limit-train-batches", "2",
                 "--limit-val-batches", "1", "--cache-dir", str(shared_cache), "--num-workers", "1"]) == 0
    assert main(["evaluate", "--checkpoint", str(tmp_path / "checkpoints" / "last.ckpt"), "--data",
                 str(fixture_dataset), "--cache-dir", str(shared_cache)]) == 0
    assert "TridentNet (raster)" in capsys.readouterr().out


def test_user_errors_are_one_line_without_traceback(tmp_path: Path, fixture_dataset: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    not_ckpt = tmp_path / "x.ckpt"
    not_ckpt.write_bytes(b"not a checkpoint")
    other = tmp_path / "other.ckpt"
    torch.save({"state_dict": {}, "hyper_parameters": {"lr": 1}}, other)
    cases = [
        ("train", "--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r")),
        ("dataset", "info", str(tmp_path)),
        ("evaluate", "--checkpoint", str(not_ckpt), "--data", str(fixture_dataset)),
        ("evaluate", "--checkpoint", str(other), "--data", str(fixture_dataset)),
        ("evaluate", "--checkpoint", str(tmp_path / "nope.ckpt"), "--data", str(fixture_dataset)),
        ("train", "--data", str(fixture_dataset), "--epochs", "0"),
        ("train", "--data", str(fixture_dataset), "--model", "gpt"),
    ]
    if not torch.cuda.is_available():
        cases.append(("train", "--data", str(fixture_dataset), "--accelerator", "gpu", "--out", str(tmp_path / "r")))
    for i, args in enumerate(cases):
        if i == 0:  # the first in a process of its own; the rest in this one (the same main, no torch import each)
            result = run_cli(*args)
            code, err = result.returncode, result.stderr
        else:
            capsys.readouterr()
            try:
                code = main(list(args))
            except SystemExit as stop:
                code = int(stop.code or 0)
            err = capsys.readouterr().err
        assert code == 2, (args, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in err, (args, err)
    assert not (tmp_path / "r").exists()  # nothing half-written for a bad dataset


# Lightning's CSV layout, written by hand: step rows leave the epoch columns empty; a resume in place repeats
# epoch 2 (killed mid-epoch, then trained again) in logs/resumed-1; the last value of an epoch is the one that counts
_BEFORE_RESUME = """epoch,step,train/loss_epoch,train/loss_step,val/ade_full
0,9,,40.0,
0,19,,30.0,
0,19,,,3.0
0,19,25.0,,
1,39,,12.0,
1,39,,,2.0
1,39,11.0,,
2,49,,9.0,
"""
_AFTER_RESUME = """epoch,step,train/loss_epoch,train/loss_step,val/ade_full
2,59,,8.0,
2,59,,,1.5
2,59,8.5,,
3,79,,7.0,
3,79,,,1.6
3,79,7.5,,
"""


def test_train_trains_the_recipes_length_unless_told(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    import tridentnet.training.train as training

    seen: list[tuple[int | None, int | None]] = []

    def record(data: Path, out: Path, model: object, optim: object, config: training.TrainConfig,
               **kwargs: object) -> dict[str, object]:
        seen.append((config.epochs, config.steps))
        return {"best_checkpoint": "", "epochs": 0, "steps": 0}

    monkeypatch.setattr(training, "train", record)
    for extra in ([], ["--recipe", "reference"], ["--epochs", "3"], ["--recipe", "reference", "--epochs", "3"],
                  ["--steps", "700"], ["--recipe", "reference", "--steps", "700"]):
        assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "run"), *extra]) == 0
    # default: 4,900 annealed steps, in whole epochs; reference: the authors' 35 epochs
    assert seen == [(None, 4900), (35, None), (3, None), (3, None), (None, 700), (None, 700)]
    result = run_cli("train", "--data", str(tmp_path), "--epochs", "3", "--steps", "700")
    assert result.returncode != 0 and len(result.stderr.strip().splitlines()) == 1 and "--steps" in result.stderr


def test_train_ll_modes_reaches_the_loss_and_the_recipe_name(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    import tridentnet.training.train as training

    seen: list[Any] = []  # the ModelConfig each run was given

    def record(data: Path, out: Path, model: object, optim: object, config: training.TrainConfig,
               **kwargs: object) -> dict[str, object]:
        seen.append(model)
        return {"best_checkpoint": "", "epochs": 0, "steps": 0}

    monkeypatch.setattr(training, "train", record)
    run = ["train", "--data", str(tmp_path), "--out", str(tmp_path / "run")]
    assert main([*run, "--loss.ll_modes", "closest"]) == 0
    assert main(run) == 0
    assert main([*run, "--loss.ll_closest_from", "0.4"]) == 0
    assert main([*run, "--loss.ll-closest-from", "0.3", "--loss.ll_closest_ramp", "0.4"]) == 0
    assert main([*run, "--loss.ll_pull_floor", "0.5"]) == 0
    assert main([*run, "--loss.ll_modes", "all", "--loss.ll_pull_floor", "0"]) == 0
    assert main([*run, "--recipe", "reference"]) == 0
    switched, plain, later, fading, weaker, paper, reference = seen
    # the default recipe trains the closest mode already: naming it changes nothing, and the name says nothing
    assert switched.loss.ll_modes == "closest" and switched.recipe == "default"
    # the default recipe: the closest mode, the others keeping 0.9 of the pull from the first step; the paper's
    # likelihood (every mode, the whole pull) with ll_modes all, and in the reference recipe
    assert (plain.loss.ll_modes, plain.loss.ll_closest_from, plain.loss.ll_pull_floor) == ("closest", 0, 0.9)
    assert plain.recipe == "default" and paper.loss.ll_modes == "all"
    assert paper.recipe == "default+loss.ll_modes=all+loss.ll_pull_floor=0.0"
    assert reference.loss.ll_modes == "all" and reference.recipe == "reference"
    assert later.loss.ll_modes == "closest" and later.loss.ll_closest_from == 0.4
    assert later.recipe == "default+loss.ll_closest_from=0.4"
    assert fading.loss.ll_modes == "closest"
    assert (fading.loss.ll_closest_from, fading.loss.ll_closest_ramp) == (0.3, 0.4)
    assert fading.recipe == "default+loss.ll_closest_from=0.3+loss.ll_closest_ramp=0.4"
    assert later.loss.ll_closest_ramp == 0
    assert (weaker.loss.ll_modes, weaker.loss.ll_closest_from, weaker.loss.ll_pull_floor) == ("closest", 0, 0.5)
    assert weaker.recipe == "default+loss.ll_pull_floor=0.5" and fading.loss.ll_pull_floor == 0.9
    for cut in ("--loss.ll_closest_from", "--loss.ll_closest_ramp", "--loss.ll_pull_floor"):
        capsys.readouterr()
        assert main(["train", "--data", str(tmp_path), "--recipe", "reference", cut, "0.4"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and cut.lstrip("-") in err[0] and "need loss.ll_modes closest" in err[0]
    assert len(seen) == 7  # refused before training


def test_curves_reads_a_resumed_run_and_plots_it(tmp_path: Path, trained: Path) -> None:
    from PIL import Image

    run = tmp_path / "handmade"
    (run / "logs" / "resumed-1").mkdir(parents=True)
    (run / "logs" / "metrics.csv").write_text(_BEFORE_RESUME)
    (run / "logs" / "resumed-1" / "metrics.csv").write_text(_AFTER_RESUME)
    out = tmp_path / "curves.png"
    result = run_cli("curves", str(run), str(trained), "--window", "1", "--out", str(out),
                     "--metrics", "val/ade_full,train/loss_epoch,val/not_logged")
    assert result.returncode == 0, result.stderr
    row = next(line.split() for line in result.stdout.splitlines() if line.startswith("handmade"))
    # four epochs; best 1.5 at epoch 2; last 1.6; the last epoch gained nothing over the best before it
    assert row[1:] == ["4", "1.5000", "2", "1.6000", "0.0000"]
    last = json.loads((trained / "summary.json").read_text())["val"]["val/ade_full"]  # training's own record
    row = next(line.split() for line in result.stdout.splitlines() if line.startswith(trained.name))
    assert row[1] == "2" and float(row[4]) == pytest.approx(last, abs=1e-4)
    assert "wrote" in result.stdout and "val/not_logged" not in result.stdout.splitlines()[-1]
    with Image.open(out) as image:
        assert image.format == "PNG" and image.width > 400
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary left


def test_curves_errors_are_one_line(tmp_path: Path) -> None:
    result = run_cli("curves", str(tmp_path / "nowhere"))
    assert result.returncode == 2 and "no training log" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "metrics.csv").write_bytes(b"\xff\xfe garbage")
    result = run_cli("curves", str(tmp_path), "--out", str(tmp_path / "c.png"))
    assert result.returncode == 2 and "not a Lightning metrics.csv" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "c.png").exists()
    (tmp_path / "logs" / "metrics.csv").write_text(_AFTER_RESUME)
    result = run_cli("curves", str(tmp_path), "--out", str(tmp_path / "c.xyz"))
    assert result.returncode == 2 and "Format 'xyz' is not supported" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs"]  # neither the plot nor its temporary


def test_show_draws_a_sample_with_predictions(trained: Path, fixture_dataset: Path, shared_cache: Path,
                                              tmp_path: Path) -> None:
    from PIL import Image

    out = tmp_path / "pics" / "sample.png"
    assert main(["show", str(fixture_dataset), "--index", "3", "--out", str(out), "--checkpoint",
                 str(trained / "checkpoints" / "last.ckpt"), "--cache-dir", str(shared_cache)]) == 0
    with Image.open(out) as image:
        assert image.size == (800, 800)
        pixels = np.asarray(image.convert("RGB")).reshape(-1, 3)
    assert ((pixels == [0, 255, 0]).all(1)).any()  # the ground truth is drawn
    assert main(["show", str(fixture_dataset), "--index", "99999", "--out", str(out), "--cache-dir",
                 str(shared_cache)]) == 2


def test_route_and_generate_from_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    small = Path(__file__).parent / "fixtures" / "small.osm"
    assert main(["route", "--map", str(small), "--from", "1", "--to", "4", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["nodes"] == [1, 7, 2, 4]
    assert main(["route", "--map", str(small), "--from", "1", "--to", "10"]) == 2
    assert "unreachable" in capsys.readouterr().err
    assert main(["generate", "--map", str(tmp_path / "none.osm"), "--out", str(tmp_path / "d")]) == 2
    assert not (tmp_path / "d").exists()
    town = tmp_path / "town.osm"
    assert main(["town", "--out", str(town), "--blocks", "3"]) == 0
    assert main(["generate", "--map", str(town), "--out", str(tmp_path / "d"), "--samples", "40",
                 "--workers", "1"]) == 0
    assert "train 27 samples" in capsys.readouterr().out


def test_an_option_of_several_values_keeps_every_one() -> None:
    """``--model a=x --model b=y`` and ``--model a=x b=y`` give both models (argparse's plain ``nargs="+"``
    keeps only the last flag's values: a closed-loop comparison silently lost all its models but one)."""
    from tridentnet.cli import resolve

    _, values = resolve(("drive-model",), ["--data", "d", "--out", "o", "--model", "a=1", "--model", "b=2", "c=3",
                                           "--open-loop", "a=e.json", "--open-loop", "b=f.json"])
    assert values["model"] == ["a=1", "b=2", "c=3"] and values["open_loop"] == ["a=e.json", "b=f.json"]
    _, values = resolve(("drive-model",), ["--data", "d", "--out", "o"])
    assert values["model"] is None
    _, values = resolve(("experiment", "robustness"), ["--data", "d", "--out", "o", "--model", "a=1", "b=2"])
    assert values["model"] == ["a=1", "b=2"]
