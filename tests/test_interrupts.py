"""Ctrl-C ends every long command with one line and exit status 130, and leaves nothing half-written; the cache
follows file contents and code, not modification times."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from tridentnet.data.cache import cache_key
from tridentnet.data.config import LoaderConfig
from tridentnet.data.layout import find_splits
from tridentnet.data.meta import DatasetMeta


def _interrupt(args: list[str], ready, timeout: float = 120.0) -> subprocess.CompletedProcess:  # type: ignore[no-untyped-def]
    """Run ``tridentnet ARGS``, send SIGINT once ``ready()`` holds, return the finished process."""
    proc = subprocess.Popen([sys.executable, "-m", "tridentnet.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "TQDM_DISABLE": "1"})
    deadline = time.monotonic() + timeout
    while not ready() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=300)  # a loaded machine shuts down slowly; a hang still fails
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_ctrl_c_in_training_is_one_line_and_130(fixture_dataset: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    last = run / "checkpoints" / "last.ckpt"
    done = _interrupt(["train", "--data", str(fixture_dataset), "--out", str(run), "--epochs", "500",
                       "--cache-dir", str(tmp_path / "cache"), "--accelerator", "cpu"], last.exists)
    assert done.returncode == 130, done.stderr[-2000:]
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert lines[-1].startswith("tridentnet: interrupted") and "last.ckpt" in lines[-1]
    assert "Traceback" not in done.stderr
    assert last.exists()  # the last finished epoch, resumable


def test_ctrl_c_in_generate_removes_the_output(tmp_path: Path) -> None:
    out = tmp_path / "data"
    done = _interrupt(["generate", "--map", "helsinki", "--out", str(out), "--samples", "4000", "--workers", "2"],
                      lambda: (out / ".staging").exists())
    assert done.returncode == 130, done.stderr[-2000:]
    assert "Traceback" not in done.stderr and done.stderr.strip().splitlines()[-1] == "tridentnet: interrupted"
    assert not out.exists()


def test_cache_key_follows_contents_not_mtimes(fixture_dataset: Path, tmp_path: Path) -> None:
    root = tmp_path / "copy"
    shutil.copytree(fixture_dataset, root, copy_function=shutil.copy2)  # cp -p: mtimes kept
    meta, config = DatasetMeta.load(root), LoaderConfig()
    key = cache_key(find_splits(root)["test"], meta, config)
    assert key == cache_key(find_splits(fixture_dataset)["test"], DatasetMeta.load(fixture_dataset), config)
    graph = sorted((root / "test").glob("*/graphs/*.json"))[3]
    stat = graph.stat()
    text = graph.read_text()
    edited = text.replace('"speed": ', '"speed":', 1).replace("}", " }", 1)  # the same size, other content
    assert len(edited) == len(text) and edited != text
    graph.write_text(edited)
    os.utime(graph, ns=(stat.st_atime_ns, stat.st_mtime_ns))  # and its old mtime restored
    assert cache_key(find_splits(root)["test"], meta, config) != key


def test_cache_key_reads_a_remembered_file_again_once_it_changes(fixture_dataset: Path, tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """One process hashes a settled file once; an edit that kept its size and mtime changes its inode change
    time, so it is read again."""
    import hashlib

    from tridentnet.data import cache

    monkeypatch.setattr(cache, "SETTLED_NS", 0)  # every file settled at once (2 s in use)
    root = tmp_path / "copy"
    shutil.copytree(fixture_dataset, root, copy_function=shutil.copy2)
    meta, config, segments = DatasetMeta.load(root), LoaderConfig(), find_splits(root)["test"]
    reads: list[int] = []
    real = hashlib.file_digest
    def counted(f: Any, name: str) -> Any:
        reads.append(1)
        return real(f, name)

    monkeypatch.setattr(hashlib, "file_digest", counted)
    key = cache_key(segments, meta, config)
    files = len(reads)
    assert files > 10 and cache_key(segments, meta, config) == key and len(reads) == files  # none read twice
    graph = sorted((root / "test").glob("*/graphs/*.json"))[3]
    stat = graph.stat()
    time.sleep(0.05)  # past the kernel's timestamp grain
    graph.write_text(graph.read_text().replace('"speed": ', '"speed":', 1).replace("}", " }", 1))
    os.utime(graph, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert graph.stat().st_size == stat.st_size and cache_key(segments, meta, config) != key
    assert len(reads) == files + 1  # that file alone


def _tree_digest(root: Path) -> dict[str, str]:
    import hashlib

    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_killed_generate_reruns_to_the_same_bytes(tmp_path: Path) -> None:
    """SIGKILL (no clean-up at all) mid-way, then the same command again: the dataset a clean run writes."""
    from tridentnet.osm.town import TownConfig, write_town

    town = tmp_path / "town.osm"
    write_town(town, TownConfig(blocks_x=3, blocks_y=3, seed=4))
    args = ["generate", "--map", str(town), "--samples", "120", "--workers", "2", "--seed", "3"]
    clean, killed = tmp_path / "clean", tmp_path / "killed"
    run = [sys.executable, "-m", "tridentnet.cli"]
    subprocess.run([*run, *args, "--out", str(clean)], check=True, capture_output=True)
    proc = subprocess.Popen([*run, *args, "--out", str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.monotonic() + 60
    while not (killed / ".staging").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the process and its workers, as an OOM killer or a power cut would
    proc.wait()
    assert (killed / ".generating").exists()
    again = subprocess.run([*run, *args, "--out", str(killed)], capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert "starting it again" in again.stderr
    assert _tree_digest(killed) == _tree_digest(clean)


def test_two_processes_building_one_cache_at_once(fixture_dataset: Path, tmp_path: Path) -> None:
    """Both finish, and one complete cache is left: the second waits on the first's lock and reads its cache (the
    two runs of a study's ``--jobs 2`` on a new data set built its 2 GB cache twice at once, each at half speed)."""
    cache = tmp_path / "cache"
    run = [sys.executable, "-m", "tridentnet.cli", "show", str(fixture_dataset), "--split", "test",
           "--cache-dir", str(cache)]
    procs = [subprocess.Popen([*run, "--out", str(tmp_path / f"{i}.png")], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    results = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [err for _, err in results]
    folders = sorted(p.name for p in cache.iterdir() if p.is_dir())
    assert len(folders) == 1 and folders[0].startswith("test-"), folders
    assert sorted(p.name for p in cache.iterdir() if not p.is_dir()) == [f"{folders[0]}.lock"]
    assert (cache / folders[0] / "info.json").exists()
    assert (tmp_path / "0.png").read_bytes() == (tmp_path / "1.png").read_bytes()


def test_a_second_builder_of_a_cached_file_waits_for_the_first(tmp_path: Path) -> None:
    """``build_lock`` (the ONNX cache's): the second builder gets the lock only when the first is done, finds
    the file there and builds nothing."""
    import threading

    from tridentnet.files import build_lock

    target, events = tmp_path / "graph.onnx", []

    def builder(name: str) -> None:
        with build_lock(target):
            events.append(f"{name} in")
            if not target.exists():
                time.sleep(0.3)
                target.write_text(name)
                events.append(f"{name} built")
            events.append(f"{name} out")

    first = threading.Thread(target=builder, args=("a",))
    first.start()
    while not events:
        time.sleep(0.01)
    second = threading.Thread(target=builder, args=("b",))
    second.start()
    first.join()
    second.join()
    assert events == ["a in", "a built", "a out", "b in", "b out"] and target.read_text() == "a"


def test_a_lost_ctrl_c_still_stops_at_the_next_check() -> None:
    """SIGINT during a __del__ raises a KeyboardInterrupt that Python drops; CtrlC's flag survives it and the
    next check (a training batch end, a generated batch of drives) raises again. Its handler is in place only
    while installed."""
    import pytest

    from tridentnet.interrupts import CtrlC
    from tridentnet.training.train import CtrlCCallback

    before = signal.getsignal(signal.SIGINT)
    callback = CtrlCCallback()
    callback.on_fit_start(None, None)  # type: ignore[arg-type]
    handler = signal.getsignal(signal.SIGINT)
    assert handler is not before
    with contextlib.suppress(KeyboardInterrupt):  # what a __del__ does with it
        handler(signal.SIGINT, None)  # type: ignore[operator, misc]
    assert callback.ctrl_c.requested
    with pytest.raises(KeyboardInterrupt):
        callback.on_train_batch_end()
    callback.on_fit_end(None, None)  # type: ignore[arg-type]
    assert signal.getsignal(signal.SIGINT) is before
    quiet = CtrlC().install()
    quiet.check()  # no SIGINT: nothing raised
    quiet.restore()
    assert signal.getsignal(signal.SIGINT) is before
