"""``tridentnet dataset info``: what a dataset holds, so a user sees at once whether it was read as expected."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

from tridentnet.data.config import LoaderConfig
from tridentnet.data.layout import find_splits
from tridentnet.data.meta import DatasetMeta
from tridentnet.data.scan import scan_segments


def dataset_info(root: Path, config: LoaderConfig | None = None) -> dict[str, Any]:
    config = config or LoaderConfig()
    splits = find_splits(Path(root))
    meta = DatasetMeta.load(Path(root))
    out: dict[str, Any] = {
        "root": str(root),
        "meta_file": meta.has_meta_file,
        "provenance": meta.provenance,
        "conventions": asdict(meta.conventions),
        "splits": {},
    }
    for name, segments in splits.items():
        scan = scan_segments(segments, meta.conventions, config)
        out["splits"][name] = {
            "segments": len(segments),
            "frames": sum(len(s.indices) for s in segments),
            "samples": scan.samples,
            "skipped": scan.skipped,
            "skipped_slow": scan.skipped_slow,
            "skipped_short": scan.skipped_short,
            "context_frames": scan.context,
            "routed": scan.has_routed,
        }
    return out


def format_info(info: dict[str, Any]) -> str:
    c = info["conventions"]
    lines = [
        f"dataset {info['root']}  ({'meta.json' if info['meta_file'] else 'no meta.json: the authors conventions'})",
        f"  conventions: heading offset {c['heading_offset_deg']} deg, nodes {c['node_frame']}, "
        f"PNG {c['channel_order']}, {c['resolution']} m/px",
    ]
    for name, s in info["splits"].items():
        context = f", {s['context_frames']} context frames" if s["context_frames"] else ""
        lines.append(
            f"  {name:<8} {s['segments']:>4} segments {s['frames']:>7} frames {s['samples']:>7} samples  "
            f"skipped {s['skipped']} ({s['skipped_slow']} too slow, {s['skipped_short']} too short)"
            f"{context}"
            f"{'' if s['routed'] else '  [no routed/ rasters]'}"
        )
    return "\n".join(lines)
