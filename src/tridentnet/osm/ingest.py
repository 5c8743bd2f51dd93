"""Read an OSM file (.osm, .osm.bz2, .osm.pbf) with pyosmium into a :class:`RoadMap`.

Kept: the drivable road graph (motorway ... service and their links; ``oneway`` respected; ``area=yes`` and
``access=no|private`` left out), node features (stop signs, traffic signals, crossings on nodes and where a
``footway=crossing`` way meets a road), lane counts, sidewalks and vegetation polygons, all in a local metric
frame with lat/lon kept.
"""

from __future__ import annotations

import hashlib
from array import array
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
import osmium

from tridentnet.errors import TridentError
from tridentnet.osm.projection import LocalFrame

DRIVABLE = ("motorway", "trunk", "primary", "secondary", "tertiary", "unclassified", "residential", "service")
DRIVABLE_HIGHWAYS = frozenset(DRIVABLE + tuple(f"{h}_link" for h in DRIVABLE[:5]))
# lanes per direction-agnostic road when OSM has no lanes=* tag
DEFAULT_LANES = {"motorway": 4, "trunk": 4, "primary": 4, "secondary": 2, "tertiary": 2, "unclassified": 2,
                 "residential": 2, "service": 1}
URBAN = frozenset({"primary", "secondary", "tertiary", "unclassified", "residential", "trunk"})
VEGETATION = {"landuse": {"grass", "forest", "meadow", "village_green", "recreation_ground", "flowerbed",
                          "allotments", "orchard", "cemetery"},
              "natural": {"wood", "scrub", "grassland", "heath", "tree_row"},
              "leisure": {"park", "garden", "pitch", "golf_course", "nature_reserve"}}
FEATURE_STOP, FEATURE_SIGNAL, FEATURE_CROSSING = "stop", "traffic_signals", "crossing"


@dataclass
class Way:
    id: int
    nodes: list[int]
    highway: str
    lanes: int
    oneway: int  # 0 both ways, 1 forward, -1 backward
    sidewalk: bool


@dataclass
class RoadMap:
    """A map in its local metric frame. ``graph`` is directed: one edge per allowed direction."""

    source: str
    sha256: str
    frame: LocalFrame
    graph: nx.DiGraph
    ways: list[Way]
    xy: dict[int, np.ndarray]  # every drivable node: (2,) metres
    latlon: dict[int, tuple[float, float]]
    features: dict[int, set[str]]  # drivable node -> {stop, traffic_signals, crossing}
    sidewalks: list[np.ndarray] = field(default_factory=list)  # footway=sidewalk polylines (N, 2)
    vegetation: list[np.ndarray] = field(default_factory=list)  # polygons (N, 2)
    counts: dict[str, int] = field(default_factory=dict)  # tags counted over the whole file

    @cached_property
    def way_by_id(self) -> dict[int, Way]:
        return {w.id: w for w in self.ways}

    @cached_property
    def undirected(self) -> nx.Graph:
        """The road graph without directions: one edge per road segment."""
        return nx.Graph(self.graph.to_undirected())

    @cached_property
    def degree(self) -> dict[int, int]:
        """Road segments meeting at each node: 1 dead end, 3 three-way, 4+ four-way junction."""
        return dict(self.undirected.degree())

    def node_xy(self, ids: list[int]) -> np.ndarray:
        return np.stack([self.xy[i] for i in ids])

    def stub_length(self, node: int) -> float:
        """Metres from a dead end along its road to the first node that is not a plain bend (degree != 2)."""
        graph, length, previous, current = self.undirected, 0.0, None, node
        while True:
            ahead = [n for n in graph.neighbors(current) if n != previous]
            if not ahead:
                return length
            nxt = ahead[0]
            length += float(np.linalg.norm(self.xy[nxt] - self.xy[current]))
            if self.degree[nxt] != 2 or nxt == node:
                return length
            previous, current = current, nxt

    def turning_places(self, min_stub_m: float = 30.0, edge_margin_m: float = 30.0) -> list[int]:
        """Dead ends where a car can turn round: the road leading there is at least ``min_stub_m`` long (a
        shorter stub is a driveway or a mapping artefact beside the road) and the node is not within
        ``edge_margin_m`` of the map's edge (where the extract cut a road that goes on)."""
        lo, hi = self.bounds()
        places = []
        for node, d in self.degree.items():
            xy = self.xy[node]
            inside = bool(((xy - lo) > edge_margin_m).all() and ((hi - xy) > edge_margin_m).all())
            if d == 1 and inside and self.stub_length(node) >= min_stub_m:
                places.append(node)
        return sorted(places)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.stack(list(self.xy.values()))
        return pts.min(0), pts.max(0)


