"""The study's analyses against hand-worked cases: branch geometry and labels, the GPS course, the worst
waypoint's place, the figure rule, the claim verdicts, and the ablations' inputs really cut off."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from tridentnet.generate.samples import SampleConfig, gps_course, plan_graph
from tridentnet.study.conditioning import _point_along, branches, polyline_distance
from tridentnet.study.predictions import Predictions, dac_failures, worst_waypoint
from tridentnet.study.report import COLUMNS, comparison, table, verdict


def test_distance_to_a_polyline_and_a_point_along_it() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    assert polyline_distance(line, np.array([5.0, 3.0])) == pytest.approx(3.0)  # above the first leg
    assert polyline_distance(line, np.array([12.0, 5.0])) == pytest.approx(2.0)  # beside the second
    assert polyline_distance(line, np.array([-3.0, -4.0])) == pytest.approx(5.0)  # off the first end: to (0, 0)
    assert _point_along(line, 15.0) == pytest.approx([10.0, 5.0])
    assert _point_along(line, 99.0) == pytest.approx([10.0, 10.0])  # past the end: the last point


def test_gps_course_is_causal_held_while_standing_and_turns_with_the_car() -> None:
    east = np.column_stack([np.arange(12.0), np.zeros(12)])  # 1 m a frame eastwards
    stand = np.repeat(east[-1:], 5, axis=0)  # five frames standing
    north = east[-1] + np.column_stack([np.zeros(12), np.arange(1.0, 13.0)])  # then north
    course = gps_course(np.concatenate([east, stand, north]), base=5.0)
    assert course[:17] == pytest.approx(0.0)  # east; before 5 m the first course; held while standing
    assert course[-1] == pytest.approx(math.pi / 2)  # 5 m of northward fixes behind the last one
    assert 0 < course[19] < math.pi / 2  # turning: the fix 5 m back is still on the eastward leg


def test_a_plan_graph_turned_by_a_given_heading() -> None:
    nodes = np.column_stack([np.zeros(5), np.arange(0.0, 25.0, 5.0)])  # a route northwards
    graph = plan_graph(nodes, nodes[:, 1], [set() for _ in nodes], np.array([1.0, 7.0]), 7.0, SampleConfig(),
                       heading=0.0)  # turned by east: ego x is east, y north
    poses = {int(k): v["pose"][:2] for k, v in graph["road_network"]["nodes"].items()}
    assert poses[2] == pytest.approx([-1.0, 3.0]) and poses[0] == pytest.approx([-1.0, -7.0])
    along = plan_graph(nodes, nodes[:, 1], [set() for _ in nodes], np.array([1.0, 7.0]), 7.0, SampleConfig())
    assert {int(k): v["pose"][:2] for k, v in along["road_network"]["nodes"].items()}[2] == pytest.approx([3.0, 1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def test_branches_at_a_town_junction_are_labelled_by_their_turn(tmp_path: Path) -> None:
    from tridentnet.osm.ingest import read_map
    from tridentnet.osm.planner import Route
    from tridentnet.osm.town import TownConfig, write_town

    write_town(tmp_path / "t.osm", TownConfig(blocks_x=4, blocks_y=4, seed=1, oneway_probability=0.0,
                                              missing_street_probability=0.0))
    road_map = read_map(tmp_path / "t.osm")
    checked = 0
    for junction, degree in road_map.degree.items():
        if degree != 4:
            continue
        before = next(iter(road_map.graph.predecessors(junction)))
        ahead = [n for n in road_map.graph.successors(junction) if n != before]
        way_in = road_map.xy[junction] - road_map.xy[before]
        own = min(ahead, key=lambda n: abs(_cross(way_in, road_map.xy[n] - road_map.xy[junction])))  # straight on
        nodes = [before, junction, own]
        found = branches(road_map, Route(nodes, road_map.node_xy(nodes), 0.0), 1)
        if len(found) < 3:
            continue  # a branch that ends within 30 m (a dead end near the town's edge)
        assert found[0].original and found[0].maneuver == "straight"
        for b in found[1:]:
            step = b.route.xy[2] - road_map.xy[junction]
            side = _cross(way_in, step)  # > 0: the first step goes to the left of the way in
            assert b.maneuver == ("left" if side > 0 else "right")
            assert b.route.nodes[:2] == [before, junction] and b.route.length > 30.0
        checked += 1
    assert checked >= 2


def _predictions(errors_at: list[int], off: list[int]) -> Predictions:
    n, h = len(errors_at), 4
    target = np.zeros((n, h, 2))
    trajectory = np.zeros((n, h, 2))
    for i, k in enumerate(errors_at):
        trajectory[i, :, 0] = 0.1 * np.arange(h)  # small errors growing along the trajectory
        trajectory[i, k, 0] = 5.0 + i  # the worst at k
    off_road = np.zeros((n, h), bool)
    for i, count in enumerate(off):
        off_road[i, :count] = True
    return Predictions(trajectory, trajectory[:, None], np.ones((n, 1)), target, off_road, np.arange(n))


def test_the_worst_waypoints_place_and_the_figure_rule() -> None:
    p = _predictions([3, 3, 0, 3, 1], [0, 2, 2, 0, 1])
    worst = worst_waypoint(p)
    assert worst["share_by_waypoint"] == pytest.approx([0.2, 0.2, 0.0, 0.6])
    assert worst["last"] == pytest.approx(0.6) and worst["last_vs_likeliest_other"] == pytest.approx(2.0)
    # most waypoints off the road first (rows 1 and 2, two each: the larger ADE first), then row 4; never row 0
    assert dac_failures(p, 5) == [2, 1, 4]


def _stats(mean: float, std: float | None, ci: tuple[float, float] = (0.0, 0.0)) -> dict:
    return {"name": "m", "row": {"ade_full": {"mean": mean, "std": std}}, "ci": {"ade_full": list(ci)}}


def test_claim_verdicts_count_a_difference_within_its_noise_as_a_tie() -> None:
    one = ("ade_full",)
    assert comparison(_stats(1.0, 0.01), _stats(1.2, 0.01), one)["ade_full"] == "better"
    assert comparison(_stats(1.0, 0.3), _stats(1.2, 0.3), one)["ade_full"] == "tie"  # 0.2 < sqrt(0.18)
    assert comparison(_stats(1.3, None, (1.25, 1.35)), _stats(1.0, None, (0.95, 1.05)), one)["ade_full"] == "worse"
    # three seeds (0.787, 0.693, 1.294: sd 0.323) against one: the one seed is taken to spread as much, so
    # 0.924 - 0.716 = 0.208 < sqrt(2) x 0.323 is a tie, not the drive-level intervals' "worse" (0.208 > 0.095)
    three = _stats(0.924, 0.323, (0.82, 1.03))
    assert comparison(three, _stats(0.716, None, (0.63, 0.80)), one)["ade_full"] == "tie"
    assert comparison(_stats(0.716, None, (0.63, 0.80)), three, one)["ade_full"] == "tie"  # either way round
    assert comparison(_stats(1.5, 0.05, (1.4, 1.6)), _stats(1.0, None, (0.8, 1.2)), one)["ade_full"] == "worse"
    # seeds that agree do not make one seed steadier than its drives: the intervals' noise (0.15) stays
    assert comparison(_stats(1.12, 0.01, (0.9, 1.3)), _stats(1.0, None, (0.9, 1.1)), one)["ade_full"] == "tie"
    assert verdict({"ade_full": "better", "fde": "better"}, {"ade_full": "better", "fde": "better"}) == "holds"
    assert verdict({"ade_full": "better", "fde": "tie"}, {"ade_full": "better", "fde": "better"}) == \
        "cannot tell here"
    assert verdict({"ade_full": "worse", "fde": "tie"}, {"ade_full": "better", "fde": "better"}) == "does not hold"
    # one seed and no interval (ADE_HALF): 0.9 against 0.5 is not called a tie, nor judged
    half = {"name": "m", "row": {"ade_half": {"mean": 0.9, "std": None}}, "ci": {}}
    assert comparison(half, {**half, "row": {"ade_half": {"mean": 0.5, "std": None}}}, ("ade_half",)) == {
        "ade_half": "not judged (one seed, no interval)"}
    assert verdict({"ade_half": "not judged (one seed, no interval)"}, {"ade_half": "better"}) == "cannot tell here"


def _report(model: float, plan: float) -> dict:
    scores = {c: model for c in COLUMNS}
    reference = {c: plan for c in scores}
    return {"results": {"M": {**scores, "ci95": {c: [model - 0.1, model + 0.1] for c in scores}},
                        "ground truth": dict(reference), "follow the plan": dict(reference),
                        "constant velocity": dict(reference)}}


def test_a_table_shows_the_seeds_spread_but_none_for_reference_rows_the_runs_agree_on() -> None:
    lines = table("t", {}, {"m": [_report(1.0, 3.0), _report(2.0, 3.0)]}, "prior").splitlines()
    assert lines[4].startswith("| M | 2 | 1.500 ± 0.707 [1.40, 1.60] | ")  # sd of (1, 2): sqrt(0.5)
    assert lines[5] == "| ground truth | | " + " | ".join(["3.000"] * 6) + " |"
    lines = table("t", {}, {"m": [_report(1.0, 3.0), _report(1.0, 5.0)]}, "prior").splitlines()
    assert lines[6].startswith("| follow the plan | | 4.000 ± 1.414 | ")  # runs on different test splits show it
    lines = table("t", {}, {"m": [_report(1.0, 0.1)] * 3}, "prior").splitlines()  # three equal 0.1: the
    assert lines[5] == "| ground truth | | " + " | ".join(["0.100"] * 6) + " |"  # sd 1.7e-17, from rounding


@pytest.mark.parametrize("inputs", ["plan", "map"])
def test_an_ablated_input_never_reaches_the_output(inputs: str) -> None:
    from tridentnet.models.config import ModelConfig
    from tridentnet.models.networks import build_model
    from tridentnet.runtime.bench import example_batch

    torch.manual_seed(0)
    full = build_model(ModelConfig()).eval()
    cut = build_model(ModelConfig(inputs=inputs)).eval()  # type: ignore[arg-type]
    cut.load_state_dict(full.state_dict())  # the same weights, one input cut off
    a = example_batch(ModelConfig(), 2)
    b = dict(a)
    if inputs == "plan":  # no map: another crop changes nothing
        b["semantic"] = torch.flip(a["semantic"], dims=[-1])
    else:  # no plan: another plan changes nothing
        b["plan"] = a["plan"] * torch.tensor([-1.0, 1.0, 1.0])
    with torch.inference_mode():
        assert torch.equal(cut.generate(a).means, cut.generate(b).means)
        assert not torch.allclose(full.generate(a).means, full.generate(b).means)
    assert cut.config.name == f"TridentNetV2-STPF ({inputs} only)"
