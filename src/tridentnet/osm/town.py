"""A generated town written as real OSM XML: a street grid with irregular blocks, three- and four-way
junctions, stop-controlled and signal-controlled intersections, crossings, multi-lane arterials, one-way
streets, dead ends and parks. It exercises stop signs, which the embedded Helsinki extract lacks, on a map
whose answers are known (``write_town`` returns what it wrote)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from tridentnet.errors import Option
from tridentnet.files import write_text
from tridentnet.osm.projection import LocalFrame


@dataclass(frozen=True)
class TownConfig:
    blocks_x: int = 6
    blocks_y: int = 6
    block_min: float = 70.0  # metres
    block_max: float = 130.0
    jitter: float = 4.0  # metres of node position noise: blocks are not rectangles
    arterial_every: int = 3  # every third street is a 4-lane arterial
    missing_street_probability: float = 0.12  # grid links left out: three-way junctions
    dead_ends: int = 4
    oneway_probability: float = 0.15
    node_spacing: float = 25.0
    lat0: float = 47.0
    lon0: float = 8.0
    seed: int = 0


class _Builder:
    def __init__(self, config: TownConfig) -> None:
        self.frame = LocalFrame(config.lat0, config.lon0)
        self.nodes: dict[int, tuple[np.ndarray, dict[str, str]]] = {}
        self.ways: list[tuple[list[int], dict[str, str]]] = []
        self.next_id = 1

    def node(self, xy: np.ndarray, tags: dict[str, str] | None = None) -> int:
        nid = self.next_id
        self.next_id += 1
        self.nodes[nid] = (np.asarray(xy, float), tags or {})
        return nid

    def way(self, refs: list[int], tags: dict[str, str]) -> None:
        self.ways.append((refs, tags))

    def xml(self) -> str:
        lines = ["<?xml version='1.0' encoding='UTF-8'?>",
                 "<osm version='0.6' generator='tridentnet town'>"]
        for nid, (xy, tags) in self.nodes.items():
            lat, lon = self.frame.to_latlon(xy)
            attrs = f"id='{nid}' version='1' lat='{float(lat):.7f}' lon='{float(lon):.7f}'"
            if tags:
                lines.append(f"  <node {attrs}>")
                lines += [f"    <tag k={quoteattr(k)} v={quoteattr(v)}/>" for k, v in tags.items()]
                lines.append("  </node>")
            else:
                lines.append(f"  <node {attrs}/>")
        for wid, (refs, tags) in enumerate(self.ways, start=1):
            lines.append(f"  <way id='{wid}' version='1'>")
            lines += [f"    <nd ref='{r}'/>" for r in refs]
            lines += [f"    <tag k={quoteattr(k)} v={quoteattr(v)}/>" for k, v in tags.items()]
            lines.append("  </way>")
        lines.append("</osm>")
        return "\n".join(lines) + "\n"


Grid = dict[tuple[int, int], np.ndarray]  # junction (i, j) -> its position, metres
Link = tuple[tuple[int, int], tuple[int, int], bool, bool]  # junction a, junction c, arterial, kept


def write_town(path: str | Path, config: TownConfig | None = None, force: bool = False) -> dict[str, int]:
    """Write the town to ``path`` (.osm); returns the counts of what it holds."""
    builder, counts = build_town(config or TownConfig())
    write_text(path, builder.xml(), force=force, what=Option("out"))
    counts["nodes"] = len(builder.nodes)
    return counts


def build_town(config: TownConfig) -> tuple[_Builder, dict[str, int]]:
    """The town's nodes and ways, and the counts of its tags. One generator draws everything, in this order:
    block sizes, junction jitter, missing streets, one-way streets, dead ends, parks."""
    rng = np.random.default_rng(config.seed)
    b = _Builder(config)
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(config.block_min, config.block_max, config.blocks_x))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(config.block_min, config.block_max, config.blocks_y))])
    arterial_col = [i % config.arterial_every == 1 for i in range(len(xs))]
    arterial_row = [j % config.arterial_every == 1 for j in range(len(ys))]
    grid: Grid = {(i, j): np.array([xs[i], ys[j]]) + rng.normal(0, config.jitter, 2)
                  for i in range(len(xs)) for j in range(len(ys))}
    counts = {"stops": 0, "traffic_signals": 0, "crossings": 0, "ways": 0, "dead_ends": 0, "parks": 0}
    links = _links(config, rng, grid, arterial_col, arterial_row)
    degree: dict[tuple[int, int], int] = {}
    for a, c, _, keep in links:
        if keep:
            degree[a] = degree.get(a, 0) + 1
            degree[c] = degree.get(c, 0) + 1
    junction_ids: dict[tuple[int, int], int] = {}
    for key, xy in grid.items():
        arterial_cross = arterial_col[key[0]] and arterial_row[key[1]]
        tags: dict[str, str] = {"highway": "traffic_signals"} if arterial_cross and degree.get(key, 0) >= 3 else {}
        counts["traffic_signals"] += bool(tags)
        junction_ids[key] = b.node(xy, tags)
    for a, c, arterial, keep in links:
        if keep and degree.get(a, 0) and degree.get(c, 0):
            _street(config, rng, b, counts, (a, c, arterial), grid, junction_ids, degree, arterial_col, arterial_row)
    _dead_ends(config, rng, b, counts, grid, junction_ids, len(xs), len(ys))
    _parks(config, rng, b, counts, grid, len(xs), len(ys))
    return b, counts


def _links(config: TownConfig, rng: np.random.Generator, grid: Grid, arterial_col: list[bool],
           arterial_row: list[bool]) -> list[Link]:
    """Which grid links exist: arterials always, others sometimes left out (but never isolating a node)."""
    links = []
    for i in range(len(arterial_col)):
        for j in range(len(arterial_row)):
            for di, dj in ((1, 0), (0, 1)):
                a, c = (i, j), (i + di, j + dj)
                if c not in grid:
                    continue
                arterial = arterial_row[j] if dj == 0 else arterial_col[i]
                keep = arterial or rng.random() >= config.missing_street_probability
                links.append((a, c, arterial, keep))
    return links


def _street(config: TownConfig, rng: np.random.Generator, b: _Builder, counts: dict[str, int],
            link: tuple[tuple[int, int], tuple[int, int], bool], grid: Grid, junction_ids: dict[tuple[int, int], int],
            degree: dict[tuple[int, int], int], arterial_col: list[bool], arterial_row: list[bool]) -> None:
    """One street between two junctions: its nodes every ``node_spacing`` metres, a stop sign where a residential
    street meets an arterial, marked crossings at an arterial's ends."""
    a, c, arterial = link
    pa, pc = grid[a], grid[c]
    length = float(np.linalg.norm(pc - pa))
    n = max(2, math.ceil(length / config.node_spacing))
    refs = [junction_ids[a]]
    minor_into_arterial = {}
    if not arterial:  # a residential street meeting an arterial stops there
        minor_into_arterial[a] = arterial_row[a[1]] if a[0] == c[0] else arterial_col[a[0]]
        minor_into_arterial[c] = arterial_row[c[1]] if a[0] == c[0] else arterial_col[c[0]]
    for k in range(1, n):
        t = k / n
        xy = pa + (pc - pa) * t
        dist_a, dist_c = t * length, (1 - t) * length
        tags = {}
        if min(dist_a, dist_c) < config.node_spacing * 0.9:
            end = a if dist_a < dist_c else c
            if minor_into_arterial.get(end) and degree.get(end, 0) >= 3:
                tags = {"highway": "stop"}
            elif arterial:
                tags = {"highway": "crossing", "crossing": "marked"}
        counts["stops"] += tags.get("highway") == "stop"
        counts["crossings"] += tags.get("highway") == "crossing"
        refs.append(b.node(xy, tags))
    refs.append(junction_ids[c])
    if arterial:
        tags = {"highway": "primary" if a[1] == c[1] else "secondary", "lanes": "4", "sidewalk": "both",
                "name": f"Arterial {len(b.ways) + 1}"}
    else:
        tags = {"highway": "residential", "lanes": "2", "sidewalk": "both", "name": f"Street {len(b.ways) + 1}"}
        if rng.random() < config.oneway_probability:
            tags.update(oneway="yes", lanes="1")
    b.way(refs, tags)
    counts["ways"] += 1


