"""The second hardening round (docs/errors.md, "Files, model files, inputs, runs"): each kind of hostile input
ends in one line on stderr with a non-zero exit, writes nothing outside the command's own output, and hangs
on nothing. The expected messages are written out here, not rebuilt from the code under test."""

from __future__ import annotations

import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from tridentnet import TridentError
from tridentnet.cli import main


def one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


Capsys = pytest.CaptureFixture[str]


def fails(capsys: pytest.CaptureFixture[str], *args: str | Path) -> str:
    assert main([str(a) for a in args]) == 2
    return one_line(capsys)


def run_cli(*args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tridentnet.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


# ---- one safe way to write -------------------------------------------------------------------------------

def test_writes_never_follow_a_link_nor_replace_special_files(tmp_path: Path, capsys: Capsys) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    out = tmp_path / "town.osm"
    for planted in ("town.osm.tmp", ".town.osm.tmp", "town.osm.part"):  # the temporary names of old
        (tmp_path / planted).symlink_to(victim)
    assert main(["town", "--out", str(out), "--blocks", "2"]) == 0
    capsys.readouterr()
    assert victim.read_text() == "precious" and out.is_file() and not out.is_symlink()
    assert "<osm" in out.read_text()

    link = tmp_path / "link.osm"
    link.symlink_to(victim)  # the output name itself a link: refused, even with --force
    assert "is a symbolic link; refused" in fails(capsys, "town", "--out", link, "--force")
    assert victim.read_text() == "precious"
    assert "is not a regular file; refused" in fails(capsys, "town", "--out", "/dev/null", "--force")
    assert "is a folder" in fails(capsys, "town", "--out", tmp_path)
    # an existing output is replaced only with --force, for every command alike
    assert "exists; pass --force to replace it (nothing was overwritten)" in fails(capsys, "town", "--out", out)
    out.write_text("old")
    assert main(["town", "--out", str(out), "--blocks", "2", "--force"]) == 0
    assert "<osm" in out.read_text()
    leftovers = [p.name for p in tmp_path.iterdir() if ".part" in p.name]
    assert leftovers == ["town.osm.part"], leftovers  # only the planted link; no temporary of ours is left


def test_write_atomic_leaves_nothing_when_the_writer_fails(tmp_path: Path) -> None:
    from tridentnet.files import write_atomic

    def broken(tmp: Path) -> None:
        tmp.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError):
        write_atomic(tmp_path / "out.json", broken)
    assert list(tmp_path.iterdir()) == []


# An ONNX model whose weights would pass 1.5 GB keeps them in NAME.onnx.data under that final name:
# tests/test_api.py::test_onnx_export_runs_without_this_package[authors] exports that way and runs the result.


# ---- runs own their folders ------------------------------------------------------------------------------

def test_train_refuses_a_folder_that_is_not_a_run(tmp_path: Path, fixture_dataset: Path, capsys: Capsys) -> None:
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "model.safetensors").write_bytes(b"a user's own weights")
    (folder / "summary.json").write_text("{}")
    line = fails(capsys, "train", "--data", fixture_dataset, "--out", folder, "--epochs", "1")
    assert "holds files that are not a run (model.safetensors, summary.json)" in line
    assert (folder / "model.safetensors").read_bytes() == b"a user's own weights"
    a_file = tmp_path / "file"
    a_file.write_text("x")
    assert "is a file; a run needs a folder" in fails(capsys, "train", "--data", fixture_dataset, "--out", a_file)


