"""The error catalogue (docs/errors.md): every user error ends in one line on stderr, exit status 2, no
traceback, and nothing half-written. One row of the catalogue per case."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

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
        ("train --lr -1", ["train", "--data", str(data), "--lr", "-1", "--out", str(tmp / "r")],
         "--optim.lr: expected a value > 0"),
        ("train --num-workers -1", ["train", "--data", str(data), "--num-workers", "-1", "--out", str(tmp / "r")],
         "--trainer.num_workers: expected a value >= 0 and <= 256"),
        ("train --precision bogus", ["train", "--data", str(data), "--precision", "bogus", "--out", str(tmp / "r")],
         "--trainer.precision: expected one of 64-true, 32-true"),
        ("train --strategy bogus", ["train", "--data", str(data), "--strategy", "bogus", "--accelerator", "cpu",
                                    "--out", str(tmp / "r")], "trainer"),
        ("train --limit-train-batches 0", ["train", "--data", str(data), "--limit-train-batches", "0",
                                           "--out", str(tmp / "r")], "batch count"),
        ("generate --workers -1", ["generate", "--out", str(tmp / "g"), "--workers", "-1"],
         "expected a whole number in 0..256"),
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


def in_process(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    """``tridentnet ARGS`` in this process (a second of torch imports saved per case): exit code and stderr."""
    from tridentnet.cli import main

    capsys.readouterr()
    try:
        code = main(list(args))
    except SystemExit as stop:  # argparse's own exit
        code = int(stop.code or 0)
    return code, capsys.readouterr().err


def test_every_catalogue_row_is_one_clear_line(tmp_path: Path, fixture_dataset: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    for i, (name, args, expected) in enumerate(_cases(tmp_path, fixture_dataset)):
        if i == 0:  # the first in a process of its own: what a user's shell sees, tracebacks included
            result = run_cli(*args)
            code, err = result.returncode, result.stderr
        else:
            code, err = in_process(capsys, *args)
        lines = err.strip().splitlines()
        assert code == 2, (name, err)
        assert len(lines) == 1 and "Traceback" not in err, (name, err)
        assert expected in lines[0], (name, lines[0])
    assert not (tmp_path / "r").exists() and not (tmp_path / "g").exists()  # no work started, nothing written
    assert (tmp_path / "town.osm").read_text() == "<osm/>"  # not overwritten


@pytest.mark.parametrize("text, value", [("1", 1), ("2", 2), ("0.5", 0.5), ("1.0", 1.0)])
def test_limit_batches_reads_counts_and_fractions(text: str, value: float, monkeypatch: pytest.MonkeyPatch,
                                                  tmp_path: Path) -> None:
    import tridentnet.training.train as training
    from tridentnet.cli import main

    seen = []

    def train(*args: Any, **kwargs: Any) -> dict[str, Any]:
        seen.append(args[4])
        return {"best_checkpoint": "", "epochs": 0, "steps": 0}

    monkeypatch.setattr(training, "train", train)
    assert main(["train", "--data", str(tmp_path), "--limit-train-batches", text]) == 0
    got = seen[0].limit_train_batches
    assert got == value and type(got) is type(value)  # "1" is one batch, "1.0" the whole epoch


def test_more_bad_inputs_are_one_line(tmp_path, capsys, fixture_dataset) -> None:  # type: ignore[no-untyped-def]
    """Coordinates that are no coordinates, a town too large to build, a cache folder that is a file."""
    from tridentnet.cli import main

    for args in (["route", "--map", "helsinki", "--from", "nan,24.94", "--to", "60.17,24.95"],
                 ["route", "--map", "helsinki", "--from", "91,0", "--to", "60.17,24.95"],
                 ["route", "--map", "helsinki", "--from", "abc", "--to", "60.17,24.95"],
                 ["town", "--out", str(tmp_path / "t.osm"), "--blocks", "100000"]):
        try:
            code = main(args)
        except SystemExit as exit_:  # argparse's own errors
            code = int(exit_.code or 0)
        assert code == 2, args
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
    (tmp_path / "file").write_text("")
    assert main(["show", str(fixture_dataset), "--split", "test", "--out", str(tmp_path / "s.png"),
                 "--cache-dir", str(tmp_path / "file")]) == 2
    assert "the cache folder is a file" in capsys.readouterr().err


def test_absurd_lane_counts_are_clamped(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tridentnet.osm.ingest import MAX_LANES, read_map

    nodes = '<node id="1" lat="60.17" lon="24.94"/><node id="2" lat="60.171" lon="24.94"/>'
    for value, lanes in (("1e9", MAX_LANES), ("inf", MAX_LANES), ("nan", 2), ("-3", 1), ("3", 3)):
        path = tmp_path / f"lanes-{value}.osm"
        path.write_text(f'<osm version="0.6">{nodes}<way id="5"><nd ref="1"/><nd ref="2"/>'
                        f'<tag k="highway" v="residential"/><tag k="lanes" v="{value}"/></way></osm>')
        assert read_map(path).ways[0].lanes == lanes, value


def test_a_model_file_whose_weights_do_not_match_its_config(tmp_path, capsys, model_file) -> None:  # type: ignore[no-untyped-def]
    import json

    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    from tridentnet.cli import main

    with safe_open(str(model_file), framework="pt") as f:
        meta = f.metadata()
    tensors = load_file(str(model_file))
    del tensors["cvae.prior.weight"]
    short = tmp_path / "short.safetensors"
    save_file(tensors, str(short), metadata=meta)
    other = tmp_path / "other.safetensors"
    config = json.loads(meta["tridentnet_config"])
    config["cvae"]["modes"] = 6
    save_file(load_file(str(model_file)), str(other), metadata={**meta, "tridentnet_config": json.dumps(config)})
    for path in (short, other):
        assert main(["export", str(path), "--out", str(tmp_path / "m.onnx")]) == 2
        err = capsys.readouterr().err
        assert "do not match the model its config describes" in err and err.count("\n") == 1, err


def _one_road(lat2: str = "60.171", extra: str = "") -> str:
    return (f'<osm version="0.6"><node id="1" lat="60.17" lon="24.94"/><node id="2" lat="{lat2}" lon="24.94"/>'
            f'{extra}<way id="5"><nd ref="1"/><nd ref="2"/><tag k="highway" v="residential"/></way></osm>')


def test_bad_maps_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Out-of-range coordinates, a node id given twice, a corrupt .bz2; and a map with one road gives a generate
    error, not a traceback, and leaves no output folder."""
    import bz2

    from tridentnet.cli import main

    cases = {"range.osm": (_one_road(lat2="100.5"), "outside lat -90..90"),
             "dup.osm": (_one_road(extra='<node id="2" lat="60.172" lon="24.941"/>'), "node id 2 appears 2 times"),
             "cut.osm.bz2": (bz2.compress(_one_road().encode())[:40], "not a readable OSM file")}
    for name, (content, expected) in cases.items():
        path = tmp_path / name
        path.write_bytes(content if isinstance(content, bytes) else str(content).encode())
        assert main(["map", "info", str(path)]) == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expected in err and name in err, err
    (tmp_path / "one.osm").write_text(_one_road())
    assert main(["map", "info", str(tmp_path / "one.osm")]) == 0  # a single road is a map...
    capsys.readouterr()
    assert main(["generate", "--map", str(tmp_path / "one.osm"), "--out", str(tmp_path / "g"), "--samples", "40",
                 "--workers", "1"]) == 2  # ...but no drives fit in it
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no drivable routes" in err, err
    assert not (tmp_path / "g").exists()


