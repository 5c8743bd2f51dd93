"""Maps shipped with the package. ``helsinki-center.osm.pbf``: © OpenStreetMap contributors, ODbL 1.0
(see NOTICE.md beside it); anything derived from it carries that attribution."""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent
EMBEDDED = {"helsinki": HERE / "helsinki-center.osm.pbf"}
ODBL_NOTICE = ("Map data © OpenStreetMap contributors, available under the Open Database License (ODbL) 1.0, "
               "https://www.openstreetmap.org/copyright. This dataset is a derived database under the ODbL.")


def resolve_map(name_or_path: str) -> Path:
    """An embedded map's name ('helsinki') or a path to an OSM file."""
    return EMBEDDED.get(name_or_path, Path(name_or_path))
