"""The error catalogue (docs/errors.md): every user error ends in one line on stderr, exit status 2, no
traceback, and nothing half-written. One row of the catalogue per case."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tridentnet.cli", *args], capture_output=True, text=True,
                          timeout=300)


def _cases(tmp: Path, data: Path) -> list[tuple[str, list[str], str]]:
    afile = tmp / "a-file"
    afile.write_text("x")
    town = tmp / "town.osm"
    town.write_text("<osm/>")
    return [
        ("train --lr -1", ["train", "--data", str(data), "--lr", "-1", "--out", str(tmp / "r")], "positive number"),
        ("train --num-workers -1", ["train", "--data", str(data), "--num-workers", "-1", "--out", str(tmp / "r")],
         "0 or more"),
        ("train --precision bogus", ["train", "--data", str(data), "--precision", "bogus", "--out", str(tmp / "r")],
         "invalid choice"),
        ("train --strategy bogus", ["train", "--data", str(data), "--strategy", "bogus", "--accelerator", "cpu",
                                    "--out", str(tmp / "r")], "trainer"),
        ("train --limit-train-batches 0", ["train", "--data", str(data), "--limit-train-batches", "0",
                                           "--out", str(tmp / "r")], "batch count"),
        ("generate --workers -1", ["generate", "--out", str(tmp / "g"), "--workers", "-1"], "0 or more"),
        ("generate --out FILE", ["generate", "--out", str(afile)], "is a file"),
        ("dataset fixture --out FILE", ["dataset", "fixture", "--out", str(afile)], "is a file"),
        ("town --out MISSING/DIR", ["town", "--out", str(tmp / "missing" / "t.osm")], "no such folder"),
        ("town --out EXISTING", ["town", "--out", str(town)], "exists"),
        ("evaluate --json DIR", ["evaluate", "--checkpoint", str(afile), "--data", str(data), "--json", str(tmp)],
         "is a folder"),
    ] + ([] if torch.cuda.is_available() else [
        ("evaluate --device cuda", ["evaluate", "--checkpoint", str(afile), "--data", str(data), "--device", "cuda"],
         "no CUDA"),
    ])


def test_every_catalogue_row_is_one_clear_line(tmp_path: Path, fixture_dataset: Path) -> None:
    for name, args, expected in _cases(tmp_path, fixture_dataset):
        result = run_cli(*args)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2, (name, result.stderr)
        assert len(lines) == 1 and "Traceback" not in result.stderr, (name, result.stderr)
        assert expected in lines[0], (name, lines[0])
    assert not (tmp_path / "r").exists() and not (tmp_path / "g").exists()  # no work started, nothing written
    assert (tmp_path / "town.osm").read_text() == "<osm/>"  # not overwritten


@pytest.mark.parametrize("text, value", [("1", 1), ("2", 2), ("0.5", 0.5), ("1.0", 1.0)])
def test_limit_batches_reads_counts_and_fractions(text: str, value: float) -> None:
    from tridentnet.cli import _batches

    got = _batches(text)
    assert got == value and type(got) is type(value)  # "1" is one batch, "1.0" the whole epoch
