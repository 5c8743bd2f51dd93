"""Recordings as tables: a CSV with a documented header, and GPX tracks (``gpxpy``).

CSV: one row per message, a header line, comma-separated; a stream is read from the rows where its columns
are filled (so streams may have different rates):

=============  ==========================================================================================
column         meaning
=============  ==========================================================================================
``time``       seconds (any origin; UNIX time is fine)
``lat, lon``   a GPS fix, degrees (WGS 84); ``gps_std`` its horizontal standard deviation, metres
``x, y, yaw``  a localisation pose in the CRS given with ``--crs`` (metres), yaw in radians from east,
               counter-clockwise (ENU, as ROS)
``imu_yaw``    the IMU's heading, radians, ENU; ``yaw_rate`` its rate, rad/s
``speed``      m/s
=============  ==========================================================================================

Other headers are mapped with ``columns={"time": "t", "lat": "latitude", ...}`` (``--columns
time=t,lat=latitude``). GPX: every track point with a time is a fix; GPX 1.0's ``speed`` and ``course``
(degrees clockwise from north) are read where present.
"""

from __future__ import annotations

import array
import csv
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from tridentnet.errors import Option, TridentError
from tridentnet.files import write_atomic
from tridentnet.recordings.recording import Recording, Stream, empty

COLUMNS = ("time", "lat", "lon", "gps_std", "x", "y", "yaw", "imu_yaw", "yaw_rate", "speed")
MAX_CSV_BYTES = 2 * 1024 ** 3
MAX_HEADER_CHARS = 64 * 1024


def _header_index(header: list[str], path: Path) -> dict[str, int]:
    """Each column name's position; a name given twice is refused (which of the two is meant cannot be told)."""
    index: dict[str, int] = {}
    for i, name in enumerate(header):
        if name in index and name:
            raise TridentError(f"{path}: column {name!r} appears twice in the header (columns {index[name] + 1} "
                               f"and {i + 1})")
        index.setdefault(name, i)
    return index


def _float(text: str, row: int, column: str, path: Path) -> float:
    if text.strip() == "":
        return np.nan
    try:
        value = float(text)
    except ValueError:
        raise TridentError(f"{path}: row {row}, column {column!r}: not a number: {text[:40]!r}") from None
    if not np.isfinite(value):  # an empty cell means "not in this row"; a written NaN is a broken message
        raise TridentError(f"{path}: row {row}, column {column!r}: {text.strip()!r} is not finite (leave the cell "
                           "empty where a stream has no message)")
    return value


def read_csv(path: str | Path, *, columns: Mapping[str, str] | None = None, crs: str | None = None,
             name: str | None = None) -> Recording:
    path = Path(path)
    mapping = {c: c for c in COLUMNS}
    for key, theirs in (columns or {}).items():
        if key not in COLUMNS:
            raise TridentError(f"columns: unknown column {key!r}; the columns are {', '.join(COLUMNS)}")
        mapping[key] = theirs
    try:
        if path.stat().st_size > MAX_CSV_BYTES:
            raise TridentError(f"{path}: larger than {MAX_CSV_BYTES // 1024 ** 3} GB")
        with path.open(newline="", encoding="utf-8-sig") as f:  # a byte-order mark, as spreadsheets write, is skipped
            line = f.readline(MAX_HEADER_CHARS + 1)
            if len(line) > MAX_HEADER_CHARS:
                raise TridentError(f"{path}: a header line longer than {MAX_HEADER_CHARS:,} characters; expected "
                                   f"a header of column names ({','.join(COLUMNS)})")
            first = next(csv.reader([line]), None)
            if first is None:
                raise TridentError(f"{path}: empty file; expected a header line ({','.join(COLUMNS)})")
            header: list[str] = [h.strip() for h in first]
            index = _header_index(header, path)
            missing = [f"{key}={mapping[key]}" for key in (columns or {}) if mapping[key] not in index]
            if missing:
                raise TridentError(f"{path}: columns {', '.join(missing)}: no such column (the header has: "
                                   f"{', '.join(header)})")
            if mapping["time"] not in index:
                raise TridentError(f"{path}: no {mapping['time']!r} column (the header has: {', '.join(header)}); "
                                   "map yours with ", Option("columns", "time=NAME"))
            reader = csv.reader(f)
            where = {key: index.get(mapping[key]) for key in COLUMNS}
            present = [(key, i) for key, i in where.items() if i is not None]
            data = array.array("d")  # the columns there, row after row: 8 bytes a value, not a Python float's 24+
            for r, row in enumerate(reader, start=2):
                if not row:
                    continue
                data.extend(_float(row[i], r, key, path) if i < len(row) else np.nan for key, i in present)
    except (OSError, UnicodeDecodeError) as err:
        raise TridentError(f"{path}: cannot read it as CSV ({type(err).__name__})") from None
    except csv.Error as err:
        raise TridentError(f"{path}: malformed CSV ({err})") from None
    table = np.frombuffer(data, np.float64).reshape(-1, len(present))
    rows = np.full(len(table), np.nan)
    col = {key: rows for key in COLUMNS} | {key: table[:, j] for j, (key, _) in enumerate(present)}

    def stream(keys: tuple[str, ...], required: int, source: str) -> Stream:
        """Rows where the first ``required`` of ``keys`` are all filled."""
        if any(where[k] is None for k in keys[:required]):
            return empty(len(keys), "")
        filled = np.isfinite(np.stack([col[k] for k in keys[:required]], 1)).all(1)
        return Stream(col["time"][filled], np.stack([col[k][filled] for k in keys], 1), source)

    gps = stream(("lat", "lon", "gps_std"), 2, "columns lat, lon")
    pose = stream(("x", "y", "yaw"), 3, "columns x, y, yaw")
    imu_yaw = stream(("imu_yaw", "yaw_rate"), 1, "columns imu_yaw, yaw_rate")
    imu = imu_yaw if len(imu_yaw) else stream(("yaw_rate", "imu_yaw"), 1, "column yaw_rate")
    if imu is not imu_yaw and len(imu):
        imu = Stream(imu.t, imu.values[:, ::-1], imu.source)  # (yaw, yaw rate)
    speed = stream(("speed",), 1, "column speed")
    return Recording(name or path.stem, gps=gps, pose=pose, imu=imu, speed=speed,
                     crs=crs if len(pose) else None).check()