def test_resume_writes_into_the_run_it_resumes(tmp_path: Path, fixture_dataset: Path, shared_cache: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    run = tmp_path / "run"
    common = ["--data", str(fixture_dataset), "--batch-size", "16", "--cache-dir", str(shared_cache),
              "--limit-train-batches", "2", "--limit-val-batches", "1", "--accelerator", "cpu", "--devices", "1"]
    assert main(["train", *common, "--out", str(run), "--epochs", "1"]) == 0
    assert json.loads((run / "run.json").read_text())["kind"] == "tridentnet run"
    monkeypatch.chdir(tmp_path)  # the default run folder would be tmp_path/runs/...
    assert main(["train", *common, "--epochs", "2", "--resume", str(run / "checkpoints" / "last.ckpt")]) == 0
    assert not (tmp_path / "runs").exists()
    assert json.loads((run / "summary.json").read_text())["epochs"] == 2
    assert (run / "logs" / "resumed-1" / "metrics.csv").is_file()


# ---- model files are checked before anything is built ----------------------------------------------------

def _model_file(path: Path, config: object, tensors: dict[str, torch.Tensor] | None = None,
                loader: object | None = None) -> Path:
    metadata = {"tridentnet_config": config if isinstance(config, str) else json.dumps(config)}
    if loader is not None:
        metadata["tridentnet_loader"] = json.dumps(loader)
    save_file(tensors or {"x": torch.zeros(1)}, str(path), metadata=metadata)
    return path


@pytest.mark.parametrize("config, expected", [
    ({"cvae": {"modes": 5_000_000}}, "cvae.modes: expected a value >= 1 and <= 64, got 5000000"),
    ({"graph": {"hidden": 10**12}}, "graph.hidden: expected a value >= 1 and <= 16384"),
    ({"cvae": {"modes": -3}}, "cvae.modes: expected a value >= 1"),
    ({"cvae": {"horizon": 0}}, "cvae.horizon: expected a value >= 1"),
    ({"resolution": "NaN"}, "resolution: expected a finite number, got 'NaN'"),
    ({"crop_size": "400"}, "crop_size: expected a whole number, got '400'"),
    ({"variant": "xyz"}, "variant: expected one of pf, stpf, stcpf"),
    ({"semantic": {"channels": [32] * 1000}}, "semantic.channels: expected at most 64 values"),
    ("[" * 100_000 + "]" * 100_000, "nested deeper than 64 levels"),
    ({"cvae": {"var_min": 2.0, "var_max": 1.0}}, "var_min 2.0 exceeds cvae.var_max"),
])
def test_a_model_file_config_is_validated_first(tmp_path: Path, capsys, config: object, expected: str) -> None:  # type: ignore[no-untyped-def]
    path = _model_file(tmp_path / "m.safetensors", config)
    line = fails(capsys, "export", path, "--out", tmp_path / "m.onnx")
    assert expected in line, line
    assert not (tmp_path / "m.onnx").exists()


def test_a_config_larger_than_its_tensors_is_refused_before_allocation(tmp_path: Path, model_file: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    from safetensors import safe_open

    with safe_open(str(model_file), framework="pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open is not iterable
    config = json.loads(meta["tridentnet_config"])
    config["graph"]["hidden"] = 16384  # in range, but 85 M parameters the file does not hold
    config["semantic"]["out_dim"] = 8192
    path = _model_file(tmp_path / "big.safetensors", config, tensors)
    line = fails(capsys, "predict", "--checkpoint", path, "--sample", "none.json")
    assert "its weights do not match the model its config describes" in line
    assert "implied by the config" in line


def test_non_finite_weights_are_refused_at_import_and_at_load(tmp_path: Path, model_file: Path, capsys: Capsys) -> None:
    from safetensors import safe_open

    with safe_open(str(model_file), framework="pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open is not iterable
    first = sorted(tensors)[0]
    tensors[first] = torch.full_like(tensors[first], float("nan"))
    path = tmp_path / "nan.safetensors"
    save_file(tensors, str(path), metadata=meta)
    line = fails(capsys, "export", path, "--out", tmp_path / "m.onnx")
    assert f"parameter {first} holds NaN or infinite values; refused" in line


def test_authors_weights_with_nan_or_odd_keys_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from test_reference import _reference_weights

    state = _reference_weights(0)
    name = next(k for k, v in state.items() if v.is_floating_point())
    state[name] = torch.full_like(state[name], float("inf"))
    bad = tmp_path / "nan.pth"
    torch.save(state, bad)
    line = fails(capsys, "import-weights", bad, "--out", tmp_path / "w.safetensors")
    assert "holds NaN or infinite values; refused" in line
    assert not (tmp_path / "w.safetensors").exists()
    not_named: dict[Any, torch.Tensor] = {1: torch.zeros(2), **state}  # a key that is not a string
    torch.save(not_named, bad)
    assert "a parameter name that is not a string" in fails(capsys, "import-weights", bad, "--out",
                                                            tmp_path / "w.safetensors")


def test_a_loader_config_in_a_model_file_is_validated(tmp_path: Path, model_file: Path, capsys: Capsys) -> None:
    from safetensors import safe_open

    with safe_open(str(model_file), framework="pt") as f:
        meta = f.metadata()
        tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118 - safe_open is not iterable
    path = _model_file(tmp_path / "l.safetensors", meta["tridentnet_config"], tensors, loader={"spacing": 0})
    line = fails(capsys, "export", path, "--out", tmp_path / "m.onnx")
    assert "its loader config is not valid (loader.spacing: expected a value > 0 and <= 100, got 0.0)" in line


def test_the_same_weights_give_the_same_bytes(tmp_path: Path) -> None:
    from tridentnet.models import ModelConfig, build_model
    from tridentnet.models.io import save_model

    torch.manual_seed(0)
    net = build_model(ModelConfig())
    save_model(net, tmp_path / "a.safetensors", loader={"spacing": 3.0, "horizon": 10})
    save_model(net, tmp_path / "b.safetensors", loader={"horizon": 10, "spacing": 3.0})
    assert (tmp_path / "a.safetensors").read_bytes() == (tmp_path / "b.safetensors").read_bytes()


# ---- bounded inputs ----------------------------------------------------------------------------------------

def _png_claiming(path: Path, width: int, height: int) -> Path:
    """A valid 1x1 PNG whose header then claims width x height pixels (a decompression bomb of 100 bytes)."""
    from PIL import Image

    Image.new("RGB", (1, 1)).save(path)
    data = bytearray(path.read_bytes())
    ihdr = 8 + 8  # signature, then length + "IHDR"
    data[ihdr : ihdr + 8] = struct.pack(">II", width, height)
    crc = zlib.crc32(bytes(data[ihdr - 4 : ihdr + 13]))
    data[ihdr + 13 : ihdr + 17] = struct.pack(">I", crc)
    path.write_bytes(bytes(data))
    return path


def test_semantic_maps_that_exhaust_memory_or_lie_about_where_they_are(tmp_path: Path) -> None:
    from tridentnet.osm.projection import LocalFrame
    from tridentnet.world.raster import SemanticRaster, read_semantic_map

    frame = LocalFrame(60.17, 24.94)
    png = _png_claiming(tmp_path / "bomb.png", 100_000, 60_000)  # 6e9 pixels: 18 GB as colours
    (tmp_path / "bomb.pgw").write_text("0.2\n0\n0\n-0.2\n0\n0\n")
    with pytest.raises(TridentError, match="refused: more pixels than a semantic map may have"):
        read_semantic_map(png, frame)
    far = SemanticRaster(np.ones((50, 50), np.uint8), np.array([1e7, 1e7]), 0.2)  # 14,000 km away
    far.write(tmp_path / "far.png")
    roads = (np.array([-500.0, -800.0]), np.array([500.0, 800.0]))
    with pytest.raises(TridentError, match=r"does not overlap the road map .* km from the roads'"):
        read_semantic_map(tmp_path / "far.png", frame, bounds=roads)
    near = SemanticRaster(np.ones((50, 50), np.uint8), np.array([-5.0, 5.0]), 0.2)
    near.write(tmp_path / "near.png")
    read = read_semantic_map(tmp_path / "near.png", frame, bounds=roads)
    assert isinstance(read, SemanticRaster) and read.raster.shape == (50, 50)


def _dataset(fixture_dataset: Path, tmp_path: Path) -> tuple[Path, Path]:
    source = sorted((fixture_dataset / "train").iterdir())[0]
    root = tmp_path / "data"
    shutil.copytree(source, root / "test" / source.name)
    return root, root / "test" / source.name


@pytest.mark.parametrize("kind", ["folder", "fifo", "dev-zero", "loop", "json-deep-meta"])
def test_dataset_entries_that_are_not_regular_files(tmp_path: Path, fixture_dataset: Path, kind: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    root, segment = _dataset(fixture_dataset, tmp_path)
    target = segment / "graphs" / "3.json"
    if kind == "json-deep-meta":
        (root / "meta.json").write_text("[" * 100_000 + "]" * 100_000)
        expected = "meta.json: not readable JSON (nested deeper than 64 levels)"
    else:
        target.unlink()
        if kind == "folder":
            target.mkdir()
            expected = "3.json: is a folder; a dataset file must be a file"
        elif kind == "fifo":
            os.mkfifo(target)
            expected = "3.json: is not a regular file (a pipe, a device or a socket)"
        elif kind == "dev-zero":
            target.symlink_to("/dev/zero")
            expected = "3.json: is not a regular file (a pipe, a device or a socket)"
        else:
            target.symlink_to(target)
            expected = "3.json: cannot read this dataset file (Too many levels of symbolic links)"
    args = ["show", str(root), "--out", str(tmp_path / "s.png"), "--cache-dir", str(tmp_path / "cache")]
    if kind == "fifo":  # in a process of its own, with a time limit: a reader that opened it would hang
        result = run_cli(*args, timeout=60)
        code, err = result.returncode, result.stderr
    else:
        code, err = main(args), capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and expected in lines[0], err


def test_a_segment_whose_name_is_not_utf8_loads(tmp_path: Path, fixture_dataset: Path) -> None:
    root, segment = _dataset(fixture_dataset, tmp_path)
    odd = os.fsencode(segment.parent) + b"/seg-\xff\xfe"
    os.rename(os.fsencode(segment), odd)
    result = run_cli("dataset", "info", root)
    assert result.returncode == 0, result.stderr
    assert "test" in result.stdout


# ---- arguments are checked at the edge ---------------------------------------------------------------------

@pytest.mark.parametrize("args, expected", [
    (["town", "--out", "t.osm", "--seed", "-1"], "--seed: expected a whole number in 0..4,294,967,295, got -1"),
    (["generate", "--out", "g", "--seed", str(2**40)], "--seed: expected a whole number in 0..4,294,967,295"),
    (["train", "--data", "d", "--graph.position_scale", "0"], "--graph.position_scale: expected a value > 0"),
    (["train", "--data", "d", "--loss.kl_weight", "nan"], "--loss.kl_weight: expected a finite number, got nan"),
    (["train", "--data", "d", "--kl-weight", "1"], "did you mean --loss.kl_weight?"),
    (["show", "d", "--out", "x.xyz"], "x.xyz: show writes a PNG; name the file .png"),
])
def test_arguments_out_of_range(tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch, args: list[str],  # type: ignore[no-untyped-def]
                                expected: str) -> None:
    monkeypatch.chdir(tmp_path)  # and back: a passed test's tmp_path is removed, and a process started in a
    # removed folder cannot load torch (oneMKL: "Cannot load libtorch_cpu.so")
    try:
        code = main(args)
    except SystemExit as stop:  # argparse's own exit, through our one-line parser
        code = int(stop.code or 0)
    assert code == 2
    assert expected in one_line(capsys)
    assert list(tmp_path.iterdir()) == []


def test_devices_and_precision_are_checked_against_the_machine(tmp_path: Path, fixture_dataset: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    common: list[str | Path] = ["train", "--data", fixture_dataset, "--out", out, "--accelerator", "cpu"]
    line = fails(capsys, *common, "--devices", "99")
    assert f"devices 99: on a CPU, give a process count of 1..{os.cpu_count()}" in line
    line = fails(capsys, *common, "--precision", "16-mixed")
    assert "precision 16-mixed: float16 needs a GPU; on a CPU use bf16-mixed" in line
    assert not out.exists()
    (tmp_path / "d.png").mkdir()
    assert "d.png: is a folder; --out needs a file name" in fails(capsys, "show", fixture_dataset, "--out",
                                                                  tmp_path / "d.png")


# ---- concurrency and kills ----------------------------------------------------------------------------------

def test_a_second_writer_of_a_folder_is_told_who_holds_it(tmp_path: Path) -> None:
    from tridentnet.files import folder_lock

    holder = rf"dataset from-drives is already writing here \(PID {os.getpid()}\)"
    # the holder's command is named, not the asker's
    with folder_lock(tmp_path / "out", "dataset from-drives"), pytest.raises(TridentError, match=holder), \
            folder_lock(tmp_path / "out", "generate"):
        pass
    with folder_lock(tmp_path / "out", "generate"):  # released: free again
        pass


def _start_generate(out: Path, workers: int) -> subprocess.Popen[bytes]:
    """A real `generate` of the Helsinki map, long enough to be caught in the middle."""
    return subprocess.Popen([sys.executable, "-m", "tridentnet.cli", "generate", "--map", "helsinki", "--out",
                             str(out), "--samples", "3000", "--workers", str(workers)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _wait_for(condition: Callable[[], bool], seconds: float = 60) -> None:
    deadline = time.monotonic() + seconds
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.1)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def test_pool_workers_die_with_a_killed_parent(tmp_path: Path) -> None:
    out = tmp_path / "g"
    proc = _start_generate(out, workers=2)
    try:
        _wait_for(lambda: len(_children(proc.pid)) >= 2)
        workers = _children(proc.pid)
        assert len(workers) >= 2, "the pool never started"
        time.sleep(2)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        _wait_for(lambda: not any(_alive(w) for w in workers), seconds=10)
        assert not any(_alive(w) for w in workers), "a pool worker outlived its parent"
    finally:
        proc.kill()
    result = run_cli("dataset", "info", out)  # what the killed run left is refused, not read
    assert result.returncode == 2 and "its generation did not finish" in result.stderr


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_abandoned_partial_caches_are_removed_at_the_next_build(tmp_path: Path, fixture_dataset: Path) -> None:
    cache = tmp_path / "cache"
    cache.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    abandoned = cache / f".test-0123456789abcdef-pid{dead}-x1y2"
    (abandoned / "semantic.npy").parent.mkdir()
    (abandoned / "semantic.npy").write_bytes(b"half")
    running = cache / f".test-0123456789abcdef-pid{os.getpid()}-x1y2"  # a build still going on: kept
    running.mkdir()
    root, _ = _dataset(fixture_dataset, tmp_path)
    assert main(["show", str(root), "--out", str(tmp_path / "s.png"), "--cache-dir", str(cache)]) == 0
    assert not abandoned.exists() and running.exists()


def test_an_unfinished_fixture_is_refused(tmp_path: Path, fixture_dataset: Path, capsys: Capsys) -> None:
    root, _ = _dataset(fixture_dataset, tmp_path)
    (root / ".generating").write_text("tridentnet dataset fixture is writing this dataset\n")  # as a kill leaves it
    assert "its generation did not finish (killed?)" in fails(capsys, "dataset", "info", root)


# ---- smaller ones ---------------------------------------------------------------------------------------------

def test_aggregate_refuses_the_same_report_twice(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    report = {"results": {"m": {"ade_full": 1.0}}}
    (tmp_path / "a.json").write_text(json.dumps(report))
    shutil.copy(tmp_path / "a.json", tmp_path / "b.json")
    line = fails(capsys, "aggregate", tmp_path / "a.json", tmp_path / "b.json")
    assert "b.json: the same report as" in line and "give each run once" in line


def test_a_second_generate_into_the_same_folder_is_refused_naming_the_first(tmp_path: Path) -> None:
    out = tmp_path / "g"
    first = _start_generate(out, workers=1)
    try:
        _wait_for((out / ".tridentnet.lock").exists)
        second = run_cli("generate", "--map", "helsinki", "--out", out, "--samples", "300", "--workers", "1")
        lines = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(lines) == 1, second.stderr
        assert f"generate is already writing here (PID {first.pid})" in lines[0]
        assert first.poll() is None  # the first goes on, untouched
    finally:
        first.kill()
        first.wait()


def test_force_replaces_only_a_dataset_we_wrote(tmp_path: Path) -> None:
    from tridentnet.cli.data import replace_dataset as _replace_dataset

    ours = tmp_path / "fx"
    (ours / "train" / "old").mkdir(parents=True)
    (ours / "meta.json").write_text(json.dumps({"format": "tridentnet"}))  # as a generated set's
    _replace_dataset(ours, force=False)  # without --force: untouched (the emptiness check refuses it later)
    assert (ours / "train" / "old").is_dir()
    _replace_dataset(ours, force=True)
    assert list(ours.iterdir()) == []
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    (mine / "meta.json").write_text(json.dumps({"format": "someone else's"}))
    with pytest.raises(TridentError, match="--force replaces only a dataset tridentnet wrote"):
        _replace_dataset(mine, force=True)
    assert (mine / "thesis.tex").read_text() == "years of work"


def test_a_lock_taken_on_a_removed_lock_file_is_taken_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The race of a holder that removes its lock file while a second command has it open: the second's lock
    would be on a file no longer at that name, guarding nothing. Here the file is replaced between the open and
    the lock, as a finishing holder and a third command would do it; the lock is taken on the new file."""
    import fcntl
    import os

    from tridentnet.files import LOCK_FILE, folder_lock

    folder = tmp_path / "out"
    folder.mkdir()
    lock = folder / LOCK_FILE
    real_flock, calls = fcntl.flock, []

    def flock(fd: int, op: int) -> None:
        calls.append(os.fstat(fd).st_ino)
        if len(calls) == 1:  # the first open's file goes, and another takes its name
            lock.unlink()
            lock.write_text("")
        real_flock(fd, op)

    monkeypatch.setattr(fcntl, "flock", flock)
    with folder_lock(folder, "generate"):
        assert len(calls) == 2 and calls[0] != calls[1]  # taken again, on the file now at the name
        assert lock.read_text().split(" ", 1)[1] == "generate"
