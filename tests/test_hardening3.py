"""The third hardening round (docs/errors.md, "Disks, folders, terminals"): a capped file size, an unwritable
folder, a run that stopped before its first checkpoint, files that keep the umask. Each ends in one line on stderr
with a non-zero exit, or succeeds where succeeding is right. The expected messages are written out here."""

from __future__ import annotations

import errno
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from tridentnet.cli import main


def capped(*args: str | Path, limit: int = 200_000, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The command line in a process whose files may not grow past ``limit`` bytes (RLIMIT_FSIZE, as
    ``prlimit --fsize`` or ``ulimit -f``): a write past it fails with EFBIG (Python ignores SIGXFSZ)."""
    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    # no bytecode written: under the cap a .pyc is cut short without an error, and every later import of that
    # module in the suite would fail ("marshal data too short")
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.run([sys.executable, "-m", "tridentnet.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300, preexec_fn=cap, cwd=cwd, env=env)


def test_a_capped_file_size_ends_in_one_line_and_leaves_no_output(tmp_path: Path, model_file: Path) -> None:
    from tridentnet.osm.town import TownConfig, write_town

    write_town(tmp_path / "town.osm", TownConfig(blocks_x=3, blocks_y=3, seed=0))
    cases: list[tuple[list[str | Path], str]] = [
        (["map", "semantic", tmp_path / "town.osm", "--out", tmp_path / "world.tif"], "world.tif"),
        (["export", model_file, "--format", "torchscript", "--out", tmp_path / "m.pt"], "m.pt")]
    for args, name in cases:
        result = capped(*args, limit=20_000)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-2000:]
        assert lines[-1].startswith(f"tridentnet: error: {tmp_path / name}: ") and (
            "file-size limit" in lines[-1] or "File too large" in lines[-1]), lines[-1]
        assert not (tmp_path / name).exists() and not list(tmp_path.glob(f".{name}*"))  # no half-written file


def test_a_train_whose_cache_cannot_be_written_names_the_cache(tmp_path: Path, fixture_dataset: Path) -> None:
    result = capped("train", "--data", fixture_dataset, "--out", tmp_path / "run", "--cache_dir", tmp_path / "cache",
                    "--epochs", "1", limit=100_000)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1] == (
        f"tridentnet: error: {tmp_path / 'cache'}: File too large: the file-size limit (ulimit -f) was reached; "
        "raise it or write elsewhere")


def test_an_unwritable_folder_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """As root no folder is unwritable, so the refusal is the operating system's, made here: every file
    created under the output folder fails with EACCES, as under a folder the user may not write."""
    import tempfile

    real = tempfile.mkstemp

    def refused(*args, dir=None, **kwargs):  # type: ignore[no-untyped-def]
        if dir is not None and Path(dir).resolve().is_relative_to(tmp_path.resolve()):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(dir))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", refused)
    assert main(["town", "--out", str(tmp_path / "town.osm")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"tridentnet: error: {tmp_path}: Permission denied: choose a folder you may write (--out, "
                   "--cache-dir, or $TRIDENTNET_CACHE for the cache)"]


def test_a_run_that_stopped_before_its_first_checkpoint_is_named_so(tmp_path: Path, fixture_dataset: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    (run / "logs").mkdir(parents=True)
    (run / "run.json").write_text("{}")
    assert main(["train", "--data", str(fixture_dataset), "--out", str(run), "--epochs", "1"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"tridentnet: error: {run}: holds a run that stopped before its first checkpoint (nothing to resume); "
        f"remove the folder (rm -r {run}) to train it again, or choose a new --out")


def test_written_files_keep_the_umask(tmp_path: Path) -> None:
    from tridentnet.files import write_text

    old = os.umask(0o027)
    try:
        write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o640  # what open() would make, not mkstemp's 0600


# -- bounded memory: recordings that would expand, nest or run without bound (recordings.limits) ---------------

def _mcap(compression: str, declared: int, data: bytes) -> bytes:
    """A minimal MCAP file by its specification: header, one Chunk record, data end, footer."""
    import struct

    from tridentnet.recordings.limits import MCAP_MAGIC

    def record(op: int, content: bytes) -> bytes:
        return struct.pack("<BQ", op, len(content)) + content

    def string(s: str) -> bytes:
        return struct.pack("<I", len(s)) + s.encode()

    chunk = struct.pack("<QQQI", 0, 0, declared, 0) + string(compression) + struct.pack("<Q", len(data)) + data
    return (MCAP_MAGIC + record(0x01, string("") + string("test")) + record(0x06, chunk) + record(0x0F, b"\0" * 4)
            + record(0x02, b"\0" * 20) + MCAP_MAGIC)


def _ros1(compression: str, declared: int, data: bytes) -> bytes:
    """A minimal ROS 1 bag by its format: the bag header record, one chunk record."""
    import struct

    from tridentnet.recordings.limits import ROS1_MAGIC

    def fields(**values: bytes) -> bytes:
        out = b""
        for name, value in values.items():
            item = name.encode() + b"=" + value
            out += struct.pack("<I", len(item)) + item
        return out

    def record(header: bytes, body: bytes) -> bytes:
        return struct.pack("<I", len(header)) + header + struct.pack("<I", len(body)) + body

    head = record(fields(op=b"\x03", index_pos=struct.pack("<Q", 0), conn_count=struct.pack("<I", 0),
                         chunk_count=struct.pack("<I", 1)), b" " * 4000)
    chunk = record(fields(op=b"\x05", compression=compression.encode(), size=struct.pack("<I", declared)), data)
    return ROS1_MAGIC + head + chunk


def _zeros(compression: str, size: int) -> bytes:
    """``size`` zero bytes compressed as a stream (never all in memory)."""
    import bz2

    import lz4.frame
    from backports import zstd

    piece = b"\0" * 2**20
    if compression == "bz2":
        c: object = bz2.BZ2Compressor(9)
    elif compression == "lz4":
        c = lz4.frame.LZ4FrameCompressor()
    else:
        c = zstd.ZstdCompressor()
    out = [c.begin()] if compression == "lz4" else []  # type: ignore[attr-defined]
    out += [c.compress(piece) for _ in range(size // len(piece))]  # type: ignore[attr-defined]
    out.append(c.flush())  # type: ignore[attr-defined]
    return b"".join(out)


BOMBS = [("bag", "bz2"), ("bag", "lz4"), ("mcap", "zstd"), ("mcap", "lz4")]


@pytest.mark.parametrize(("kind", "compression"), BOMBS)
def test_a_chunk_that_expands_past_its_declared_size_is_refused(kind: str, compression: str, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """A few KB whose chunk declares 1,000 bytes and expands to 16 MiB: refused in one line, no reader run."""
    data = _zeros(compression, 16 * 2**20)
    assert len(data) < 100_000
    path = tmp_path / f"bomb.{kind}"
    path.write_bytes((_ros1 if kind == "bag" else _mcap)(compression, 1000, data))
    assert main(["drive", "info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "expands past the 1,000 bytes it declares" in err, err


@pytest.mark.parametrize(("kind", "compression"), BOMBS)
def test_a_chunk_declared_over_the_limit_is_refused(kind: str, compression: str, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / f"bomb.{kind}"
    path.write_bytes((_ros1 if kind == "bag" else _mcap)(compression, 3 * 2**30 - 1, _zeros(compression, 2**20)))
    assert main(["drive", "info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "declared to expand to 3,072 MiB, over the 256 MiB" in err, err


def test_an_honest_chunk_within_the_limit_is_read_on(tmp_path: Path) -> None:
    """The scan passes what it should: a chunk that expands to exactly what it declares."""
    from tridentnet.recordings.limits import check_mcap, check_ros1

    for kind, compression in BOMBS:
        path = tmp_path / f"ok-{compression}.{kind}"
        path.write_bytes((_ros1 if kind == "bag" else _mcap)(compression, 2**21, _zeros(compression, 2**21)))
        (check_ros1 if kind == "bag" else check_mcap)(path)


def test_a_bag_written_here_passes_the_scan(tmp_path: Path) -> None:
    import numpy as np

    from tridentnet.recordings import Recording, Stream
    from tridentnet.recordings.limits import check_recording
    from tridentnet.recordings.recording import empty
    from tridentnet.recordings.ros import write_bag

    t = 1.7e9 + np.arange(50) * 0.1
    rec = Recording("r", gps=Stream(t, np.column_stack([60.17 + 1e-5 * np.arange(50), np.full(50, 24.94),
                                                        np.full(50, np.nan)]), "g"),
                    pose=empty(3, ""), imu=empty(2, ""), speed=empty(1, ""))
    write_bag(tmp_path / "one.bag", rec, ros1=True)
    write_bag(tmp_path / "two", rec, storage="mcap")
    write_bag(tmp_path / "three", rec, storage="sqlite3")
    for path in (tmp_path / "one.bag", tmp_path / "two", tmp_path / "three"):
        check_recording(path)


def test_a_db3_with_a_recursive_view_is_refused_without_running_it(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    import sqlite3

    path = tmp_path / "bag.db3"
    con = sqlite3.connect(path)
    con.executescript("CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, serialization_format TEXT);"
                      "CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER, timestamp INTEGER, data BLOB);"
                      "CREATE VIEW message_definitions AS WITH RECURSIVE r(x) AS (SELECT 1 UNION ALL "
                      "SELECT x + 1 FROM r) SELECT x AS id, '' AS topic_type, '' AS encoding, "
                      "'' AS encoded_message_definition, '' AS type_description_hash FROM r;")
    con.close()
    before = path.stat().st_mtime_ns
    assert main(["drive", "info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "its schema defines a view ('message_definitions')" in err, err
    assert path.stat().st_mtime_ns == before and not list(tmp_path.glob("bag.db3-*"))  # read-only: no journal


def test_a_gpx_nested_deep_is_refused_before_it_is_parsed(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "deep.gpx"
    depth = 200_000
    path.write_text('<?xml version="1.0"?><gpx version="1.1" creator="x"><trk><trkseg><trkpt lat="1" lon="2">'
                    + "<extensions>" * depth + "</extensions>" * depth + "</trkpt></trkseg></trk></gpx>")
    assert main(["drive", "info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nested more than 64 elements deep" in err, err


def test_a_bag_compressed_per_message_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "bag"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n"
                                          "  compression_mode: MESSAGE\n  compression_format: zstd\n"
                                          "  relative_file_paths: [bag_0.mcap]\n")
    (folder / "bag_0.mcap").write_bytes(_mcap("", 0, b""))
    assert main(["drive", "info", str(folder)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "compressed message by message" in err, err


def test_a_semantic_map_png_is_held_at_about_a_byte_a_pixel(tmp_path: Path) -> None:
    """A colour PNG is classified strip by strip and a palette PNG through its palette: the same ids as the whole
    image classified at once, at a peak of a few bytes a pixel (it was ~44: 6.6 GB for 12,500 x 12,500)."""
    script = tmp_path / "read.py"
    script.write_text(  # made in one process, read in another: the peak below is the read's alone
        "import sys\n"
        "import numpy as np\n"
        "from PIL import Image\n"
        "from tridentnet.semantic import PALETTE, classify_colours\n"
        "from tridentnet.world.raster import SemanticRaster\n"
        "n, mode, png = int(sys.argv[1]), sys.argv[2], sys.argv[3]\n"
        "if sys.argv[4] == 'make':\n"
        "    ids = ((np.arange(n)[:, None] // 50 + np.arange(n)[None] // 70) % 6).astype(np.uint8)\n"
        "    rgb = PALETTE[ids]\n"
        "    rgb[:40, :40] = (7, 200, 9)  # a few pixels of no class colour\n"
        "    image = Image.fromarray(rgb)\n"
        "    (image.convert('P', palette=Image.Palette.ADAPTIVE, colors=7) if mode == 'P' else image).save(png)\n"
        "    open(png[:-4] + '.pgw', 'w').write('0.2\\n0\\n0\\n-0.2\\n0.1\\n-0.1\\n')\n"
        "    np.save(png[:-4] + '.npy', classify_colours(rgb)[0])\n"
        "    sys.exit()\n"
        "def hwm():  # the peak resident size, kB (of this program: ru_maxrss keeps the forking parent's)\n"
        "    return int(next(l for l in open('/proc/self/status') if l.startswith('VmHWM')).split()[1])\n"
        "base = hwm()\n"
        "got = SemanticRaster.read(png).raster\n"
        "peak = hwm()\n"
        "print(int(np.array_equal(got, np.load(png[:-4] + '.npy'))), (peak - base) * 1024 / (n * n))\n")
    for mode, most in (("RGB", 12.0), ("P", 5.0)):  # the reader before this took 45
        png = str(tmp_path / f"m-{mode}.png")
        for step in ("make", "read"):
            out = subprocess.run([sys.executable, str(script), "3000", mode, png, step], capture_output=True,
                                 text=True, timeout=300)
            assert out.returncode == 0, out.stderr[-2000:]
        same, per_pixel = out.stdout.split()
        assert same == "1" and 1.0 < float(per_pixel) < most, (mode, out.stdout)


def test_a_command_that_hands_parsed_options_to_workers_runs(tmp_path: Path) -> None:
    """jsonargparse's range-checked numbers are its own classes, which pickle cannot send to a worker process:
    the CLI hands commands Python's own types (dataset fixture writes its segments in a pool)."""
    assert main(["dataset", "fixture", "--out", str(tmp_path / "fx"), "--train-segments", "2",
                 "--test-segments", "1"]) == 0
    assert len(list((tmp_path / "fx" / "train").iterdir())) == 2


def test_a_config_nested_without_bound_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    deep = tmp_path / "deep.yaml"
    deep.write_text("optim:\n  lr: " + "[" * 100_000 + "]" * 100_000 + "\n")
    assert main(["train", "--config", str(deep), "--print-config"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nested too deep to read" in err, err[:2000]
