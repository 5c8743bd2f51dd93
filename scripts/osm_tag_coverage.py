"""How much of a map's road network says its lane count and its closures (the sources of docs/design.md §8's
lane-error and closure levels).

    .venv/bin/python scripts/osm_tag_coverage.py [MAP]      (default: the embedded Helsinki extract; ~1 s)

Counts the drivable ways (the highway classes the world draws) by class, and how many carry a ``lanes`` tag, a
closure (``highway=construction``) or an access restriction for motor vehicles.
"""

from __future__ import annotations

import argparse
import collections

import osmium

from tridentnet.maps import resolve_map

DRIVABLE = ("motorway", "trunk", "primary", "secondary", "tertiary", "unclassified", "residential", "service",
            "living_street", "motorway_link", "trunk_link", "primary_link", "secondary_link", "tertiary_link")
CLOSED = {"access": ("no", "private"), "motor_vehicle": ("no", "private")}


class Coverage(osmium.SimpleHandler):
    def __init__(self) -> None:
        super().__init__()
        self.ways: collections.Counter[str] = collections.Counter()
        self.lanes: collections.Counter[str] = collections.Counter()
        self.restricted: collections.Counter[str] = collections.Counter()
        self.construction = 0

    def way(self, w: osmium.osm.Way) -> None:
        kind = w.tags.get("highway")
        if kind == "construction":
            self.construction += 1
        if kind not in DRIVABLE:
            return
        self.ways[kind] += 1
        self.lanes[kind] += "lanes" in w.tags
        self.restricted[kind] += any(w.tags.get(k) in v for k, v in CLOSED.items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("map", nargs="?", default="helsinki", help="an OSM file, or helsinki (the embedded map)")
    path = resolve_map(parser.parse_args().map)
    counts = Coverage()
    counts.apply_file(str(path))
    total, tagged = sum(counts.ways.values()), sum(counts.lanes.values())
    print(f"{path.name}: {total} drivable ways, {tagged} ({tagged / max(total, 1):.1%}) with a lanes tag, "
          f"{sum(counts.restricted.values())} closed to motor vehicles by access tags, "
          f"{counts.construction} highway=construction")
    for kind, n in counts.ways.most_common():
        print(f"  {kind:<15} {n:5d} ways, lanes tagged on {counts.lanes[kind] / n:6.1%}, "
              f"access-restricted {counts.restricted[kind]}")


if __name__ == "__main__":
    main()