def test_a_split_of_one_frame_segments_says_why_it_has_no_samples(tmp_path, capsys, fixture_dataset) -> None:  # type: ignore[no-untyped-def]
    import shutil

    from tridentnet.cli import main

    source = sorted((fixture_dataset / "train").iterdir())[0]
    segment = tmp_path / "data" / "test" / source.name
    for folder in ("graphs", "semantic", "routed"):
        (segment / folder).mkdir(parents=True)
        first = min((source / folder).iterdir(), key=lambda p: int(p.stem))
        shutil.copy(first, segment / folder / first.name)
    assert main(["show", str(tmp_path / "data"), "--out", str(tmp_path / "s.png"),
                 "--cache-dir", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no samples with a full horizon (1 segment(s); 1 frame(s) too near" in err, err
    assert not (tmp_path / "s.png").exists()
    (tmp_path / "empty" / "test").mkdir(parents=True)  # a split folder with no segments
    assert main(["show", str(tmp_path / "empty"), "--out", str(tmp_path / "s.png"),
                 "--cache-dir", str(tmp_path / "cache")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no dataset found" in err, err


def test_library_errors_name_options_in_the_callers_terms(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A library function names the argument to change as its Python caller passes it; the command line prints
    the same message with the option as the command line spells it (errors.Option)."""
    from tridentnet.cli import main
    from tridentnet.errors import TridentError
    from tridentnet.files import write_text
    from tridentnet.training.train import check_run_folder

    target = tmp_path / "out.txt"
    target.write_text("kept")
    with pytest.raises(TridentError) as caught:
        write_text(target, "new")
    assert str(caught.value) == f"{target}: exists; pass force=True to replace it (nothing was overwritten)"
    assert caught.value.command_line() == f"{target}: exists; pass --force to replace it (nothing was overwritten)"
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.ckpt").write_bytes(b"x")
    with pytest.raises(TridentError) as caught:
        check_run_folder(run, None)
    last = run / "checkpoints" / "last.ckpt"
    assert str(caught.value).endswith(f"holds a previous run; choose a new out, or continue it with resume={last}")
    assert caught.value.command_line().endswith(f"choose a new --out, or continue it with --resume {last}")
    town = tmp_path / "town.osm"
    town.write_text("kept")
    assert main(["town", "--out", str(town)]) == 2
    assert f"{town}: exists; pass --force to replace it (nothing was overwritten)" in capsys.readouterr().err
    assert town.read_text() == "kept"
    # a message made of parts survives a trip between processes (the study's workers raise them)
    import pickle

    again = pickle.loads(pickle.dumps(caught.value))
    assert str(again) == str(caught.value)


def test_no_library_message_names_a_command_line_flag() -> None:
    """Outside cli/, the text of a raised TridentError never spells a flag (``--name``): options are
    ``errors.Option`` parts. A scan of the source's syntax trees, so a new message cannot slip one in."""
    import ast
    import re

    import tridentnet

    root = Path(tridentnet.__file__).parent
    flag = re.compile(r"(^|[\s(])--[a-z]")
    found = []
    for path in sorted(root.rglob("*.py")):
        if path.relative_to(root).parts[0] == "cli":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "TridentError":
                for const in ast.walk(node):
                    if isinstance(const, ast.Constant) and isinstance(const.value, str) and flag.search(const.value):
                        found.append(f"{path.relative_to(root)}:{const.lineno}: {const.value!r}")
    assert not found, "\n".join(found)
