"""Map matching: a GPS trace snapped to the drivable OSM graph, so each fix knows the road it was on.

A hidden Markov model in the manner of Newson & Krumm (2009), decoded by Viterbi, on the directed graph
``osm.ingest`` already builds (one edge per allowed direction, straight between OSM nodes):

- **candidates** of a fix: the edges within ``radius_m``, each with the fix projected onto it;
- **emission**: a Gaussian in the fix's distance to the edge (``sigma_m``, the GPS noise);
- **transition** between candidates of consecutive fixes: exponential in the difference between the distance
  driven along the graph (respecting one-way streets) and the straight distance between the fixes
  (``beta_m``); a step back on the same edge of up to ``backlash_m`` (a stopped car's GPS jitter) is free.

What a real trace does that no road explains is dropped, never forced onto a street: a fix with no edge
within the radius (a parking lot, a way OSM lacks, a jump) is unmatched; where no candidate can be reached from
the previous fix's within ``max_route_factor`` times their distance (a U-turn inside a road, a gap), the chain
breaks and a new one starts. Each unmatched fix is counted with its reason.

Why our own Viterbi and not ``leuvenmapmatching`` or ``mappymatch``: both want their own map structures
(an in-memory map built node by node, or an OSMnx/GeoPandas graph), while the matcher needs no more than the
networkx graph and node positions the rest of the package reads OSM into; 150 lines here keep one map model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import networkx as nx
import numpy as np
from scipy.spatial import cKDTree

from tridentnet.errors import TridentError
from tridentnet.osm.ingest import RoadMap


@dataclass(frozen=True)
class MatchConfig:
    sigma_m: float = 5.0  # GPS noise (the emission's standard deviation)
    radius_m: float = 25.0  # candidate edges within this of a fix
    beta_m: float = 5.0  # the transition's scale: |route distance - straight distance|
    backlash_m: float = 3.0  # a step back on the same edge that is still "standing"
    max_route_factor: float = 4.0  # a transition longer than this x the straight distance (+ 30 m) is impossible
    max_candidates: int = 8


@dataclass
class Match:
    """Per fix: the matched directed edge (u, v) and the distance along it from u, or None."""

    edges: list[tuple[int, int] | None]
    offsets: np.ndarray  # (T,) metres from u; NaN where unmatched
    points: np.ndarray  # (T, 2) the fix projected on its edge; NaN where unmatched
    chains: list[tuple[int, int]]  # [start, end) fix ranges decoded as one drive each
    dropped: dict[str, int] = field(default_factory=dict)

    @property
    def matched(self) -> np.ndarray:
        return np.array([e is not None for e in self.edges])


class Matcher:
    def __init__(self, road_map: RoadMap, config: MatchConfig | None = None) -> None:
        self.map, self.config = road_map, config or MatchConfig()
        edges = list(road_map.graph.edges())
        if not edges:
            raise TridentError("map matching: the map has no drivable edges")
        self.edges = edges
        self.a = np.stack([road_map.xy[u] for u, _ in edges])
        self.b = np.stack([road_map.xy[v] for _, v in edges])
        self.length = np.linalg.norm(self.b - self.a, axis=1)
        # edges found through points along them, every few metres (a long edge's midpoint is far from its ends)
        step = self.config.radius_m / 2
        pieces = [np.linspace(0, 1, max(2, int(np.ceil(n / step)) + 1)) for n in self.length]
        self.sample_edge = np.concatenate([np.full(len(t), i) for i, t in enumerate(pieces)])
        pts = np.concatenate([self.a[i] + t[:, None] * (self.b[i] - self.a[i]) for i, t in enumerate(pieces)])
        self.tree = cKDTree(pts)
        self.reach = step + self.config.radius_m

    def candidates(self, fix: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Edge indices, offsets along them and distances of the edges near ``fix``."""
        near = np.unique(self.sample_edge[self.tree.query_ball_point(fix, self.reach)]).astype(int)
        if not len(near):
            return near, np.zeros(0), np.zeros(0)
        ab = self.b[near] - self.a[near]
        t = np.clip(((fix - self.a[near]) * ab).sum(1) / np.maximum(self.length[near] ** 2, 1e-12), 0.0, 1.0)
        dist = np.linalg.norm(self.a[near] + t[:, None] * ab - fix, axis=1)
        keep = dist <= self.config.radius_m
        near, t, dist = near[keep], t[keep], dist[keep]
        order = np.argsort(dist)[: self.config.max_candidates]
        return near[order], (t * self.length[near])[order], dist[order]

    def _from(self, e1: int, o1: float, limit: float) -> dict[int, float]:
        """Metres driven from (edge e1, offset o1) to each node reachable within ``limit``, via e1's end."""
        _, v1 = self.edges[e1]
        head = self.length[e1] - o1
        if head > limit:
            return {}
        near = nx.single_source_dijkstra_path_length(self.map.graph, v1, cutoff=limit - head, weight="length")
        return {node: head + d for node, d in near.items()}

    def _route_distance(self, e1: int, o1: float, reach: dict[int, float], e2: int, o2: float,
                        limit: float) -> float:
        """Metres driven from (e1, o1) to (e2, o2) along the directed graph (``reach``: ``_from(e1, o1)``);
        inf beyond ``limit``."""
        if e1 == e2 and o2 >= o1 - self.config.backlash_m:
            return abs(o2 - o1)
        u2, _ = self.edges[e2]
        total = reach.get(u2, np.inf) + o2
        return total if total <= limit else np.inf

    def match(self, fixes: np.ndarray) -> Match:
        """Fixes (T, 2) in the map frame -> the most likely edge of each (Viterbi per chain)."""
        t_count = len(fixes)
        edges: list[tuple[int, int] | None] = [None] * t_count
        offsets = np.full(t_count, np.nan)
        points = np.full((t_count, 2), np.nan)
        dropped: dict[str, int] = {}
        chains: list[tuple[int, int]] = []
        cands = [self.candidates(f) for f in fixes]
        i = 0
        while i < t_count:
            if not len(cands[i][0]):
                dropped["no road within the radius"] = dropped.get("no road within the radius", 0) + 1
                i += 1
                continue
            end, path = self._decode(fixes, cands, i)
            for k, c in zip(range(i, end), path, strict=True):
                e = int(cands[k][0][c])
                edges[k] = self.edges[e]
                offsets[k] = cands[k][1][c]
                u = self.a[e]
                points[k] = u + (self.b[e] - u) * (offsets[k] / max(self.length[e], 1e-12))
            chains.append((i, end))
            i = end
        return Match(edges, offsets, points, chains, dropped)

    def _decode(self, fixes: np.ndarray, cands: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                start: int) -> tuple[int, list[int]]:
        """Viterbi from fix ``start`` until the chain breaks; returns (end, chosen candidate per fix)."""
        cfg = self.config
        score = -0.5 * (cands[start][2] / cfg.sigma_m) ** 2  # log emission
        back: list[np.ndarray] = []
        k = start + 1
        while k < len(fixes) and len(cands[k][0]):
            straight = float(np.linalg.norm(fixes[k] - fixes[k - 1]))
            limit = cfg.max_route_factor * straight + 30.0
            (pe, po, _), (ne, no, nd) = cands[k - 1], cands[k]
            trans = np.full((len(pe), len(ne)), -np.inf)
            for a in range(len(pe)):
                if not np.isfinite(score[a]):
                    continue
                reach = self._from(int(pe[a]), float(po[a]), limit)
                for b in range(len(ne)):
                    d = self._route_distance(int(pe[a]), float(po[a]), reach, int(ne[b]), float(no[b]), limit)
                    if np.isfinite(d):
                        trans[a, b] = -abs(d - straight) / cfg.beta_m
            total = score[:, None] + trans  # (previous, next)
            best = total.argmax(0)
            new = total[best, np.arange(len(ne))] - 0.5 * (nd / cfg.sigma_m) ** 2
            if not np.isfinite(new).any():
                break
            back.append(best)
            score = new
            k += 1
        path = [int(np.argmax(score))]
        for best in reversed(back):
            path.append(int(best[path[-1]]))
        return k, path[::-1]
