"""``tridentnet dataset info``: what a dataset holds, so a user sees at once whether it was read as expected."""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from tridentnet.data.config import LoaderConfig
from tridentnet.data.layout import find_splits
from tridentnet.data.meta import DatasetMeta
from tridentnet.data.scan import scan_segments

NEAR_COPY = (2.0, 15.0, 0.5)  # metres apart, degrees of heading, ADE between the two ground truths (metres)


def near_copy_fraction(pose: np.ndarray, target: np.ndarray) -> float:
    """Fraction of samples with a near copy in the same split: another sample within 2 m and 15 deg whose
    ground truth (each in its own ego frame) is within 0.5 m ADE. Poses (N, 3) x, y, yaw; targets (N, H, 2)."""
    if len(pose) < 2:
        return 0.0
    radius, degrees, ade = NEAR_COPY
    pairs = cKDTree(pose[:, :2]).query_pairs(radius, output_type="ndarray")  # (M, 2)
    if len(pairs) == 0:
        return 0.0
    a, b = pairs[:, 0], pairs[:, 1]
    turn = np.abs((pose[a, 2] - pose[b, 2] + np.pi) % (2 * np.pi) - np.pi)
    close = (turn < np.radians(degrees)) & (np.linalg.norm(target[a] - target[b], axis=-1).mean(-1) < ade)
    copied = np.zeros(len(pose), bool)
    copied[a[close]] = copied[b[close]] = True
    return float(copied.mean())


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
        # a dataset from recorded drives (dataset from-drives): the frames it could not use, by reason
        "frames_skipped": meta.provenance.get("recorded", {}).get("skipped", {}),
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
            "near_copies": near_copy_fraction(np.array(scan.pose).reshape(-1, 3),
                                              np.array(scan.target).reshape(len(scan.pose), -1, 2)),
            "maneuvers": dict(sorted(Counter(m for m in scan.maneuver if m).items())),
            "junctions": dict(sorted(Counter(j for j in scan.junction if j).items())),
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
            f"{context}, near copies {100 * s['near_copies']:.1f} %"
            f"{'' if s['routed'] else '  [no routed/ rasters]'}"
        )
        for key in ("maneuvers", "junctions"):
            if s[key]:
                total = sum(s[key].values())
                mix = ", ".join(f"{k} {v} ({100 * v / total:.1f} %)" for k, v in s[key].items())
                lines.append(f"           {key}: {mix}")
    recorded = info.get("provenance", {}).get("recorded")
    if recorded:
        lines.append(f"  from {len(recorded.get('drives', []))} recorded drives; frames skipped while building it:"
                     + ("" if info["frames_skipped"] else " none"))
        lines += [f"    {n:>7} {why}" for why, n in info["frames_skipped"].items()]
    return "\n".join(lines)
