"""Generation speed: a NominalScenes-sized dataset (6,128 + 2,864 samples) from the embedded Helsinki map.

    python benchmarks/bench_generate.py [--samples N] [--workers W] [--map MAP]
Prints the wall time and samples per second (one run; the first includes process start-up and world rendering).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from tridentnet.generate.generator import generate, preset_config
from tridentnet.maps import resolve_map


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=6128 + 2864)
    parser.add_argument("--workers", type=int, default=0)
    parser.add_argument("--map", default="helsinki")
    parser.add_argument("--preset", default="nominal")
    args = parser.parse_args()
    out = Path(tempfile.mkdtemp()) / "dataset"
    try:
        start = time.perf_counter()
        meta = generate(resolve_map(args.map), out, preset_config(args.preset, args.samples), workers=args.workers)
        wall = time.perf_counter() - start
        size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    finally:
        shutil.rmtree(out.parent, ignore_errors=True)
    print(json.dumps({"samples": args.samples, "wall_s": round(wall, 1), "samples_per_s": round(args.samples / wall, 1),
                      "bytes": size, "counts": meta["counts"]}))


if __name__ == "__main__":
    main()