def _dead_ends(config: TownConfig, rng: np.random.Generator, b: _Builder, counts: dict[str, int], grid: Grid,
               junction_ids: dict[tuple[int, int], int], nx_: int, ny_: int) -> None:
    """Short stubs off inner junctions, long enough for a turning circle."""
    keys = [k for k in grid if 0 < k[0] < nx_ - 1 and 0 < k[1] < ny_ - 1]
    for key in rng.permutation(len(keys))[: config.dead_ends]:
        start = grid[keys[key]]
        direction = rng.normal(0, 1, 2)
        direction /= np.linalg.norm(direction)
        end = start + direction * rng.uniform(32, 50)
        mid = (start + end) / 2
        b.way([junction_ids[keys[key]], b.node(mid), b.node(end)],
              {"highway": "residential", "lanes": "2", "sidewalk": "both", "name": "Dead End"})
        counts["ways"] += 1
        counts["dead_ends"] += 1


def _parks(config: TownConfig, rng: np.random.Generator, b: _Builder, counts: dict[str, int], grid: Grid, nx_: int,
           ny_: int) -> None:
    """Parks in a few blocks: a ring at 70 % of the block's corners."""
    for _ in range(max(1, config.blocks_x * config.blocks_y // 8)):
        i, j = int(rng.integers(0, nx_ - 1)), int(rng.integers(0, ny_ - 1))
        corners = [grid[(i, j)], grid[(i + 1, j)], grid[(i + 1, j + 1)], grid[(i, j + 1)]]
        centre = np.mean(corners, axis=0)
        ring = [b.node(centre + (p - centre) * 0.7) for p in corners]
        b.way([*ring, ring[0]], {"leisure": "park", "name": "Park"})
        counts["parks"] += 1
