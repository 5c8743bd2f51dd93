"""The global-plan graph of a sample: P traversed + F planned nodes, and their feature codes per variant.

Samples store node positions (P + F, 2) in the ego frame and per-node flags; the variant's feature codes
(docs/design.md §2: planned 0, traversed 1, stop-or-signal 2, crossing 3) are made at batch time, so one cache
serves PF, STPF and STCPF.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

PRESENT, TRAVERSED, STOP_OR_SIGNAL, CROSSING = 1, 2, 4, 8  # bit flags (uint8)
FEATURE_PLANNED, FEATURE_TRAVERSED, FEATURE_STOP_OR_SIGNAL, FEATURE_CROSSING = 0, 1, 2, 3


def _id_set(values: Any) -> set[str]:
    return {str(v) for v in values} if isinstance(values, list) else set()


def plan_from_graph(
    graph: dict[str, Any], traversed: int, planned: int, node_frame: str
) -> tuple[np.ndarray, np.ndarray]:
    """Node positions (P + F, 2) in the ego frame and flags (P + F,) uint8 of one sample's JSON.

    Traversed nodes (most recent last) fill the first P slots, oldest first, padded at the front; planned
    nodes (next first) the last F slots, padded at the end. Ids missing from road_network are skipped.
    """
    nodes = graph.get("road_network", {}).get("nodes", {})
    nodes = {str(k): v for k, v in nodes.items()} if isinstance(nodes, dict) else {}
    stops = _id_set(graph.get("stops")) | _id_set(graph.get("signals"))
    crossings = _id_set(graph.get("crossings"))

    def known(ids: Any) -> list[str]:
        return [str(i) for i in ids if str(i) in nodes] if isinstance(ids, list) else []

    past = known(graph.get("traversed_path"))[-traversed:] if traversed else []
    future = known(graph.get("planned_path"))[:planned]
    xy = np.zeros((traversed + planned, 2), dtype=np.float32)
    flags = np.zeros(traversed + planned, dtype=np.uint8)
    slots = [(traversed - len(past) + i, node, TRAVERSED) for i, node in enumerate(past)]
    slots += [(traversed + i, node, 0) for i, node in enumerate(future)]
    sign = -1.0 if node_frame == "negated" else 1.0
    for slot, node, flag in slots:
        xy[slot] = sign * np.asarray(nodes[node]["pose"][:2], dtype=np.float64)
        flags[slot] = PRESENT | flag | (STOP_OR_SIGNAL if node in stops else 0) | (CROSSING if node in crossings else 0)
    return xy, flags


def plan_features(xy: torch.Tensor, flags: torch.Tensor, variant: str) -> torch.Tensor:
    """Model input (B, P + F, 3) = (px, py, code) from positions (B, N, 2) and flags (B, N); empty slots 0."""
    flags = flags.long()
    code = torch.where(flags & TRAVERSED > 0, FEATURE_TRAVERSED, FEATURE_PLANNED)
    if variant == "stcpf":
        code = torch.where(flags & CROSSING > 0, FEATURE_CROSSING, code)
    if variant in ("stpf", "stcpf"):
        code = torch.where(flags & STOP_OR_SIGNAL > 0, FEATURE_STOP_OR_SIGNAL, code)
    present = (flags & PRESENT > 0)[..., None]
    features = torch.cat([xy.float(), code[..., None].float()], -1)  # (B, N, 3)
    return features * present
