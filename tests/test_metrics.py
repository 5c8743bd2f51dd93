"""Metrics against a naive per-sample NumPy loop (docs/design.md §5, §6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tridentnet.metrics import (
    DisplacementErrors,
    DrivableAreaCompliance,
    MultiModalErrors,
    displacement_errors,
    drivable_area_compliance,
    min_k_errors,
    mixture_nll,
)
from tridentnet.semantic import SemanticClass


def naive_displacement(pred: np.ndarray, gt: np.ndarray) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {"ade_full": [], "ade_half": [], "fde": [], "mde": []}
    for p, g in zip(pred, gt, strict=True):
        d = [math.hypot(p[i, 0] - g[i, 0], p[i, 1] - g[i, 1]) for i in range(len(p))]
        half = math.ceil(len(d) / 2)
        out["ade_full"].append(sum(d) / len(d))
        out["ade_half"].append(sum(d[:half]) / half)
        out["fde"].append(d[-1])
        out["mde"].append(max(d))
    return out


def naive_dac(pred: np.ndarray, semantic: np.ndarray, resolution: float) -> tuple[list[bool], list[bool]]:
    full, half = [], []
    size = semantic.shape[-1]
    for p, crop in zip(pred, semantic, strict=True):
        bad = []
        for x, y in p:
            row = math.floor(size / 2 - float(x) / resolution)
            col = math.floor(size / 2 - float(y) / resolution)
            inside = 0 <= row < size and 0 <= col < size
            bad.append(inside and int(crop[row, col]) in (SemanticClass.SIDEWALK, SemanticClass.VEGETATION))
        h = math.ceil(len(p) / 2)
        full.append(not any(bad))
        half.append(not any(bad[:h]))
    return full, half


@pytest.mark.parametrize("horizon", [10, 7, 1])
def test_displacement_errors_match_naive_loop(horizon: int) -> None:
    rng = np.random.default_rng(horizon)
    pred = rng.normal(0, 10, (64, horizon, 2))
    gt = rng.normal(0, 10, (64, horizon, 2))
    got = displacement_errors(torch.from_numpy(pred), torch.from_numpy(gt))
    want = naive_displacement(pred, gt)
    for key in want:
        np.testing.assert_allclose(got[key].numpy(), want[key], atol=1e-6, rtol=0)


def test_displacement_metric_class_averages_over_batches() -> None:
    rng = np.random.default_rng(0)
    pred = rng.normal(0, 5, (50, 10, 2)).astype(np.float32)
    gt = rng.normal(0, 5, (50, 10, 2)).astype(np.float32)
    metric = DisplacementErrors()
    for start in range(0, 50, 16):  # uneven batches
        metric.update(torch.from_numpy(pred[start : start + 16]), torch.from_numpy(gt[start : start + 16]))
    got = metric.compute()
    want = naive_displacement(pred.astype(np.float64), gt.astype(np.float64))
    for key in want:
        assert abs(float(got[key]) - float(np.mean(want[key]))) < 1e-6


@pytest.mark.parametrize("horizon", [10, 9])
def test_dac_matches_naive_loop_with_edge_cases(horizon: int) -> None:
    rng = np.random.default_rng(1)
    size, res = 40, 0.2
    semantic = rng.integers(0, 6, (32, size, size)).astype(np.uint8)
    pred = rng.uniform(-6, 6, (32, horizon, 2))  # the crop spans +-4 m: many points fall outside
    # points exactly on pixel boundaries and on the crop's edges
    pred[0, :, 0] = np.arange(horizon) * res - 4.0
    pred[1, :, 1] = 4.0
    pred[2, :, :] = -4.0
    pred[3, :, 0] = np.linspace(-4.0, 4.0, horizon)
    got_full, got_half = drivable_area_compliance(torch.from_numpy(pred), torch.from_numpy(semantic), res)
    want_full, want_half = naive_dac(pred, semantic, res)
    assert got_full.tolist() == want_full
    assert got_half.tolist() == want_half
    assert not all(want_full) and any(want_full)  # the random case exercises both outcomes


def test_dac_pixel_convention() -> None:
    """A point 1 m ahead lands at row S/2 - 5, the centre column; 1 m to the left at col S/2 - 5."""
    size = 20
    semantic = torch.zeros(2, size, size, dtype=torch.uint8)
    semantic[0, 4, 10] = SemanticClass.SIDEWALK  # 1.0-1.2 m ahead, 0-0.2 m right
    semantic[1, 10, 5] = SemanticClass.VEGETATION  # 1.0 m left (col 10 - 5)
    pred = torch.tensor([[[1.1, -0.05]], [[-0.01, 0.95]]])
    full, half = drivable_area_compliance(pred, semantic, 0.2)
    assert full.tolist() == [False, False] and half.tolist() == [False, False]
    full, _ = drivable_area_compliance(pred + torch.tensor([0.0, -0.3]), semantic, 0.2)
    assert full.tolist() == [True, True]
    road = torch.full((1, size, size), int(SemanticClass.ROAD), dtype=torch.uint8)
    far = torch.tensor([[[100.0, 0.0], [0.0, -100.0]]])  # outside the crop: no violation
    assert drivable_area_compliance(far, torch.full_like(road, int(SemanticClass.SIDEWALK)), 0.2)[0].item()


def test_dac_metric_class() -> None:
    rng = np.random.default_rng(2)
    semantic = rng.integers(0, 6, (20, 30, 30)).astype(np.uint8)
    pred = rng.uniform(-3, 3, (20, 10, 2))
    metric = DrivableAreaCompliance(resolution=0.2)
    metric.update(torch.from_numpy(pred[:7]), torch.from_numpy(semantic[:7]))
    metric.update(torch.from_numpy(pred[7:]), torch.from_numpy(semantic[7:]))
    got = metric.compute()
    full, half = naive_dac(pred, semantic, 0.2)
    assert abs(float(got["dac_full"]) - np.mean(full)) < 1e-9
    assert abs(float(got["dac_half"]) - np.mean(half)) < 1e-9
    assert 0.0 <= float(got["dac_full"]) <= float(got["dac_half"]) <= 1.0


def naive_gaussian_logpdf(y: np.ndarray, mu: np.ndarray, cov: np.ndarray) -> float:
    d = y - mu
    return float(-math.log(2 * math.pi) - 0.5 * math.log(np.linalg.det(cov)) - 0.5 * d @ np.linalg.inv(cov) @ d)


def random_modes(rng: np.random.Generator, batch: int, k: int, horizon: int):  # type: ignore[no-untyped-def]
    means = rng.normal(0, 3, (batch, k, horizon, 2))
    var = rng.uniform(0.2, 1.0, (batch, k, horizon, 2))
    cxy = rng.uniform(-0.1, 0.1, (batch, k, horizon))
    cov = np.zeros((batch, k, horizon, 2, 2))
    cov[..., 0, 0], cov[..., 1, 1], cov[..., 0, 1], cov[..., 1, 0] = var[..., 0], var[..., 1], cxy, cxy
    logits = rng.normal(0, 1, (batch, k))
    logits[0, 3] = logits[0, 5] = logits[0].max() + 1  # a tie: the lower index counts as more likely
    probs = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    gt = rng.normal(0, 3, (batch, horizon, 2))
    return means, cov, probs, gt


@pytest.mark.parametrize("k", [1, 3, 12])
def test_min_k_and_nll_match_naive_loop(k: int) -> None:
    rng = np.random.default_rng(3)
    means, cov, probs, gt = random_modes(rng, 24, 12, 9)
    got = min_k_errors(torch.from_numpy(means), torch.from_numpy(probs), torch.from_numpy(gt), k)
    nll = mixture_nll(*(torch.from_numpy(a) for a in (means, cov, probs, gt)))
    for b in range(24):
        order = sorted(range(12), key=lambda m: (-probs[b, m], m))[:k]
        ades = [np.mean([np.hypot(*(means[b, m, t] - gt[b, t])) for t in range(9)]) for m in order]
        fdes = [np.hypot(*(means[b, m, -1] - gt[b, -1])) for m in order]
        assert abs(float(got["min_ade"][b]) - min(ades)) < 1e-6
        assert abs(float(got["min_fde"][b]) - min(fdes)) < 1e-6
        terms = [
            math.log(probs[b, m]) + sum(naive_gaussian_logpdf(gt[b, t], means[b, m, t], cov[b, m, t]) for t in range(9))
            for m in range(12)
        ]
        top = max(terms)
        assert abs(float(nll[b]) - (-(top + math.log(sum(math.exp(t - top) for t in terms))))) < 1e-6


def test_multimodal_metric_miss_rate() -> None:
    rng = np.random.default_rng(4)
    means, cov, probs, gt = random_modes(rng, 30, 12, 10)
    metric = MultiModalErrors(ks=(1, 3, 12))
    metric.update(*(torch.from_numpy(a) for a in (means, cov, probs, gt)))
    got = metric.compute()
    for k in (1, 3, 12):
        fde = min_k_errors(torch.from_numpy(means), torch.from_numpy(probs), torch.from_numpy(gt), k)["min_fde"]
        assert abs(float(got[f"miss_rate_{k}"]) - float((fde > 2.0).double().mean())) < 1e-12
    assert float(got["min_ade_12"]) <= float(got["min_ade_3"]) <= float(got["min_ade_1"])


def test_non_finite_predictions_fail_every_metric() -> None:
    from tridentnet.metrics.report import per_sample

    semantic = torch.ones(2, 400, 400, dtype=torch.uint8)  # all road
    gt = torch.zeros(2, 10, 2)
    pred = torch.zeros(2, 10, 2)
    pred[1, 3, 0] = float("nan")
    full, half = drivable_area_compliance(pred, semantic, resolution=0.2)
    assert full.tolist() == [True, False] and half.tolist() == [True, False]
    values = per_sample(pred, gt, semantic, 0.2)
    assert values["dac_full"].tolist() == [1.0, 0.0] and values["ade_full"][1] == float("inf")


def test_per_sample_half_metrics_by_hand() -> None:
    """ADE_HALF and DAC_HALF per sample (their drive-level intervals come from these): the first 5 of 10
    waypoints only. A sidewalk cell under waypoint 8 fails DAC_FULL, not DAC_HALF."""
    from tridentnet.metrics.report import per_sample

    semantic = torch.full((2, 400, 400), int(SemanticClass.ROAD), dtype=torch.uint8)
    gt = torch.stack([torch.arange(1, 11) * 3.0, torch.zeros(10)], -1).expand(2, 10, 2)  # straight, 3 m apart
    pred = gt.clone()
    pred[0, :, 1] = torch.arange(10.0)  # waypoint i is i metres left of the truth
    pred[1, 7] = torch.tensor([24.0, 0.0])  # waypoint 8 at 24 m ahead: row 200 - 120 = 80
    semantic[1, 80, 200] = SemanticClass.SIDEWALK
    values = per_sample(pred, gt, semantic, 0.2)
    assert values["ade_half"][0] == pytest.approx((0 + 1 + 2 + 3 + 4) / 5)
    assert values["ade_full"][0] == pytest.approx(4.5) and values["ade_half"][1] == 0.0
    assert values["dac_full"].tolist() == [1.0, 0.0] and values["dac_half"].tolist() == [1.0, 1.0]


def test_bootstrap_resamples_whole_drives() -> None:
    from tridentnet.metrics.report import bootstrap_ci

    # two drives: 99 samples at 0 and one sample at 100. A draw of two drives is (0, 0) -> mean 0, (0, 1) ->
    # 100 / 100 = 1 or (1, 1) -> 100, with chances 1/4, 1/2, 1/4; resampling samples would stay near 1
    values = np.r_[np.zeros(99), 100.0]
    groups = np.r_[np.zeros(99), 1]
    lo, hi = bootstrap_ci(values, groups, draws=2000)
    assert lo == 0.0 and hi == 100.0
    same = bootstrap_ci(np.full(10, 3.0), np.arange(10))
    assert same == (3.0, 3.0)


def test_wrong_side_rate_counts_turns_only() -> None:
    from tridentnet.metrics.report import wrong_side_rate

    gt_y = np.array([10.0, 10.0, -8.0, 5.0, 0.5])
    pred_y = np.array([9.0, -3.0, -6.0, -5.0, -1.0])
    labels = np.array(["left_turn", "sharp_left_turn", "right_turn", "lane_following", "left_turn"])
    rate, n = wrong_side_rate(pred_y, gt_y, labels)  # the lane following and the 0.5 m "turn" do not count
    assert n == 3 and rate == pytest.approx(1 / 3)


def test_turn_fraction_is_the_median_share_of_the_truths_lateral_end() -> None:
    from tridentnet.metrics.report import turn_fraction

    gt_y = np.array([10.0, 10.0, -8.0, 5.0, 0.5])
    pred_y = np.array([9.0, -3.0, -6.0, -5.0, -1.0])
    labels = np.array(["left_turn", "sharp_left_turn", "right_turn", "lane_following", "left_turn"])
    # by hand, on the three turns that count: 0.9, -0.3, 0.75 -> median 0.75
    assert turn_fraction(pred_y, gt_y, labels) == pytest.approx(0.75)
    assert np.isnan(turn_fraction(pred_y[3:4], gt_y[3:4], labels[3:4]))


def test_metrics_on_a_device_without_float64_compute_in_float32_and_sum_in_float64_on_the_cpu(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Apple's MPS has no float64: there per-sample values are float32 and the sums float64 on the CPU. The device
    is simulated by declaring the CPU float64-less; the means must match the float64 path."""
    from tridentnet.metrics import TrajectoryMetrics
    from tridentnet.metrics.baselines import follow_plan

    rng = np.random.default_rng(7)
    means, cov, probs, gt = (torch.from_numpy(a).float() for a in random_modes(rng, 40, 12, 10))
    pred = means[:, 0]
    semantic = torch.from_numpy(rng.integers(0, 6, (40, 400, 400)).astype(np.uint8))
    want = TrajectoryMetrics(0.2)
    want.update(pred, gt, semantic, means, cov, probs)
    want_values = want.compute()
    plan_xy, flags = torch.from_numpy(rng.normal(0, 10, (4, 40, 2))).float(), torch.ones(4, 40, dtype=torch.uint8)
    want_plan = follow_plan(plan_xy, flags, 20)

    for module in ("tridentnet.devices", "tridentnet.metrics.functional", "tridentnet.metrics.classes"):
        monkeypatch.setattr(f"{module}.has_float64", lambda device: False)
    assert displacement_errors(pred, gt)["ade_full"].dtype == torch.float32  # nothing float64 on the device
    assert min_k_errors(means, probs, gt, 3)["min_ade"].dtype == torch.float32
    assert mixture_nll(means, cov, probs, gt).dtype == torch.float32
    assert follow_plan(plan_xy, flags, 20).dtype == torch.float32
    torch.testing.assert_close(follow_plan(plan_xy, flags, 20), want_plan.float(), rtol=0, atol=1e-4)
    got = TrajectoryMetrics(0.2).to("cpu")  # a move onto such a device leaves the float64 states on the CPU
    for start in range(0, 40, 16):
        part = slice(start, start + 16)
        got.update(pred[part], gt[part], semantic[part], means[part], cov[part], probs[part])
    assert got.displacement.ade_full.dtype == torch.float64 and got.displacement.ade_full.device.type == "cpu"
    got_values = got.compute()
    assert got_values.keys() == want_values.keys()
    for key, value in want_values.items():
        assert got_values[key] == pytest.approx(value, rel=1e-5, abs=1e-5), key
