"""Nothing we read runs code: a checkpoint that is a crafted pickle is refused by every command that takes one."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest
import torch

from tridentnet.cli import main


class _Payload:
    """Unpickling this object creates a marker file (what an attacker's payload would do instead)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[object, tuple[str]]:
        return exec, (f"open({str(self.marker)!r}, 'w').write('pwned')",)


def _hostile_files(tmp_path: Path) -> list[tuple[Path, Path]]:
    """(checkpoint, marker) pairs: a torch zip checkpoint and a legacy raw pickle, each with a payload."""
    files = []
    for name in ("zip", "legacy"):
        marker = tmp_path / f"ran-{name}"
        ckpt = tmp_path / f"{name}.ckpt"
        content = {"hyper_parameters": {"kind": "tridentnet", "model": {}}, "state_dict": _Payload(marker),
                   "optimizer_states": [_Payload(marker)]}
        if name == "zip":
            torch.save(content, ckpt)
        else:
            ckpt.write_bytes(pickle.dumps(content))
        files.append((ckpt, marker))
    # the payload is live: a plain unpickle runs it
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps(_Payload(probe)))
    assert probe.exists()
    return files


def test_no_command_runs_a_hostile_checkpoint(tmp_path: Path, fixture_dataset: Path, shared_cache: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    for ckpt, marker in _hostile_files(tmp_path):
        commands = [
            ["train", "--data", str(fixture_dataset), "--out", str(tmp_path / "run"), "--resume", str(ckpt),
             "--accelerator", "cpu", "--cache-dir", str(shared_cache)],
            ["evaluate", "--checkpoint", str(ckpt), "--data", str(fixture_dataset), "--cache-dir", str(shared_cache)],
            ["show", str(fixture_dataset), "--index", "0", "--out", str(tmp_path / "s.png"), "--checkpoint", str(ckpt),
             "--cache-dir", str(shared_cache)],
        ]
        for args in commands:
            assert main(args) == 2, args
            err = capsys.readouterr().err
            assert "refused" in err and str(ckpt) in err, err
            assert not marker.exists(), f"{args[0]} executed the checkpoint's payload"
    assert not (tmp_path / "run").exists()

