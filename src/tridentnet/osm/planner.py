"""The GPS route planner: Dijkstra's shortest path on the drivable graph between lat/lon points or node ids."""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

from tridentnet.errors import TridentError
from tridentnet.osm.ingest import RoadMap

MAX_SNAP_M = 50.0  # a lat/lon further than this from every road is 'off the map'


@dataclass
class Route:
    nodes: list[int]  # OSM node ids, start first
    xy: np.ndarray  # (N, 2) metres
    length: float  # metres


class Planner:
    def __init__(self, road_map: RoadMap) -> None:
        self.map = road_map
        self.ids = np.array(sorted(road_map.xy))
        self.tree = cKDTree(np.stack([road_map.xy[i] for i in self.ids]))

    def nearest_node(self, lat: float, lon: float) -> int:
        """The drivable node nearest a lat/lon; an error when it is off the map."""
        xy = self.map.frame.to_xy(np.array(lat), np.array(lon))
        dist, index = self.tree.query(xy)
        if dist > MAX_SNAP_M:
            raise TridentError(f"({lat:.6f}, {lon:.6f}) is {dist:.0f} m from the nearest road: off the map")
        return int(self.ids[index])

    def _node(self, point: int | tuple[float, float]) -> int:
        if isinstance(point, tuple):
            return self.nearest_node(*point)
        if point not in self.map.graph:
            raise TridentError(f"node {point} is not on a drivable road of this map")
        return int(point)

    def route(self, start: int | tuple[float, float], goal: int | tuple[float, float]) -> Route:
        """Shortest drivable route from start to goal (node ids or (lat, lon))."""
        a, b = self._node(start), self._node(goal)
        try:
            nodes = nx.dijkstra_path(self.map.graph, a, b, weight="length")
        except nx.NetworkXNoPath as err:
            raise TridentError(f"no drivable route from node {a} to node {b}: the destination is unreachable") from err
        xy = self.map.node_xy(nodes)
        length = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(nodes) > 1 else 0.0
        return Route(nodes=nodes, xy=xy, length=length)