def write_csv(path: str | Path, recording: Recording, *, force: bool = False) -> None:
    """``recording`` in the documented CSV layout, one row per time of any stream (NaN cells left empty)."""
    times = np.unique(np.concatenate([s.t for s in (recording.gps, recording.pose, recording.imu,
                                                    recording.speed)]))
    table = np.full((len(times), len(COLUMNS)), np.nan)
    table[:, 0] = times
    for stream, keys in ((recording.gps, ("lat", "lon", "gps_std")), (recording.pose, ("x", "y", "yaw")),
                         (recording.imu, ("imu_yaw", "yaw_rate")), (recording.speed, ("speed",))):
        rows = np.searchsorted(times, stream.t)
        for j, key in enumerate(keys):
            table[rows, COLUMNS.index(key)] = stream.values[:, j]

    def write(tmp: Path) -> None:
        with tmp.open("w", newline="", encoding="utf-8") as f:
            out = csv.writer(f)
            out.writerow(COLUMNS)
            for row in table:
                out.writerow(["" if not np.isfinite(v) else repr(float(v)) for v in row])

    write_atomic(path, write, force=force, what="the CSV recording")


def read_gpx(path: str | Path, *, name: str | None = None, fix_rate: float | None = None) -> Recording:
    """A GPX track's points as GPS fixes (their speed and course where given). ``fix_rate`` (Hz): the points
    timed by their order at this rate instead of by their own times (a track saved without a clock, whose
    points all share one time; sound only where the receiver logged at a steady rate)."""
    import gpxpy
    import gpxpy.gpx

    path = Path(path)
    try:
        gpx = gpxpy.parse(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise TridentError(f"{path}: cannot read it ({type(err).__name__})") from None
    except gpxpy.gpx.GPXException as err:
        raise TridentError(f"{path}: not a GPX file ({str(err).splitlines()[0][:120]})") from None
    points = [p for track in gpx.tracks for seg in track.segments for p in seg.points]
    timed = [p for p in points if p.time is not None]  # each with its time: the checks below are for mypy
    if not timed:
        raise TridentError(f"{path}: no track point with a time ({len(points)} points)")
    t = np.array([p.time.timestamp() for p in timed if p.time is not None])
    if fix_rate is not None:
        if not (math.isfinite(fix_rate) and fix_rate > 0):
            raise TridentError(f"fix_rate: expected a positive rate in Hz, not {fix_rate!r}")
        t = t[0] + np.arange(len(t)) / fix_rate
    elif len(t) > 2 and np.ptp(t) == 0:
        raise TridentError(f"{path}: all {len(t)} track points share one time ({timed[0].time}): a track saved "
                           "without its clock; if its receiver logged at a steady rate, give it (",
                           Option("fix_rate", "HZ"), ", e.g. 1) and the points are timed in order")
    gps = Stream(t, np.array([[p.latitude, p.longitude, np.nan] for p in timed], np.float64), "track points")
    speeds = [(tt, p.speed) for tt, p in zip(t, timed, strict=True) if p.speed is not None]
    speed = Stream(np.array([s[0] for s in speeds]), np.array([[s[1]] for s in speeds], np.float64).reshape(-1, 1),
                   "speed") if speeds else empty(1)
    courses = [(tt, p.course) for tt, p in zip(t, timed, strict=True) if getattr(p, "course", None) is not None]
    imu = Stream(np.array([c[0] for c in courses]),  # a course (clockwise from north) as an ENU yaw
                 np.array([[np.radians(90.0 - float(c[1] or 0.0)), np.nan] for c in courses],
                          np.float64).reshape(-1, 2),
                 "course") if courses else empty(2)
    return Recording(name or path.stem, gps=gps, pose=empty(3), imu=imu, speed=speed).check()


def write_gpx(path: str | Path, recording: Recording, *, force: bool = False) -> None:
    """The GPS fixes as one GPX 1.1 track (times in UTC, seconds since 1970)."""
    import datetime

    import gpxpy.gpx

    gpx = gpxpy.gpx.GPX()
    track = gpxpy.gpx.GPXTrack(name=recording.name)
    segment = gpxpy.gpx.GPXTrackSegment()
    for t, (lat, lon, _) in zip(recording.gps.t, recording.gps.values, strict=True):
        when = datetime.datetime.fromtimestamp(float(t), tz=datetime.UTC)
        segment.points.append(gpxpy.gpx.GPXTrackPoint(float(lat), float(lon), time=when))
    track.segments.append(segment)
    gpx.tracks.append(track)
    write_atomic(path, lambda tmp: tmp.write_text(gpx.to_xml(), encoding="utf-8"), force=force,
                 what="the GPX recording")
