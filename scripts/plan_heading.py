"""How far the plan graph's orientation is from the car's true heading, on a generated split.

    python scripts/plan_heading.py DATA [--split test] [--course-m 5]

The generator turns each sample's plan by the route's direction at the node closest to the GPS fix
(``generate.samples.plan_graph``); this reads that orientation back from every sample's graph (the map-frame
direction of its last traversed to first planned node against the same nodes in the ego frame) and compares it
with the true heading in the sample's JSON. Beside it, GPS-only alternatives (docs/decisions.md, "Plan graph per
sample"): the route's tangent at the fix's projection onto the route, the fix tracked along the route without
going back (tangent there, and chord over +-course_m), the GPS course over the last course_m metres, and the
generator's orientation replaced by that course where the two differ by more than 45 degrees.
"""

from __future__ import annotations

import argparse
import json
import math
from collections import Counter
from pathlib import Path

import numpy as np

from tridentnet.data.meta import DatasetMeta
from tridentnet.generate.samples import plan_nodes
from tridentnet.maps import resolve_map
from tridentnet.osm.ingest import read_map
from tridentnet.runtime.replay import dataset_world, read_frames

FAR_DEG = 45.0


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def angle(v: np.ndarray) -> float:
    return math.atan2(float(v[1]), float(v[0]))


def project(p: np.ndarray, a: np.ndarray, d: np.ndarray) -> tuple[int, float]:
    """(segment, fraction along it) of the closest point to p on segments a[i] + t d[i]."""
    t = np.clip(((p - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    i = int(np.argmin(np.linalg.norm(a + t[:, None] * d - p, axis=1)))
    return i, float(t[i])


def segment_errors(seg: Path, road_map, spacing: float, course_m: float) -> list[dict[str, float | str]]:
    route, frames = read_frames(seg, road_map)
    nodes, _, _ = plan_nodes(road_map, route, spacing)  # (N, 2) map frame, as the generator densified them
    a, d = nodes[:-1], np.diff(nodes, axis=0)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))])  # (N,) metres along the route

    def at(s: float) -> np.ndarray:
        return np.array([np.interp(s, cum, nodes[:, 0]), np.interp(s, cum, nodes[:, 1])])

    rows, track, s_prev = [], [], None
    for f in frames:  # every 10 Hz frame, in order: the tracked arc position and the GPS course need them all
        near = np.arange(len(a)) if s_prev is None else \
            np.flatnonzero((cum[1:] >= s_prev - 0.5) & (cum[:-1] <= s_prev + 5.0))
        i, t = project(f.gps, a[near], d[near])
        s = cum[near[i]] + t * (cum[near[i] + 1] - cum[near[i]])
        s_prev = s if s_prev is None else max(s, s_prev)
        track.append(np.asarray(f.gps))
        g = json.loads((seg / "graphs" / f"{f.j}.json").read_text())
        if not g["is_sample"] or not g["planned_path"]:
            continue
        k, nxt = int(g["traversed_path"][-1]), int(g["planned_path"][0])
        ego = np.array([g["road_network"]["nodes"][str(n)]["pose"][:2] for n in (k, nxt)])
        plan = wrap(angle(nodes[nxt] - nodes[k]) - angle(ego[1] - ego[0]))  # the yaw the plan was turned by
        yaw = float(f.pose[2])
        lo, hi = max(0, k - 4), min(len(a) - 1, k + 4)
        j, _ = project(f.gps, a[lo:hi + 1], d[lo:hi + 1])
        back = [q for q in track[::-1] if np.linalg.norm(track[-1] - q) >= course_m]
        course = angle(track[-1] - back[0]) if back else math.nan
        fallback = course if back and abs(wrap(plan - course)) > math.radians(FAR_DEG) else plan
        chord = at(min(s_prev + course_m, cum[-1])) - at(max(s_prev - course_m, 0.0))
        rows.append({"maneuver": g.get("maneuver", ""), "generator": wrap(plan - yaw),
                     "projection tangent": wrap(angle(d[lo + j]) - yaw),
                     "tracked arc, tangent": wrap(angle(d[near[i]]) - yaw),
                     f"tracked arc, chord +-{course_m:g} m": wrap(angle(chord) - yaw),
                     f"GPS course over {course_m:g} m": wrap(course - yaw) if back else math.nan,
                     "generator, GPS course where > 45 deg apart": wrap(fallback - yaw)})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", type=Path)
    parser.add_argument("--split", default="test")
    parser.add_argument("--course-m", type=float, default=5.0)
    args = parser.parse_args()
    road_map = read_map(resolve_map("helsinki"))
    _, sample_config = dataset_world(DatasetMeta.load(args.data), road_map)
    rows = [r for seg in sorted((args.data / args.split).iterdir()) if (seg / "graphs").is_dir()
            for r in segment_errors(seg, road_map, sample_config.max_node_spacing, args.course_m)]
    print(f"{args.data}/{args.split}: {len(rows)} sample frames; |orientation - true heading| in degrees")
    print("| orientation | median | p95 | > 20 deg | > 45 deg |\n|---|---|---|---|---|")
    for name in [k for k in rows[0] if k != "maneuver"]:
        e = np.degrees(np.abs([r[name] for r in rows]))
        e = e[np.isfinite(e)]
        print(f"| {name} | {np.median(e):.1f} | {np.percentile(e, 95):.1f} | {np.mean(e > 20):.1%} | "
              f"{np.mean(e > FAR_DEG):.1%} |")
    total = Counter(r["maneuver"] for r in rows)
    far = Counter(r["maneuver"] for r in rows if math.degrees(abs(r["generator"])) > FAR_DEG)
    print("generator's orientation > 45 deg off, by maneuver: "
          + ", ".join(f"{m} {far[m]}/{n}" for m, n in total.most_common()))


if __name__ == "__main__":
    main()
