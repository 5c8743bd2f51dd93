"""Generated drives against the same drives built back from their recordings (``dataset from-drives``).

    .venv/bin/python benchmarks/recorded_roundtrip.py --out DIR [--noise default|zero] [--samples 4000]

1. ``generate`` the README main job's test split (Helsinki, ``--samples 4000 --sample-every 8``, seed 0; the
   training split cut to one sample) with ``--recordings``; with ``--noise zero`` the simulated localisation has
   no error (its pose is the true pose, where the generator crops);
2. the world as a GeoTIFF (``map semantic --data``);
3. ``dataset from-drives`` of the ROS 2 bags (``--split test``);
4. frame by frame, matched by timestamp: the routes, the plan graphs by geometry (positions and flags of the
   traversed then the planned nodes; node ids are indices into each route's own plan nodes, so an extra edge at
   a route's start renumbers them all), the localisation poses, the crops and the route rasters pixel for
   pixel, the labels. A graph that differs while its window (20 traversed, 20 planned nodes) reaches a route
   end is counted apart.

Prints the comparison as JSON (and writes DIR/roundtrip-<noise>.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from tridentnet.cli import main
from tridentnet.drive.config import DriveConfig
from tridentnet.generate.generator import generate, preset_config
from tridentnet.maps import resolve_map


def _frames(segment: Path) -> dict[float, tuple[int, dict[str, Any]]]:
    out = {}
    for path in (segment / "graphs").glob("*.json"):
        graph = json.loads(path.read_text())
        out[round(graph["timestamp"], 3)] = (int(path.stem), graph)
    return out


def _plan(graph: dict[str, Any]) -> tuple[list[Any], list[Any], list[tuple[bool, bool, bool]]]:
    nodes = graph["road_network"]["nodes"]
    ids = graph["traversed_path"] + graph["planned_path"]
    flags = [(k in graph["stops"], k in graph["signals"], k in graph["crossings"]) for k in ids]
    return ([nodes[str(k)]["pose"][:2] for k in graph["traversed_path"]],
            [nodes[str(k)]["pose"][:2] for k in graph["planned_path"]], flags)


def _pixels(png: Path) -> np.ndarray:
    with Image.open(png) as image:
        return np.asarray(image.convert("RGB"))


def compare(generated: Path, built: Path, split: str = "test") -> dict[str, Any]:
    st: dict[str, Any] = dict(drives=0, routes_equal=0, frames=0, missing=0, graphs_equal=0,
                              graphs_differ_at_a_route_end=0, graphs_differ_elsewhere=0, max_pose_error_m=0.0,
                              samples_in_both=0, crops_equal=0, crop_pixels_differing=0.0, rasters_equal=0,
                              samples_generated_only=0, samples_recorded_only=0, labels_equal=0)
    segments = {json.loads((s / "route.json").read_text())["recording"]: s for s in sorted((built / split).iterdir())}
    for segment in sorted((generated / split).iterdir()):
        mine = segments[segment.name]
        st["drives"] += 1
        st["routes_equal"] += json.loads((segment / "route.json").read_text())["osm_nodes"] == \
            json.loads((mine / "route.json").read_text())["osm_nodes"]
        theirs, ours = _frames(segment), _frames(mine)
        for t, (j, want) in theirs.items():
            st["frames"] += 1
            if t not in ours:
                st["missing"] += 1
                continue
            k, got = ours[t]
            (ta, pa, fa), (tb, pb, fb) = _plan(want), _plan(got)
            same = len(ta) == len(tb) and len(pa) == len(pb) and fa == fb and \
                (not ta + pa or float(np.abs(np.array(ta + pa) - np.array(tb + pb)).max()) <= 1e-6)
            if same:
                st["graphs_equal"] += 1
            elif min(len(ta), len(tb)) < 20 or min(len(pa), len(pb)) < 20:
                st["graphs_differ_at_a_route_end"] += 1
            else:
                st["graphs_differ_elsewhere"] += 1
            st["max_pose_error_m"] = max(st["max_pose_error_m"],
                                         float(np.abs(np.array(want["pose"][:2]) - got["pose"][:2]).max()))
            st["labels_equal"] += (want["maneuver"], want["junction"]) == (got["maneuver"], got["junction"])
            if want["is_sample"] and got["is_sample"]:
                st["samples_in_both"] += 1
                a, b = _pixels(segment / "semantic" / f"{j}.png"), _pixels(mine / "semantic" / f"{k}.png")
                st["crops_equal"] += bool(np.array_equal(a, b))
                st["crop_pixels_differing"] += float((a != b).any(-1).mean())
                st["rasters_equal"] += bool(np.array_equal(_pixels(segment / "routed" / f"{j}.png"),
                                                           _pixels(mine / "routed" / f"{k}.png")))
            elif want["is_sample"]:
                st["samples_generated_only"] += 1
            elif got["is_sample"]:
                st["samples_recorded_only"] += 1
    st["crop_pixels_differing"] /= max(1, st["samples_in_both"])
    return st


def run(out: Path, noise: str, samples: int) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    data, recs, back = out / f"gen-{noise}", out / f"rec-{noise}", out / f"back-{noise}"
    tif = out / f"world-{noise}.tif"
    config = preset_config("nominal", samples, 0, sample_every=8, train_samples=1)
    if noise == "zero":
        config = dataclasses.replace(config, drive=DriveConfig(localisation_sigma=0.0, localisation_yaw_sigma_deg=0.0))
    if not data.is_dir():
        generate(resolve_map("helsinki"), data, config, recordings=recs)
    if not tif.is_file():
        assert main(["map", "semantic", "helsinki", "--data", str(data), "--out", str(tif)]) == 0
    if not back.is_dir():
        assert main(["dataset", "from-drives", "--map", "helsinki", "--semantic", str(tif),
                     "--drives", str(recs / "test"), "--kind", "bag", "--split", "test", "--crs", "EPSG:32635",
                     "--sample-every", "8", "--out", str(back)]) == 0
    result = {"noise": noise, **compare(data, back)}
    (out / f"roundtrip-{noise}.json").write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--noise", choices=("default", "zero"), default="default")
    parser.add_argument("--samples", type=int, default=4000)
    args = parser.parse_args()
    print(json.dumps(run(args.out, args.noise, args.samples), indent=1))
