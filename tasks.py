#!/usr/bin/env python3
"""Set-up and the two jobs of the README, on a machine with nothing but Python 3.11 and pip.

    python3 tasks.py main   # make .venv, install, then: generate from the Helsinki map, train, evaluate
    python3 tasks.py test   # make .venv, install, then: the whole test suite (extra args go to pytest)

The virtual environment is (re)installed whenever pyproject.toml changes.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"

DEMO_DATA = ROOT / "data" / "helsinki"
DEMO_CACHE = ROOT / "data" / "cache"
DEMO_RUN = ROOT / "runs" / "helsinki-stpf"
DEMO_SAMPLES = os.environ.get("TRIDENTNET_DEMO_SAMPLES", "4000")
DEMO_EPOCHS = os.environ.get("TRIDENTNET_DEMO_EPOCHS", "10")


def run(*args: str | Path) -> None:
    print("+", " ".join(str(a) for a in args), flush=True)
    result = subprocess.run([str(a) for a in args], cwd=ROOT)
    if result.returncode:
        sys.exit(result.returncode)


def setup() -> None:
    if sys.version_info[:2] != (3, 11):
        sys.exit(f"tasks.py: error: tridentnet needs Python 3.11, this is {sys.version.split()[0]}")
    stamp = VENV / ".installed"
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if stamp.exists() and stamp.read_text() == want and PY.exists():
        return
    if not PY.exists():
        print(f"creating {VENV}", flush=True)
        venv.create(VENV, with_pip=True)
    run(PY, "-m", "pip", "install", "--quiet", "--upgrade", "pip")
    run(PY, "-m", "pip", "install", "--quiet", "-e", f"{ROOT}[dev]")
    stamp.write_text(want)


def main_job() -> None:
    """Generate a dataset from the embedded Helsinki map, train TridentNetV2-STPF on it, evaluate it."""
    cli = BIN / "tridentnet"
    if not (DEMO_DATA / "meta.json").exists():
        run(cli, "generate", "--map", "helsinki", "--out", DEMO_DATA, "--preset", "nominal", "--samples", DEMO_SAMPLES,
            "--sample-every", "4", "--seed", "0")
    run(cli, "dataset", "info", DEMO_DATA)
    run(cli, "train", "--data", DEMO_DATA, "--model", "tridentnet_v2", "--variant", "stpf", "--epochs", DEMO_EPOCHS,
        "--out", DEMO_RUN, "--cache-dir", DEMO_CACHE, "--accelerator", "auto", "--devices", "1")
    run(cli, "evaluate", "--checkpoint", DEMO_RUN / "checkpoints" / "best.ckpt", "--data", DEMO_DATA,
        "--cache-dir", DEMO_CACHE, "--json", DEMO_RUN / "eval.json")


def test_job(extra: list[str]) -> None:
    run(PY, "-m", "pytest", *extra)


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in ("main", "test"):
        sys.exit("usage: python3 tasks.py main | test [pytest args]")
    setup()
    if sys.argv[1] == "main":
        main_job()
    else:
        test_job(sys.argv[2:])


if __name__ == "__main__":
    main()
