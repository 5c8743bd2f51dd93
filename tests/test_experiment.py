"""``tridentnet experiment paper``: the study's runs from the committed experiment files, reused or resumed run by
run, never retrained, and its tables with the reference rows and the paper's numbers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tridentnet.cli import main


def test_the_committed_experiment_files_resolve_to_train_configs(tmp_path: Path) -> None:
    """Every model of every table resolves through the train command itself: the recipe's defaults, then the
    file's keys (the raster model's, the variants), then the study's seed and paths."""
    from tridentnet.cli import experiment

    for name in experiment.PAPER_FILES:
        spec = experiment._spec(name)
        assert spec["data"] in experiment._spec("data") and set(spec["paper"]) >= {"TridentNetV2-STPF"}
        for label, model in spec["models"].items():
            values = experiment._train_values(spec, model, 2, tmp_path / "d", tmp_path / label, tmp_path / "c", {})
            assert (values["model"], values["variant"]) == (model["model"], model.get("variant", "stpf"))
            assert values["recipe"] == "default" and values["trainer"]["seed"] == 2
            assert (values["trainer"]["epochs"], values["trainer"]["steps"]) == (None, 4900)  # the recipe's length
            assert values["loss"]["ll_pull_floor"] == 0.9 and values["selection"] == "drivable"


def test_the_study_runs_once_and_is_reused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    from tridentnet.cli import experiment
    from tridentnet.osm.town import TownConfig, write_town

    spec = experiment._spec

    def small(name: str) -> dict:  # --quick, smaller still: a test of the pipeline, not of the numbers
        out = spec(name)
        if name == "data":
            out["quick"] = {"data": {"samples": 150, "train_samples": None, "warps": 0},
                            "train": {"trainer": {"epochs": 1, "limit_train_batches": 1, "limit_val_batches": 1,
                                                  "batch_size": 8}}}
        return out

    monkeypatch.setattr(experiment, "_spec", small)
    town = tmp_path / "town.osm"
    write_town(town, TownConfig(blocks_x=4, blocks_y=4, seed=1))
    args = ["experiment", "paper", "--out", str(tmp_path / "study"), "--quick", "--seeds", "1",
            "--only", "table2-intersection", "--map", str(town)]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "[2/2 done] table2-intersection stpf seed 0: trained" in err
    table = (tmp_path / "study" / "paper.md").read_text()
    for row in ("| TridentNet (raster) | 1 |", "| TridentNetV2-STPF | 1 |", "| *paper* | | *1.511*",
                "| ground truth | 1 | 0.000", "| follow the plan | 1 |", "selection `prior`", "selection `drivable`",
                "# table2-intersection.yaml", "### Table 3", "| TridentNetV2-STPF | 11,482,193 |",
                "| TridentNet (raster) | 16,771,837 |", "31.5 % fewer parameters (the paper: 31 %)"):
        assert row in table
    table3 = json.loads((tmp_path / "study" / "paper.json").read_text())["table3"]
    assert table3["TridentNetV2-STPF"]["batch1_ms"] > 0 and "threads" in table3["device"]
    runs = tmp_path / "study" / "runs" / "intersection-quick"
    stamp = json.loads((runs / "stpf-seed0.json").read_text())
    assert stamp["train"]["variant"] == "stpf" and len(stamp["data_sha256"]) == 64
    assert main(args) == 0  # again: every run reused, nothing trained
    assert capsys.readouterr().err.count(": reused") == 2
    stamp["train"]["trainer"]["seed"] = 7  # a run folder made by another config is never trained over
    (runs / "stpf-seed0.json").write_text(json.dumps(stamp))
    assert main(args) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("tridentnet: error")]
    assert len(errors) == 1 and "Traceback" not in err  # the progress lines, then the one error
    assert "made by another config or data" in errors[0] and "nothing removed" in errors[0]
    assert (runs / "stpf-seed0" / "eval-prior.json").is_file()