MAX_LANES = 8  # a lanes=* beyond this (1e9, inf: tagging errors) is read as this many


def _lanes(tags: dict[str, str], highway: str) -> int:
    base = highway.removesuffix("_link")
    try:
        value = float(tags.get("lanes", "").split(";")[0])
        if value == value:  # not NaN; inf and huge values are clamped
            return int(min(max(1.0, value), MAX_LANES))
    except ValueError:
        pass
    return 1 if highway.endswith("_link") else DEFAULT_LANES.get(base, 2)


def _oneway(tags: dict[str, str], highway: str) -> int:
    value = tags.get("oneway", "")
    if value in ("yes", "true", "1"):
        return 1
    if value in ("-1", "reverse"):
        return -1
    if value in ("no", "false", "0"):
        return 0
    return 1 if highway in ("motorway", "motorway_link") or tags.get("junction") == "roundabout" else 0


class _Reader:
    def __init__(self) -> None:
        self.node_tags: dict[int, set[str]] = {}
        self.locations: dict[int, tuple[float, float]] = {}
        self.ways: list[Way] = []
        self.crossing_ways: list[list[int]] = []
        self.sidewalk_ways: list[list[tuple[float, float]]] = []
        self.vegetation: list[list[tuple[float, float]]] = []
        self.counts = {"file_nodes": 0, "file_ways": 0, "traffic_signals": 0, "stops": 0, "crossings": 0}
        self.node_ids = array("q")  # every node id, to find duplicates (8 bytes a node)
        self.bad_location: tuple[int, str] | None = None  # the first node outside +-90 / +-180 degrees

    def node(self, n: osmium.osm.Node) -> None:
        self.counts["file_nodes"] += 1
        self.node_ids.append(n.id)
        if self.bad_location is None and not n.location.valid():
            where = n.location
            self.bad_location = (n.id, f"lat {where.lat_without_check():.7f}, lon {where.lon_without_check():.7f}")
        tags = n.tags
        highway = tags.get("highway", "")
        feats = set()
        if highway == "stop":
            feats.add(FEATURE_STOP)
            self.counts["stops"] += 1
        elif highway == "traffic_signals":
            feats.add(FEATURE_SIGNAL)
            self.counts["traffic_signals"] += 1
        if highway == "crossing":
            self.counts["crossings"] += 1  # the count map info reports: highway=crossing nodes
        if highway == "crossing" or ("crossing" in tags and not highway):
            feats.add(FEATURE_CROSSING)
        if feats:
            self.node_tags[n.id] = feats

    def way(self, w: osmium.osm.Way) -> None:
        self.counts["file_ways"] += 1
        tags = {t.k: t.v for t in w.tags}
        refs = [n.ref for n in w.nodes]
        highway = tags.get("highway", "")
        if highway in DRIVABLE_HIGHWAYS and tags.get("area") != "yes" and tags.get("access") not in ("no", "private"):
            for n in w.nodes:
                if n.location.valid():
                    self.locations[n.ref] = (n.location.lat, n.location.lon)
            refs = [r for r in refs if r in self.locations]
            if len(refs) >= 2:
                tag = tags.get("sidewalk", "")
                sidewalk = tag not in ("no", "none", "separate") if tag else highway.removesuffix("_link") in URBAN
                self.ways.append(Way(w.id, refs, highway, _lanes(tags, highway), _oneway(tags, highway), sidewalk))
            return
        coords = [(n.location.lat, n.location.lon) for n in w.nodes if n.location.valid()]
        if tags.get("footway") == "crossing" or (highway == "footway" and "crossing" in tags):
            self.crossing_ways.append(refs)
        elif tags.get("footway") == "sidewalk" and len(coords) >= 2:
            self.sidewalk_ways.append(coords)
        elif w.is_closed() and len(coords) >= 4 and any(tags.get(k) in v for k, v in VEGETATION.items()):
            self.vegetation.append(coords)


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def read_map(path: str | Path) -> RoadMap:
    """The road map of an OSM file; a clear error for a missing or unreadable file or one with no roads."""
    path = Path(path)
    if not path.is_file():
        raise TridentError(f"{path}: no such map file")
    if not any(path.name.endswith(s) for s in (".osm", ".osm.bz2", ".osm.gz", ".osm.pbf", ".pbf", ".xml")):
        raise TridentError(f"{path}: expected an .osm, .osm.bz2 or .osm.pbf file")
    reader = _Reader()
    try:
        for obj in osmium.FileProcessor(str(path)).with_locations():
            if isinstance(obj, osmium.osm.Node):
                reader.node(obj)
            elif isinstance(obj, osmium.osm.Way):
                reader.way(obj)
    except (RuntimeError, ValueError, osmium.InvalidLocationError) as err:  # libosmium's parse errors
        raise TridentError(f"{path}: not a readable OSM file ({type(err).__name__}: {str(err)[:200]})") from err
    if reader.bad_location is not None:
        node, where = reader.bad_location
        raise TridentError(f"{path}: node {node} lies outside lat -90..90 / lon -180..180 ({where})")
    ids = np.frombuffer(reader.node_ids, np.int64)
    if len(ids) and not (np.diff(ids) > 0).all():  # unsorted files are legal: check properly
        unique, counts = np.unique(ids, return_counts=True)
        if (counts > 1).any():
            raise TridentError(f"{path}: node id {int(unique[counts > 1][0])} appears {int(counts.max())} times; "
                               "an OSM file names each node once")
    if not reader.ways:
        raise TridentError(f"{path}: no drivable roads in this map")
    return _build(path, reader)


