"""The drivable mode selection: the off-road test it shares with DAC, the rule on hand-worked cases, and the
same pick through the fast paths and the exported ONNX graph."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tridentnet.compliance import off_road
from tridentnet.models import build_model
from tridentnet.models.fast import FastGenerator
from tridentnet.models.recipes import recipe_model
from tridentnet.models.selection import select_modes
from tridentnet.runtime.export import export
from tridentnet.semantic import SemanticClass

ROAD, SIDEWALK, GRASS, UNKNOWN = (int(c) for c in (SemanticClass.ROAD, SemanticClass.SIDEWALK,
                                                   SemanticClass.VEGETATION, SemanticClass.UNKNOWN))


def _naive_off_road(points: np.ndarray, crop: np.ndarray, resolution: float) -> np.ndarray:
    """From the frame convention alone (row = floor(S/2 - x/r), col = floor(S/2 - y/r)), one point at a time."""
    size = crop.shape[0]
    out = np.zeros(len(points), bool)
    for i, (x, y) in enumerate(points):
        if not (math.isfinite(x) and math.isfinite(y)):
            out[i] = True
            continue
        row, col = math.floor(size / 2 - x / resolution), math.floor(size / 2 - y / resolution)
        out[i] = 0 <= row < size and 0 <= col < size and int(crop[row, col]) in (SIDEWALK, GRASS)
    return out


def test_off_road_matches_a_loop_over_the_pixels() -> None:
    g = np.random.default_rng(0)
    crops = g.integers(0, 6, (3, 40, 40)).astype(np.uint8)  # 8 m x 8 m at 0.2 m
    points = g.uniform(-5.0, 5.0, (3, 7, 2))  # some outside the crop
    points[1, 2] = (np.nan, 0.0)
    points[2, 4] = (0.1, np.inf)
    got = off_road(torch.from_numpy(points), torch.from_numpy(crops), 0.2).numpy()  # (3, 7)
    want = np.stack([_naive_off_road(p, c, 0.2) for p, c in zip(points, crops, strict=True)])
    assert got.shape == (3, 7) and (got == want).all()
    assert got[1, 2] and got[2, 4]  # non-finite waypoints violate
    assert want.sum() > 3 and (~want).sum() > 3  # both outcomes occur


def _crop_with_sidewalk_left(size: int = 100) -> torch.Tensor:
    """Road everywhere but a sidewalk band 3-6 m to the left (y > 0 is left: col < S/2), 0.2 m cells."""
    crop = torch.full((size, size), ROAD, dtype=torch.uint8)
    crop[:, size // 2 - 30 : size // 2 - 15] = SIDEWALK
    crop[:10, :10] = UNKNOWN
    return crop


def test_the_drivable_rule_on_hand_worked_modes() -> None:
    x = torch.arange(1, 6, dtype=torch.float64)  # 5 waypoints, 1 m apart
    left = torch.stack([x, x], -1)  # ends 5 m left: crosses the band (y 3-6 m)
    straight = torch.stack([x, torch.zeros(5, dtype=torch.float64)], -1)
    right = torch.stack([x, -x / 2], -1)
    means = torch.stack([left, straight, right])[None]  # (1, 3, 5, 2)
    crop = _crop_with_sidewalk_left()[None]
    p = torch.tensor([[0.6, 0.1, 0.3]])
    assert select_modes(means, p, crop, 0.2, "prior").tolist() == [0]
    assert select_modes(means, p, crop, 0.2, "drivable").tolist() == [2]  # the most likely of the compliant two
    all_left = torch.stack([left, left + 0.1, left - 0.1])[None]
    assert select_modes(all_left, p, crop, 0.2, "drivable").tolist() == [0]  # none complies: the prior's pick
    nan = means.clone()
    nan[0, 2, 3, 0] = math.nan
    assert select_modes(nan, p, crop, 0.2, "drivable").tolist() == [1]  # a NaN waypoint is no drivable mode


def _blocking_crops(means: torch.Tensor, best: torch.Tensor, size: int, resolution: float) -> torch.Tensor:
    """Road crops (B, S, S) with sidewalk under the waypoints of mode ``best`` of each sample."""
    crops = torch.full((means.shape[0], size, size), ROAD, dtype=torch.uint8)
    for b in range(means.shape[0]):
        for x, y in means[b, int(best[b])].tolist():
            row, col = math.floor(size / 2 - x / resolution), math.floor(size / 2 - y / resolution)
            if 0 <= row < size and 0 <= col < size:
                crops[b, row, col] = SIDEWALK
    return crops


@pytest.fixture(scope="module")
def spread_net():  # type: ignore[no-untyped-def]
    """The default recipe's untrained net with modes spread tens of metres apart, as a trained model's are."""
    torch.manual_seed(4)
    net = build_model(recipe_model("default")).eval()
    assert net.config.selection == "drivable"
    with torch.no_grad():
        net.cvae.mean_head.weight.mul_(30.0)
    return net


def test_the_drivable_pick_is_the_same_on_the_fast_paths_and_in_onnx(spread_net, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    ort = pytest.importorskip("onnxruntime")
    net, size = spread_net, spread_net.config.crop_size
    g = torch.Generator().manual_seed(2)
    plan = torch.cat([torch.randn(3, 40, 2, generator=g) * 15, torch.ones(3, 40, 1)], -1)
    with torch.no_grad():
        open_road = net.generate({"semantic": torch.full((3, size, size), ROAD, dtype=torch.uint8), "plan": plan})
    assert torch.equal(open_road.chosen, open_road.probabilities.argmax(-1))  # all modes comply: the arg-max
    semantic = _blocking_crops(open_road.means, open_road.chosen, size, net.config.resolution)
    with torch.no_grad():
        gen = net.generate({"semantic": semantic, "plan": plan})
    # the crop is an input too, so the modes move a little; where the arg-max still crosses the sidewalk,
    # another mode is driven
    assert (gen.chosen != gen.probabilities.argmax(-1)).any()
    assert torch.equal(gen.trajectory, gen.means[torch.arange(3), gen.chosen])
    prior = dataclasses.replace(net.config, selection="prior")
    assert torch.equal(select_modes(gen.means, gen.probabilities, semantic, 0.2, prior.selection),
                       gen.probabilities.argmax(-1))
    for backend in ("eager", "jit"):
        fast = FastGenerator(net, precision="fp32", backend=backend)(semantic, plan)
        assert torch.equal(fast.chosen, gen.chosen), backend
    onnx_file = tmp_path / "m.onnx"
    export(net, onnx_file, "onnx")
    session = ort.InferenceSession(str(onnx_file), providers=["CPUExecutionProvider"])
    _, _, _, trajectory = session.run(None, {"semantic": semantic.numpy(), "plan": plan.numpy()})
    np.testing.assert_allclose(trajectory, gen.trajectory.numpy(), atol=1e-3)
