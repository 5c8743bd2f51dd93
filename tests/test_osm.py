"""OSM ingestion and the route planner, on a hand-written OSM XML fixture and the embedded Helsinki map."""

from __future__ import annotations

import bz2
import json
from pathlib import Path

import numpy as np
import pytest

from tridentnet import TridentError
from tridentnet.cli import main
from tridentnet.maps import EMBEDDED
from tridentnet.osm.ingest import FEATURE_CROSSING, FEATURE_SIGNAL, FEATURE_STOP, map_summary, read_map
from tridentnet.osm.planner import Planner
from tridentnet.osm.town import TownConfig, write_town

SMALL = Path(__file__).parent / "fixtures" / "small.osm"


@pytest.fixture(scope="module")
def small():  # type: ignore[no-untyped-def]
    return read_map(SMALL)


def test_drivable_graph_and_tags(small) -> None:  # type: ignore[no-untyped-def]
    assert set(small.graph.nodes) == {1, 7, 2, 3, 4, 10, 11}  # private and area=yes roads left out
    assert small.graph.has_edge(2, 4) and not small.graph.has_edge(4, 2)  # oneway=yes
    assert small.graph.has_edge(1, 7) and small.graph.has_edge(7, 1)
    lanes = {w.id: w.lanes for w in small.ways}
    assert lanes[101] == 3 and lanes[100] == 2  # tagged, and the residential default
    assert small.features[2] == {FEATURE_SIGNAL} and small.features[3] == {FEATURE_STOP}
    assert small.features[7] == {FEATURE_CROSSING}
    assert small.features[1] == {FEATURE_CROSSING}  # where a footway=crossing way meets the road
    summary = map_summary(small)
    assert summary["traffic_signals"] == 1 and summary["stops"] == 1 and summary["crossings"] == 1
    assert summary["drivable_ways"] == 3 and summary["connected_components"] == 2
    assert summary["vegetation_polygons"] == 1
    # local metric frame: 0.001 degrees of longitude at 60 N is about 55.8 m
    assert abs(np.linalg.norm(small.xy[7] - small.xy[1]) - 55.8) < 0.5
    assert small.latlon[4] == pytest.approx((60.001, 25.002))


def test_compressed_files_read_the_same(small, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    packed = tmp_path / "small.osm.bz2"
    packed.write_bytes(bz2.compress(SMALL.read_bytes()))
    again = read_map(packed)
    assert set(again.graph.edges) == set(small.graph.edges)


def test_planner_routes_and_errors(small) -> None:  # type: ignore[no-untyped-def]
    planner = Planner(small)
    route = planner.route(1, 4)
    assert route.nodes == [1, 7, 2, 4]
    assert route.length == pytest.approx(2 * 55.8 + 111.2, abs=1.0)
    assert planner.route((60.00001, 25.00001), (60.001, 25.00199)).nodes == [1, 7, 2, 4]  # snapped lat/lon
    with pytest.raises(TridentError, match="unreachable"):
        planner.route(4, 1)  # against the one-way street
    with pytest.raises(TridentError, match="unreachable"):
        planner.route(1, 10)  # the island
    with pytest.raises(TridentError, match="off the map"):
        planner.route((60.0, 25.0), (61.0, 25.0))
    with pytest.raises(TridentError, match="not on a drivable road"):
        planner.route(1, 5)


def test_map_errors(tmp_path: Path) -> None:
    with pytest.raises(TridentError, match="no such map"):
        read_map(tmp_path / "missing.osm")
    bad = tmp_path / "bad.osm"
    bad.write_text("<osm><node id='1' lat='x'")
    with pytest.raises(TridentError):
        read_map(bad)
    empty = tmp_path / "empty.osm"
    empty.write_text("<?xml version='1.0'?><osm version='0.6'><node id='1' version='1' lat='1' lon='1'/></osm>")
    with pytest.raises(TridentError, match="no drivable roads"):
        read_map(empty)


def test_helsinki_counts(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["map", "info", "helsinki", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["traffic_signals"] == 135 and info["crossings"] == 620 and info["stops"] == 0
    assert info["nodes"] == 2038 and info["edges"] == 2133 and info["connected_components"] == 6
    assert abs(info["road_km"] - 30.9) < 0.05
    assert EMBEDDED["helsinki"].with_name("NOTICE.md").read_text().count("ODbL") >= 1


def test_town_has_known_answers(tmp_path: Path) -> None:
    path = tmp_path / "town.osm"
    wrote = write_town(path, TownConfig(blocks_x=4, blocks_y=4, seed=3))
    road_map = read_map(path)
    summary = map_summary(road_map)
    assert summary["stops"] == wrote["stops"] > 0
    assert summary["traffic_signals"] == wrote["traffic_signals"] > 0
    assert summary["crossings"] == wrote["crossings"] > 0
    assert summary["connected_components"] == 1
    degrees = [d for _, d in road_map.graph.to_undirected().degree()]
    assert 3 in degrees and 4 in degrees and 1 in degrees  # three-, four-way junctions and dead ends
    assert max(w.lanes for w in road_map.ways) == 4


def test_turning_places_are_long_dead_ends_away_from_the_edge(tmp_path: Path) -> None:
    """Hand-made map: a 200 m east-west road turning north at its east end, a 12 m driveway and a 40 m
    cul-de-sac off it. Only the cul-de-sac's end is a turning place: the driveway is too short, the road's two
    ends lie on the map's edge."""
    lat0, lon0, m_per_deg = 60.17, 24.94, 111_320.0

    def node(i: int, x: float, y: float) -> str:
        lon = lon0 + x / (m_per_deg * np.cos(np.radians(lat0)))
        return f'<node id="{i}" lat="{lat0 + y / m_per_deg:.8f}" lon="{lon:.8f}"/>'

    nodes = [node(1, 0, 0), node(2, 60, 0), node(3, 140, 0), node(4, 200, 0), node(5, 60, -12),
             node(6, 140, 20), node(7, 140, 40), node(8, 200, 100)]
    ways = ['<way id="10"><nd ref="1"/><nd ref="2"/><nd ref="3"/><nd ref="4"/><nd ref="8"/>'
            '<tag k="highway" v="residential"/></way>',
            '<way id="11"><nd ref="2"/><nd ref="5"/><tag k="highway" v="service"/></way>',
            '<way id="12"><nd ref="3"/><nd ref="6"/><nd ref="7"/><tag k="highway" v="residential"/></way>']
    path = tmp_path / "cul-de-sac.osm"
    path.write_text(f'<osm version="0.6">{"".join(nodes)}{"".join(ways)}</osm>')
    road_map = read_map(path)
    assert road_map.stub_length(5) == pytest.approx(12.0, abs=0.1)
    assert road_map.stub_length(7) == pytest.approx(40.0, abs=0.1)  # through the bend at node 6
    assert road_map.turning_places(edge_margin_m=10.0) == [7]