def _build(path: Path, reader: _Reader) -> RoadMap:
    lats = np.array([ll[0] for ll in reader.locations.values()])
    lons = np.array([ll[1] for ll in reader.locations.values()])
    frame = LocalFrame(float((lats.min() + lats.max()) / 2), float((lons.min() + lons.max()) / 2))
    used = {n for w in reader.ways for n in w.nodes}
    ids = sorted(used)
    pts = frame.to_xy(np.array([reader.locations[i][0] for i in ids]), np.array([reader.locations[i][1] for i in ids]))
    xy = {i: p for i, p in zip(ids, pts, strict=True)}
    graph = nx.DiGraph()
    for i in ids:
        graph.add_node(i, x=float(xy[i][0]), y=float(xy[i][1]))
    for way in reader.ways:
        for a, b in zip(way.nodes[:-1], way.nodes[1:], strict=True):
            if a == b:
                continue
            length = float(np.linalg.norm(xy[b] - xy[a]))
            attrs = {"length": length, "way": way.id, "highway": way.highway, "lanes": way.lanes}
            if way.oneway >= 0:
                graph.add_edge(a, b, **attrs)
            if way.oneway <= 0:
                graph.add_edge(b, a, **attrs)
    features = {n: set(f) for n, f in reader.node_tags.items() if n in used}
    for refs in reader.crossing_ways:  # a footway=crossing way meets the road at a shared node
        for r in refs:
            if r in used:
                features.setdefault(r, set()).add(FEATURE_CROSSING)
    undirected = nx.Graph(graph.to_undirected())
    road_km = sum(d["length"] for _, _, d in undirected.edges(data=True)) / 1000.0
    counts: dict[str, Any] = dict(reader.counts)
    counts.update({
        "nodes": graph.number_of_nodes(),
        "edges": undirected.number_of_edges(),
        "drivable_ways": len(reader.ways),
        "connected_components": nx.number_weakly_connected_components(graph),
        "road_km": round(road_km, 3),
        "feature_signals": sum(FEATURE_SIGNAL in f for f in features.values()),
        "feature_stops": sum(FEATURE_STOP in f for f in features.values()),
        "feature_crossings": sum(FEATURE_CROSSING in f for f in features.values()),
        "sidewalk_ways": len(reader.sidewalk_ways),
        "vegetation_polygons": len(reader.vegetation),
    })
    def project(coords: list[tuple[float, float]]) -> np.ndarray:
        arr = np.array(coords)
        return frame.to_xy(arr[:, 0], arr[:, 1])

    return RoadMap(
        source=str(path), sha256=file_sha256(path), frame=frame, graph=graph, ways=reader.ways, xy=xy,
        latlon={i: reader.locations[i] for i in ids}, features=features,
        sidewalks=[project(c) for c in reader.sidewalk_ways], vegetation=[project(c) for c in reader.vegetation],
        counts=counts,
    )


def map_summary(road_map: RoadMap) -> dict[str, Any]:
    c = road_map.counts
    lo, hi = road_map.bounds()
    return {
        "source": road_map.source,
        "sha256": road_map.sha256,
        "nodes": c["nodes"],
        "edges": c["edges"],
        "drivable_ways": c["drivable_ways"],
        "road_km": c["road_km"],
        "traffic_signals": c["traffic_signals"],
        "stops": c["stops"],
        "crossings": c["crossings"],
        "connected_components": c["connected_components"],
        "features_on_roads": {"traffic_signals": c["feature_signals"], "stops": c["feature_stops"],
                              "crossings": c["feature_crossings"]},
        "sidewalk_ways": c["sidewalk_ways"],
        "vegetation_polygons": c["vegetation_polygons"],
        "extent_m": [round(float(v), 1) for v in (hi - lo)],
        "origin_latlon": [road_map.frame.lat0, road_map.frame.lon0],
    }
