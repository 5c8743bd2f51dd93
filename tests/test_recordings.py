"""Recorded drives: a simulated drive written as a ROS 2 bag (MCAP and SQLite), a ROS 1 bag, a CSV and a GPX
track reads back as the simulator drove it; broken recordings end in one clear line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tridentnet.cli import main
from tridentnet.drive.config import DriveConfig
from tridentnet.drive.simulator import Drive, simulate
from tridentnet.errors import TridentError
from tridentnet.osm.ingest import RoadMap, read_map
from tridentnet.osm.planner import Planner
from tridentnet.osm.town import TownConfig, write_town
from tridentnet.recordings import from_drive, read_recording, utm_crs
from tridentnet.recordings.ros import write_bag
from tridentnet.recordings.tables import write_csv, write_gpx
from tridentnet.world.render import build_world


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> tuple[RoadMap, Drive]:
    folder = tmp_path_factory.mktemp("town")
    write_town(folder / "town.osm", TownConfig(blocks_x=3, blocks_y=3, seed=0))
    road_map = read_map(folder / "town.osm")
    ids = sorted(road_map.xy)
    route = Planner(road_map).route(ids[0], ids[-1])
    return road_map, simulate(road_map, build_world(road_map), route, DriveConfig(), seed=1)


@pytest.fixture(scope="module")
def written(drive: tuple[RoadMap, Drive], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    road_map, d = drive
    folder = tmp_path_factory.mktemp("recordings")
    rec = from_drive(d, road_map.frame, "d0")
    write_bag(folder / "mcap", rec)
    write_bag(folder / "sqlite", rec, storage="sqlite3")
    write_bag(folder / "ros1.bag", rec, ros1=True)
    write_csv(folder / "drive.csv", rec)
    write_gpx(folder / "drive.gpx", rec)
    return {"mcap": folder / "mcap", "mcap file": folder / "mcap" / "mcap.mcap", "sqlite": folder / "sqlite",
            "ros1": folder / "ros1.bag", "csv": folder / "drive.csv", "gpx": folder / "drive.gpx"}


def _wrapped(a: np.ndarray) -> np.ndarray:
    return np.abs(np.angle(np.exp(1j * a)))


@pytest.mark.parametrize("kind", ["mcap", "mcap file", "sqlite", "ros1", "csv", "gpx"])
def test_a_recording_reads_back_as_the_simulator_drove(drive, written, kind: str) -> None:  # type: ignore[no-untyped-def]
    road_map, d = drive
    crs = utm_crs(road_map.frame.lat0, road_map.frame.lon0)
    rec = read_recording(written[kind], crs=crs)
    frame = road_map.frame
    assert len(rec.gps) == len(d.time)
    np.testing.assert_allclose(rec.gps.t - rec.gps.t[0], d.time, atol=1e-6)  # bags keep nanoseconds
    assert np.abs(rec.gps_in(frame) - d.gps).max() < 1e-6  # metres, through lat/lon
    if kind == "gpx":  # fixes only
        assert not len(rec.pose) and not len(rec.imu)
        return
    assert rec.crs == crs == "EPSG:32632"  # the town lies at 47 N, 8 E: UTM 32N
    poses = rec.poses_in(frame)  # through UTM and back, with the grid convergence
    assert np.abs(poses[:, :2] - d.localisation[:, :2]).max() < 1e-6
    assert _wrapped(poses[:, 2] - d.localisation[:, 2]).max() < 1e-9
    assert _wrapped(rec.imu.values[:, 0] - d.imu_heading).max() < 1e-6
    np.testing.assert_allclose(rec.speed.values[:, 0], d.speed, atol=1e-9)


def test_poses_in_utm_are_utm(drive) -> None:  # type: ignore[no-untyped-def]
    """An independent check of the CRS step: pyproj's own lat/lon of a written pose is the map frame's."""
    from pyproj import Transformer

    road_map, d = drive
    rec = from_drive(d, road_map.frame, "d0")
    lon, lat = Transformer.from_crs(rec.crs, "EPSG:4326", always_xy=True).transform(*rec.pose.values[0, :2])
    want_lat, want_lon = road_map.frame.to_latlon(d.localisation[0, :2])
    assert abs(lat - want_lat) < 1e-9 and abs(lon - want_lon) < 1e-9


def test_drive_info_lists_the_streams(written, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    assert main(["drive", "info", str(written["ros1"]), "--crs", "EPSG:32632"]) == 0
    out = capsys.readouterr().out
    assert "gps       391 messages,  10.00 Hz from /gps/fix" in out and "poses in EPSG:32632" in out


def test_a_missing_topic_lists_the_bags_topics(written, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    assert main(["drive", "info", str(written["mcap"]), "--topics", "gps=/fix"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no topic '/fix' for gps; the bag has: /gps/fix (sensor_msgs/msg/NavSatFix)" in err


def test_a_truncated_bag_is_one_line(written, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    cut = tmp_path / "cut.bag"
    cut.write_bytes(written["ros1"].read_bytes()[:3000])
    assert main(["drive", "info", str(cut)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "not a readable bag" in err


def _csv(path: Path, rows: list[str]) -> Path:
    path.write_text("time,lat,lon\n" + "\n".join(rows) + "\n")
    return path


def test_broken_csvs_are_refused_by_name(tmp_path: Path) -> None:
    with pytest.raises(TridentError, match=r"gps \(columns lat, lon\): timestamps not increasing at message 2"):
        read_recording(_csv(tmp_path / "a.csv", ["0.0,60.1,24.9", "0.1,60.1,24.9", "0.05,60.1,24.9"]))
    with pytest.raises(TridentError, match=r"row 3, column 'lat': 'nan' is not finite"):
        read_recording(_csv(tmp_path / "b.csv", ["0.0,60.1,24.9", "0.1,nan,24.9"]))
    with pytest.raises(TridentError, match=r"latitude/longitude out of range"):
        read_recording(_csv(tmp_path / "c.csv", ["0.0,160.1,24.9"]))
    (tmp_path / "d.csv").write_text("t,latitude,longitude\n0,60.1,24.9\n")
    with pytest.raises(TridentError, match=r"no 'time' column"):
        read_recording(tmp_path / "d.csv")
    rec = read_recording(tmp_path / "d.csv", columns={"time": "t", "lat": "latitude", "lon": "longitude"})
    assert rec.gps.values[0, :2].tolist() == [60.1, 24.9]


def test_a_nan_fix_in_a_bag_is_refused(drive, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    road_map, d = drive
    rec = from_drive(d, road_map.frame, "d0")
    rec.gps.values[5, 0] = np.nan  # a receiver that says FIX and gives NaN
    write_bag(tmp_path / "nan", rec)
    with pytest.raises(TridentError, match=r"gps \(/gps/fix\): message 5 at .* is not finite"):
        read_recording(tmp_path / "nan")


def test_map_matching_follows_the_route_driven(drive) -> None:  # type: ignore[no-untyped-def]
    """On a simulated drive (GPS noise 1 m, correlated) nearly every fix lands on the route's own directed
    edges: the right roads, in the direction driven."""
    from tridentnet.recordings.matching import Matcher

    road_map, d = drive
    ids = sorted(road_map.xy)
    route = Planner(road_map).route(ids[0], ids[-1])
    route_edges = set(zip(route.nodes[:-1], route.nodes[1:], strict=True))
    match = Matcher(road_map).match(d.gps)
    on_route = np.mean([e in route_edges for e in match.edges])
    assert on_route > 0.97 and len(match.chains) == 1 and not match.dropped


def test_map_matching_drops_what_no_road_explains(drive) -> None:  # type: ignore[no-untyped-def]
    """A fix 2.8 km off every road is dropped and counted, not forced onto a street; the chain goes on."""
    from tridentnet.recordings.matching import Matcher

    road_map, d = drive
    fixes = d.gps[:60].copy()
    fixes[30] += np.array([2000.0, 2000.0])
    match = Matcher(road_map).match(fixes)
    assert match.edges[30] is None and match.dropped == {"no road within the radius": 1}
    assert match.matched.sum() == 59 and np.isnan(match.offsets[30])
    assert match.chains == [(0, 30), (31, 60)]
