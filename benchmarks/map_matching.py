"""Map-matching accuracy on simulated Helsinki drives, whose true route is known (tridentnet.recordings.matching).

    .venv/bin/python benchmarks/map_matching.py [--drives 20] [--seed 0]

Each drive is simulated with the dataset generator's simulator at GPS noise 1, 3 and 5 m (its correlated noise
model, DriveConfig.gps_sigma), matched with the default MatchConfig, and scored frame by frame against the route
it drove: the share matched onto the route at most 5 m (along the road) from where the car was, the share on the
route at all (right road and direction), the share on exactly the OSM edge the simulator's own bookkeeping names
(strict: OSM nodes lie 1-2 m apart in bends and the simulated car cuts corners, so near a node the neighbouring
edge is as right), and the share dropped as unmatched."""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from tridentnet.drive.config import DriveConfig
from tridentnet.drive.simulator import simulate
from tridentnet.maps import resolve_map
from tridentnet.osm.ingest import read_map
from tridentnet.osm.planner import Planner
from tridentnet.recordings.matching import Matcher
from tridentnet.world.render import build_world

ALONG_M = 5.0


def score(road_map, route, drive, match) -> np.ndarray:  # type: ignore[no-untyped-def]
    """Counts: frames, unmatched, on the route, on the route within ALONG_M of the true place, same edge, and
    the oracle's within ALONG_M (the fix projected on the true route: GPS noise and the world's displacement
    from OSM alone, no matching)."""
    edges = list(zip(route.nodes[:-1], route.nodes[1:], strict=True))
    index = {e: j for j, e in enumerate(edges)}
    node_s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route.xy, axis=0), axis=1))])  # OSM arc
    s_true = np.interp(drive.path_s, drive.route_s, node_s)  # the car's place, as arc length along the OSM route
    k = np.clip(np.searchsorted(drive.route_s, drive.path_s, side="right") - 1, 0, len(edges) - 1)
    counts = np.zeros(6, int)
    a, b = route.xy[:-1], route.xy[1:]
    for i, fix in enumerate(drive.gps):  # the oracle: the fix projected on the true route near the true place
        ab = b - a
        t = np.clip(((fix - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
        s_proj = node_s[:-1] + t * np.linalg.norm(ab, axis=1)
        dist = np.linalg.norm(a + t[:, None] * ab - fix, axis=1) + 1e6 * (np.abs(s_proj - s_true[i]) > 50)
        counts[5] += abs(s_proj[np.argmin(dist)] - s_true[i]) <= ALONG_M
    for i, edge in enumerate(match.edges):
        counts[0] += 1
        if edge is None:
            counts[1] += 1
            continue
        j = index.get(edge)
        if j is None:
            continue
        counts[2] += 1
        counts[3] += abs(node_s[j] + match.offsets[i] - s_true[i]) <= ALONG_M
        counts[4] += j == k[i]
    return counts


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--drives", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    road_map = read_map(resolve_map("helsinki"))
    world = build_world(road_map)
    planner = Planner(road_map)
    matcher = Matcher(road_map)
    rng = np.random.default_rng(args.seed)
    routes = []
    while len(routes) < args.drives:
        a, b = (int(x) for x in rng.choice(planner.ids, 2, replace=False))
        try:
            route = planner.route(a, b)
        except Exception:
            continue
        if 300 <= route.length <= 1500:
            routes.append(route)
    table = {}
    print("| GPS noise | frames | on the route, within 5 m of the true place | the same for the fix projected on "
          "the true route (oracle) | on the route | same OSM edge as the simulator's | unmatched (dropped) |\n"
          "|---|---|---|---|---|---|---|")
    for sigma in (1.0, 3.0, 5.0):
        totals = np.zeros(6, int)
        start = time.perf_counter()
        for d, route in enumerate(routes):
            drive = simulate(road_map, world, route, dataclasses.replace(DriveConfig(), gps_sigma=sigma), seed=d)
            totals += score(road_map, route, drive, matcher.match(drive.gps))
        frames, unmatched, on_route, placed, same_edge, oracle = (int(x) for x in totals)
        table[sigma] = {"frames": frames, "placed": placed / frames, "oracle": oracle / frames,
                        "on_route": on_route / frames,
                        "same_edge": same_edge / frames, "unmatched": unmatched / frames,
                        "seconds": round(time.perf_counter() - start, 1)}
        print(f"| {sigma:.0f} m | {frames} ({len(routes)} drives) | {100 * placed / frames:.1f} % | "
              f"{100 * oracle / frames:.1f} % | "
              f"{100 * on_route / frames:.1f} % | {100 * same_edge / frames:.1f} % | "
              f"{100 * unmatched / frames:.1f} % |", flush=True)
    print(json.dumps(table))


if __name__ == "__main__":
    main()
