"""The one writer every output goes through (``write_atomic``), the user cache's place, and folders emptied.

Every output of the package is written by :func:`write_atomic`: a temporary file created exclusively
(``O_EXCL``, a random name) in the target's own folder, written, ``fsync``-ed, then renamed onto the target in
one step. So no reader ever sees half a file, a link planted under a guessable temporary name is never
followed, and a target that exists and is not a regular file (a link, a device, a pipe, a folder) is refused.
An existing regular file is replaced only when the caller says so (the command line's ``--force``).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tridentnet.errors import Option, TridentError


def shown(path: str | os.PathLike[str]) -> str:
    """A path as it can be printed: bytes that are not UTF-8 (kept by Python as surrogates) as \\x escapes."""
    return os.fsdecode(path).encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")


def check_output(path: Path, what: str | Option, force: bool = False) -> None:
    """Refuse, before any work, an output path we must not write: its folder missing, a folder, a link or any
    other file that is not a regular one, or (without ``force``) a file that exists."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        if not path.parent.is_dir():
            raise TridentError(f"{shown(path.parent)}: no such folder for ", what) from None
        return
    except OSError as err:
        raise TridentError(f"{shown(path)}: cannot be written ({err.strerror})") from err
    if stat.S_ISDIR(st.st_mode):
        raise TridentError(f"{shown(path)}: is a folder; ", what, " needs a file name")
    if not stat.S_ISREG(st.st_mode):
        kind = "a symbolic link" if stat.S_ISLNK(st.st_mode) else "not a regular file"
        raise TridentError(f"{shown(path)}: is {kind}; refused (nothing was written)")
    if not force:
        raise TridentError(f"{shown(path)}: exists; pass ", Option("force", switch=True),
                           " to replace it (nothing was overwritten)")


def user_cache_dir() -> Path:
    """Where the package keeps what it can rebuild (the fast path chosen per CPU, built ONNX graphs):
    ``$TRIDENTNET_CACHE``, else the platform's user cache (platformdirs: ``$XDG_CACHE_HOME/tridentnet`` or
    ``~/.cache/tridentnet`` on Linux, ``~/Library/Caches/tridentnet`` on macOS, ``%LOCALAPPDATA%`` on Windows)."""
    if os.environ.get("TRIDENTNET_CACHE"):
        return Path(os.environ["TRIDENTNET_CACHE"])
    import platformdirs

    return Path(platformdirs.user_cache_dir("tridentnet", appauthor=False))


def write_atomic(path: str | os.PathLike[str], write: Callable[[Path], Any], *, force: bool = False,
                 what: str | Option = "the output") -> Path:
    """Write ``path`` through ``write(tmp)``, which fills the fresh temporary file ``tmp`` (same folder, same
    suffix, so libraries that pick a format by suffix pick the right one). Returns ``path``.

    Files ``write`` makes beside ``tmp`` whose names start with ``tmp``'s (an ONNX file's external weights,
    ``tmp.data``) are renamed with it, to the final name's stem, and the caller fixes references to them."""
    path = Path(path)
    check_output(path, what, force)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".part{path.suffix}")
    os.close(fd)
    tmp = Path(name)
    try:
        try:
            write(tmp)
        except TridentError as err:  # the writer's own error names the file the user asked for
            raise TridentError(str(err).replace(str(tmp), shown(path))) from None
        except OSError as err:
            if err.filename in (None, str(tmp), tmp):  # a library's write names no file, or the temporary one
                err.filename = str(path)
            raise
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it 0600; the file gets the mode open() would give it
        _fsync(tmp)
        check_output(path, what, force)  # again: something may have appeared while we wrote
        if force:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)  # atomic and never clobbers: fails if the name appeared meanwhile
            except FileExistsError:
                raise TridentError(f"{shown(path)}: appeared while writing; nothing was overwritten") from None
            except OSError as err:
                if err.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV):
                    raise
                os.replace(tmp, path)  # file systems without hard links
        _fsync_folder(path.parent)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _umask() -> int:
    """This process's umask (read by setting it and setting it back: there is no other way)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_text(path: str | os.PathLike[str], text: str, *, force: bool = False,
               what: str | Option = "the output") -> Path:
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), force=force, what=what)


def write_json(path: str | os.PathLike[str], payload: Any, *, force: bool = False, what: str | Option = "the output",
               allow_nan: bool = False) -> Path:
    """``payload`` as strict JSON: a NaN or an infinity is refused (JSON has no such numbers), unless
    ``allow_nan`` (evaluation reports: a breakdown cell with no samples is NaN, which Python's JSON reads)."""
    try:
        text = json.dumps(payload, indent=2, allow_nan=allow_nan)
    except ValueError as err:
        raise TridentError(f"{shown(path)}: refused to write non-finite numbers into JSON ({err})") from err
    return write_text(path, text, force=force, what=what)


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def _fsync_folder(folder: Path) -> None:
    with contextlib.suppress(OSError):  # not every platform opens folders
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)



