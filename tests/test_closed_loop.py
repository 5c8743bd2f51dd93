"""Closed loop (runtime.closed_loop): the controller and the car model against hand-worked cases, the score of a
hand-made drive on a hand-made world, drives of a town's routes, and bad input in one line."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tridentnet.cli import main
from tridentnet.drive.simulator import Drive
from tridentnet.osm.ingest import read_map
from tridentnet.osm.planner import Planner
from tridentnet.runtime import closed_loop as cl
from tridentnet.semantic import SemanticClass
from tridentnet.world.config import WorldConfig
from tridentnet.world.displacement import DisplacementField
from tridentnet.world.render import World


def test_pure_pursuit_against_its_definition() -> None:
    """A straight path: no steering. A goal at angle theta and distance l: curvature 2 sin(theta) / l (Coulter),
    so tan(delta) = wheelbase x curvature."""
    straight = np.column_stack([np.arange(1.0, 31.0), np.zeros(30)])
    assert cl.pure_pursuit(straight, 8.0, 2.7) == pytest.approx(0.0, abs=1e-12)
    theta, lookahead = math.radians(20.0), 10.0
    ray = np.outer(np.arange(1.0, 21.0), [math.cos(theta), math.sin(theta)])  # the goal on this ray at 10 m
    want = math.atan(2.7 * 2.0 * math.sin(theta) / lookahead)
    assert cl.pure_pursuit(ray, lookahead, 2.7) == pytest.approx(want, rel=1e-9)
    assert cl.pure_pursuit(ray * [1, -1], lookahead, 2.7) == pytest.approx(-want, rel=1e-9)  # right: negative


def test_the_bicycle_model_drives_the_circle_of_its_steering() -> None:
    """At a fixed road-wheel angle the rear axle runs on a circle of radius wheelbase / tan(delta): after a
    quarter of its circumference the yaw has turned by 90 degrees and the car is one radius across."""
    wheelbase, delta, v = 2.7, 0.3, 5.0
    radius = wheelbase / math.tan(delta)
    state = cl.CarState(0.0, 0.0, 0.0, v, delta)
    steps = 20_000
    dt = (math.pi / 2 * radius / v) / steps
    for _ in range(steps):
        state = cl.bicycle_step(state, delta, 0.0, dt, wheelbase)
    assert state.yaw == pytest.approx(math.pi / 2, abs=1e-6)
    assert (state.x, state.y) == pytest.approx((radius, radius), abs=1e-4)


def _straight_map(tmp_path: Path) -> Path:
    """A two-way residential street 200 m long, due east (three nodes), as OSM XML."""
    lat, lon = 60.17, 24.94
    per_m = 1.0 / (111_320.0 * math.cos(math.radians(lat)))
    nodes = "".join(f'<node id="{i + 1}" lat="{lat}" lon="{lon + x * per_m:.9f}" version="1"/>'
                    for i, x in enumerate((0.0, 100.0, 200.0)))
    way = ('<way id="10" version="1"><nd ref="1"/><nd ref="2"/><nd ref="3"/>'
           '<tag k="highway" v="residential"/></way>')
    path = tmp_path / "street.osm"
    path.write_text(f'<?xml version="1.0"?><osm version="0.6">{nodes}{way}</osm>')
    return path


def test_the_score_of_a_drive_straight_off_the_road_at_a_known_point(tmp_path: Path) -> None:
    """A hand-made world: the street paved for its first 50 m only (sidewalk beyond), no displacement. A car
    drives its right lane 1.5 m right of the centre line, from the start 100 m east at 10 m/s. Worked by hand:
    completion 100 / 200 = 0.5; a corner (3.65 m ahead of the rear axle) is off once the axle passes 46.35 m:
    54 steps of 1 m; the car's middle (1.35 m ahead) once past 48.65 m: one infraction; never on the wrong side;
    the composite 0.5 x 0.65."""
    road_map = read_map(_straight_map(tmp_path))
    route = Planner(road_map).route(1, 3)
    start, end = road_map.node_xy([1, 3])
    config = WorldConfig()
    res = config.resolution
    origin = np.array([start[0] - 20.0, start[1] + 20.0])
    raster = np.full((int(40 / res), int(240 / res)), int(SemanticClass.SIDEWALK), np.uint8)
    raster[int(16 / res): int(24 / res), : int(70 / res)] = int(SemanticClass.ROAD)  # y within 4 m, x < 50 m
    world = World(config, raster, origin, DisplacementField(0.0, 100.0, 0))
    path = np.column_stack([start[0] + 0.25 * np.arange(801), np.full(801, start[1])])
    assert path[-1] == pytest.approx(end, abs=0.5)
    dummy = np.zeros(1)
    drive = Drive(dummy, path[:1], dummy, dummy, path[:1], dummy, np.zeros((1, 3)), path, dummy, dummy)
    expert = cl.Expert(drive, path, np.arange(801) * 0.25, np.full(801, 10.0), [])
    x = start[0] + np.arange(101.0)  # 1 m a step at 10 Hz
    states = np.column_stack([x, np.full(101, start[1] - 1.5), np.zeros(101), np.full(101, 10.0), np.zeros(101)])
    result = cl.DriveResult("hand", np.arange(101) * 0.1, states, [], 0, "timeout", np.zeros(101))
    got = cl.score(result, road_map, world, route, expert, cl.ClosedLoopConfig())
    assert got["completion"] == pytest.approx(0.5, abs=0.25 / 200)
    assert got["offroad_m"] == pytest.approx(54.0) and got["offroad_s"] == pytest.approx(5.4)
    assert got["offroad_episodes"] == 1 and got["wrong_side_m"] == 0.0
    assert got["expert_gap_mean_m"] == pytest.approx(1.5) and got["max_lateral_accel"] == 0.0
    assert got["score"] == pytest.approx(got["completion"] * 0.65)
    wrong = states.copy()
    wrong[:, 1] = start[1] + 1.5  # the left lane of the two-way street: 1.5 m left of its centre line
    got = cl.score(dataclasses.replace(result, states=wrong), road_map, world, route, expert, cl.ClosedLoopConfig())
    assert got["wrong_side_m"] == pytest.approx(101.0) and got["wrong_side_share"] == pytest.approx(1.0)
    assert got["score"] == pytest.approx(0.0)


@pytest.fixture(scope="module")
def town_data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from tridentnet.generate.generator import generate, preset_config
    from tridentnet.osm.town import TownConfig, write_town

    folder = tmp_path_factory.mktemp("closed-loop")
    town = folder / "town.osm"
    write_town(town, TownConfig(blocks_x=4, blocks_y=4, seed=2))
    config = dataclasses.replace(preset_config("nominal", 300, 0), samples={"train": 100, "test": 200})
    generate(town, folder / "data", config, workers=1)
    return town, folder / "data"


def test_the_expert_is_the_ceiling_and_the_baselines_drive(town_data: tuple[Path, Path]) -> None:
    """On a town's test routes: the expert's own drive completes every route with no infraction; the baselines
    run faster than real time and end their drives; the road-centre policy, which reads the crop, drives the
    wrong side less than following the OSM line does."""
    town, data = town_data
    road_map = read_map(town)
    world, sample, _, routes = cl.test_routes(data, road_map, 3)
    assert routes
    policies = {"expert": None, "follow-plan": cl.follow_plan_policy,
                "road-centre": cl.road_centre_policy(world.config.resolution)}
    report = cl.run_routes(policies, road_map, world, sample, routes, cl.ClosedLoopConfig(), progress=False)
    expert = report["policies"]["expert"]["summary"]
    assert expert["completion"]["mean"] > 0.99 and expert["arrived"]["mean"] == 1.0
    assert expert["wrong_side_m"]["mean"] == 0.0 and expert["red_runs"]["mean"] == 0.0
    for name in ("follow-plan", "road-centre"):
        p = report["policies"][name]
        assert p["real_time_factor"] > 1.0 and len(p["drives"]) == len(routes)
        assert all(d["ended"] in ("arrived", "timeout", "off the drivable area", "no route from here")
                   for d in p["drives"])
    assert report["policies"]["road-centre"]["summary"]["wrong_side_m"]["mean"] < \
        report["policies"]["follow-plan"]["summary"]["wrong_side_m"]["mean"]


def test_drive_model_command_writes_its_report_and_pictures(town_data: tuple[Path, Path], model_file: Path,
                                                           tmp_path: Path) -> None:
    town, data = town_data
    out = tmp_path / "cl"  # the GIF inside the --out this run makes
    assert main(["drive-model", "--data", str(data), "--map", str(town), "--drives", "1", "--out", str(out),
                 "--model", f"stpf={model_file}", "--baselines", "expert", "--selection", "prior",
                 "--backend", "eager", "--precision", "fp32", "--video", str(out / "drive.gif")]) == 0
    report = json.loads((out / "closed-loop.json").read_text())
    assert set(report["policies"]) == {"expert", "stpf (prior)"} and report["fast_paths"] == {"stpf": "fp32/eager"}
    assert (out / "worst-stpf-prior.png").is_file() and (out / "worst-expert.png").is_file()
    from PIL import Image

    with Image.open(out / "drive.gif") as gif:
        assert getattr(gif, "n_frames", 1) > 5  # an animated GIF's frame count



def test_the_raster_baseline_drives_beside_a_graph_model(town_data: tuple[Path, Path], model_file: Path,
                                                         tmp_path: Path) -> None:
    """Two models in one command (each ``--model`` flag kept), the raster baseline among them: the online inputs
    draw its route raster at every step, so it drives like any other policy."""
    import torch

    from tridentnet.models import ModelConfig, build_model
    from tridentnet.models.io import save_model

    town, data = town_data
    raster = tmp_path / "raster.safetensors"
    torch.manual_seed(0)
    save_model(build_model(ModelConfig(model="tridentnet")), raster)
    out = tmp_path / "cl"
    assert main(["drive-model", "--data", str(data), "--map", str(town), "--drives", "1", "--out", str(out),
                 "--model", f"stpf={model_file}", "--model", f"raster={raster}", "--baselines", "none",
                 "--selection", "drivable", "--backend", "eager", "--precision", "fp32"]) == 0
    report = json.loads((out / "closed-loop.json").read_text())
    assert set(report["policies"]) == {"stpf (drivable)", "raster (drivable)"}
    drive = report["policies"]["raster (drivable)"]["drives"][0]
    assert drive["ended"] in ("arrived", "timeout", "off the drivable area", "no route from here")
    assert report["fast_paths"] == {"stpf": "fp32/eager", "raster": "fp32/eager"}

def test_bad_input_is_one_line(town_data: tuple[Path, Path], tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    """A model of another geometry, a data set with no drives in the split, a semantic map of another place,
    an unknown baseline: one line each, nothing written."""
    import torch

    from tridentnet.models import ModelConfig, build_model
    from tridentnet.models.config import GraphEncoderConfig
    from tridentnet.models.io import save_model

    town, data = town_data
    other = tmp_path / "other.safetensors"
    torch.manual_seed(0)
    save_model(build_model(ModelConfig(graph=GraphEncoderConfig(traversed=10, planned=10))), other)
    far = tmp_path / "far.png"
    from PIL import Image

    Image.new("RGB", (50, 50), (128, 64, 128)).save(far)
    far.with_suffix(".pgw").write_text("1\n0\n0\n-1\n900000\n900000\n")
    cases = {"planned": ["--model", f"x={other}", "--baselines", "none"],
             "no drives": ["--split", "nowhere"],
             "does not overlap": ["--semantic", str(far)],
             "choose among": ["--baselines", "expert,teleport"]}
    for message, args in cases.items():
        out = tmp_path / f"out-{len(message)}"
        assert main(["drive-model", "--data", str(data), "--map", str(town), "--drives", "1", "--out", str(out),
                     *args]) == 2, message
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
        assert not out.exists() or not any(out.iterdir())


def test_open_loop_beside_closed_loop_and_their_rank_correlation() -> None:
    """Three policies whose open-loop ADE order is the closed-loop score's reversed: Spearman -1 (ADE counted
    better when lower); their DAC order the same as the score's: +1."""
    def summary(score: float) -> dict:
        return {"summary": {"score": {"mean": score}, "completion": {"mean": score}}}

    report = {"policies": {"m (drivable)": summary(0.9), "m (prior)": summary(0.5), "follow-plan": summary(0.1)}}
    evaluation = {"results": {"M": {"ade_full": 3.0, "dac_full": 0.9},
                              "prior arg-max": {"ade_full": 2.0, "dac_full": 0.8},
                              "follow the plan": {"ade_full": 1.0, "dac_full": 0.7}}}
    got = cl.open_vs_closed(report, {"m": evaluation})
    assert set(got["rows"]) == {"m (drivable)", "m (prior)", "follow-plan"}
    assert got["spearman_ade_full_vs_score"] == pytest.approx(-1.0)
    assert got["spearman_dac_full_vs_score"] == pytest.approx(1.0)
    assert got["orders"]["closed_loop_score"] == ["m (drivable)", "m (prior)", "follow-plan"]
