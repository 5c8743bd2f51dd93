#!/usr/bin/env python3
"""Set-up and the two jobs of the README, on a machine with nothing but Python 3.11 and pip.

    python3 tasks.py main   # make .venv, install, then: generate from the Helsinki map, train, evaluate
    python3 tasks.py test   # make .venv, install, then: ruff, the layers contract, mypy and the whole test suite
                            # (extra args: pytest only)
    python3 tasks.py lock   # resolve pyproject.toml's ranges again into requirements.lock (needs the network)

The virtual environment is (re)installed whenever pyproject.toml or requirements.lock changes: on Linux x86_64
with CPython 3.11 (what is tested) from requirements.lock, every package pinned with its hashes; elsewhere from
pyproject.toml's ranges.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"
LOCK = ROOT / "requirements.lock"  # the tested set: every package of `pip install -e .[dev]`, pinned, with hashes

DEMO_SAMPLES = os.environ.get("TRIDENTNET_DEMO_SAMPLES", "4000")
DEMO_EPOCHS = os.environ.get("TRIDENTNET_DEMO_EPOCHS", "15")
DEMO_EVERY = "8"  # a sample every 0.8 s of driving: ~70 short drives for 4,000 samples, few near copies
DEMO_DATA = ROOT / "data" / f"helsinki-{DEMO_SAMPLES}-every{DEMO_EVERY}"  # its size in its name: never reused wrongly
DEMO_CACHE = ROOT / "data" / "cache"
DEMO_RUN = ROOT / "runs" / "helsinki-stpf"
HEADLINE = ("ade_full", "fde", "mde", "dac_full")


# the processes started here may write bytecode into .venv and the source tree (both .gitignore'd, both this
# project's): where PYTHONDONTWRITEBYTECODE is set, as on this project's machines, each process of the suite would
# compile all it imports again (torch, Lightning, ...: ~10 s a process)
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def run(*args: str | Path) -> None:
    print("+", " ".join(str(a) for a in args), flush=True)
    result = subprocess.run([str(a) for a in args], cwd=ROOT, env=ENV)
    if result.returncode:
        sys.exit(result.returncode)


def setup() -> None:
    if sys.version_info[:2] < (3, 11):
        sys.exit(f"tasks.py: error: tridentnet needs Python 3.11 or newer, this is {sys.version.split()[0]}")
    stamp = VENV / ".installed"
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + LOCK.read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == want and PY.exists():
        return
    if not PY.exists():
        print(f"creating {VENV}", flush=True)
        venv.create(VENV, with_pip=True)
    run(PY, "-m", "pip", "install", "--quiet", "--upgrade", "pip")
    # --no-compile: pip byte-compiles every file it installs one by one (~45 s of the ~95 s on two cores), and
    # compileall all 11,500 on every core still took 32 s; what the project imports is ~2,900 of them, compiled by
    # the first process that imports each (~10 s once) because ENV lets this project's processes write bytecode
    if locked_platform():  # the pinned set, each file checked against its hash; then the project alone
        run(PY, "-m", "pip", "install", "--quiet", "--no-compile", "--require-hashes", "-r", LOCK)
        run(PY, "-m", "pip", "install", "--quiet", "--no-compile", "--no-deps", "-e", ROOT)
    else:
        print(f"{platform.system()} {platform.machine()}, Python {platform.python_version()}: requirements.lock "
              "is for Linux x86_64 and Python 3.11 (what is tested); installing from pyproject.toml's ranges",
              flush=True)
        run(PY, "-m", "pip", "install", "--quiet", "--no-compile", "-e", f"{ROOT}[dev]")
    stamp.write_text(want)


def locked_platform() -> bool:
    """Whether requirements.lock applies here: it was resolved for Linux x86_64 and CPython 3.11."""
    return sys.platform == "linux" and platform.machine() == "x86_64" and sys.version_info[:2] == (3, 11)


def lock() -> None:
    """requirements.lock resolved again from pyproject.toml's ranges (the newest releases they admit), with
    hashes, by uv in a throw-away environment; `python3 tasks.py test` then installs and tests exactly that set.
    torch is the CPU build (PyTorch's CPU index, or a local copy of its wheel: --find-links)."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        tool = Path(tmp) / "uv"
        venv.create(tool, with_pip=True)
        tool_bin = tool / ("Scripts" if os.name == "nt" else "bin")
        run(tool_bin / "python", "-m", "pip", "install", "--quiet", "uv")
        links = os.environ.get("TRIDENTNET_TORCH_LINKS", "https://download.pytorch.org/whl/cpu/torch/")
        run(tool_bin / "uv", "pip", "compile", ROOT / "pyproject.toml", "--extra", "dev", "--generate-hashes",
            "--python-version", "3.11", "--python-platform", "x86_64-manylinux_2_28", "--find-links", links,
            "--custom-compile-command", "python3 tasks.py lock", "--output-file", LOCK)


def main_job() -> None:
    """Generate a dataset from the embedded Helsinki map, train TridentNetV2-STPF on it, evaluate it."""
    cli = BIN / "tridentnet"
    if not (DEMO_DATA / "meta.json").exists():
        shutil.rmtree(DEMO_DATA, ignore_errors=True)  # an interrupted generation: start it again
        run(cli, "generate", "--map", "helsinki", "--out", DEMO_DATA, "--preset", "nominal", "--samples", DEMO_SAMPLES,
            "--sample-every", DEMO_EVERY, "--seed", "0")
    run(cli, "dataset", "info", DEMO_DATA)
    if DEMO_RUN.exists():
        print(f"removing the previous demo run {DEMO_RUN}", flush=True)
        shutil.rmtree(DEMO_RUN)
    run(cli, "train", "--data", DEMO_DATA, "--model", "tridentnet_v2", "--variant", "stpf", "--epochs", DEMO_EPOCHS,
        "--out", DEMO_RUN, "--cache-dir", DEMO_CACHE, "--accelerator", "auto", "--devices", "1")
    run(cli, "evaluate", "--checkpoint", DEMO_RUN / "checkpoints" / "best.ckpt", "--data", DEMO_DATA,
        "--cache-dir", DEMO_CACHE, "--json", DEMO_RUN / "eval.json")
    verdict(DEMO_RUN / "eval.json")


def verdict(report_path: Path) -> None:
    """One line per headline metric: does the model beat following the plan, outside the 95 % intervals?"""
    results = json.loads(report_path.read_text())["results"]
    model, plan = next(iter(results.values())), results["follow the plan"]
    print("\nagainst follow the plan (drive-level 95 % intervals):")
    for key in HEADLINE:
        better = model[key] > plan[key] if key == "dac_full" else model[key] < plan[key]
        (lo, hi), (plo, phi) = model["ci95"][key], plan["ci95"][key]
        clear = (lo > phi) if key == "dac_full" else (hi < plo)
        word = "beats it, outside the intervals" if clear else "beats it" if better else "DOES NOT beat it"
        print(f"  {key.upper():<9} model {model[key]:.3f}  plan {plan[key]:.3f}  -> {word}")


def parallel() -> list[str]:
    """pytest-xdist's options for the whole suite: a worker per two cores up to four, each taking tests from the
    other's queue when its own is done (``worksteal``: the study's two-minute test no longer decides the end);
    each worker takes its share of the cores (tests/conftest.py). Two workers on two cores: pytest 6 min 57 s from
    a clean clone against 10 min 10 s in one process (AMD EPYC, 2026-12-21)."""
    cores = os.cpu_count() or 1
    return [] if cores < 2 else ["-n", str(min(4, max(2, cores // 2))), "--dist", "worksteal"]


def test_job(extra: list[str]) -> None:
    """ruff and the layers contract (lint-imports, pyproject.toml), then mypy (in the background, beside the tests:
    about 40 s cold on two cores) and pytest. With extra arguments (a single test file, -k ...) only pytest runs."""
    if extra:
        run(PY, "-m", "pytest", *extra)
        return
    run(PY, "-m", "ruff", "check", "src", "tests", "benchmarks", "scripts")
    run(BIN / "lint-imports")
    print(f"+ {PY} -m mypy (in the background)", flush=True)
    mypy = subprocess.Popen([str(PY), "-m", "mypy"], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    tests = subprocess.run([str(PY), "-m", "pytest", *parallel()], cwd=ROOT, env=ENV)
    types = mypy.communicate()[0]
    print(types.strip(), flush=True)
    if mypy.returncode:
        sys.exit(f"tasks.py: mypy found errors (above); the tests exited {tests.returncode}")
    if tests.returncode:
        sys.exit(tests.returncode)


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in ("main", "test", "lock"):
        sys.exit("usage: python3 tasks.py main | test [pytest args] | lock")
    if sys.argv[1] == "lock":
        lock()
        return
    setup()
    if sys.argv[1] == "main":
        main_job()
    else:
        test_job(sys.argv[2:])


if __name__ == "__main__":
    main()
