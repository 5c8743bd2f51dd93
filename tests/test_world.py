"""The true world's renderer and crops: a straight road renders road under the lane centre and sidewalk beside
it; a crop is exactly the world raster seen through the one pixel transform."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tridentnet.frames import crop_pixel_centres, ego_to_map
from tridentnet.osm.ingest import read_map
from tridentnet.semantic import SemanticClass
from tridentnet.world.config import WorldConfig
from tridentnet.world.displacement import DisplacementField
from tridentnet.world.render import World, build_world, road_width

STRAIGHT = """<?xml version='1.0' encoding='UTF-8'?>
<osm version='0.6'>
  <node id='1' version='1' lat='60.0' lon='25.0'/>
  <node id='2' version='1' lat='60.0' lon='25.004'/>
  <way id='1' version='1'><nd ref='1'/><nd ref='2'/>
    <tag k='highway' v='residential'/><tag k='lanes' v='2'/></way>
</osm>
"""


def test_straight_road_renders_road_lane_marking_and_sidewalk(tmp_path: Path) -> None:
    path = tmp_path / "straight.osm"
    path.write_text(STRAIGHT)
    road_map = read_map(path)
    config = WorldConfig(displacement_rms=0.0)
    world = build_world(road_map, config, noise=False)
    a, b = road_map.xy[1], road_map.xy[2]
    assert abs(a[1] - b[1]) < 1e-6  # an east-west road
    xs = np.linspace(a[0] + 20, b[0] - 20, 200)
    width = road_width(road_map.ways[0], config)  # 2 lanes of 3.25 m
    at = lambda dy: world.classes_at(np.stack([xs, np.full_like(xs, a[1] + dy)], -1))  # noqa: E731
    assert (at(-config.lane_width / 2) == SemanticClass.ROAD).all()  # the eastbound lane centre
    assert (at(+config.lane_width / 2) == SemanticClass.ROAD).all()
    assert (at(-(width / 2 + 1.0)) == SemanticClass.SIDEWALK).all()  # beside the road, both sides
    assert (at(+(width / 2 + 1.0)) == SemanticClass.SIDEWALK).all()
    centre = at(0.0)
    dashed = (centre == SemanticClass.LANE_MARKING).mean()
    assert 0.2 < dashed < 0.5  # 3 m on, 6 m off
    assert set(np.unique(centre)) <= {SemanticClass.ROAD, SemanticClass.LANE_MARKING}
    assert (at(width / 2 + config.sidewalk_width + 2.0) == SemanticClass.UNKNOWN).all()


def test_crop_is_the_world_through_the_pixel_transform() -> None:
    rng = np.random.default_rng(0)
    config = WorldConfig(resolution=0.2)
    raster = rng.integers(0, 6, (600, 700)).astype(np.uint8)
    world = World(config, raster, np.array([-50.0, 40.0]), DisplacementField(0.0, 100.0, 0))
    poses = ((np.array([20.0, -20.0]), 0.0), (np.array([15.3, -18.7]), 0.913), (np.array([30.1, -30.0]), -2.5))
    for position, yaw in poses:
        crop = world.crop(position, yaw, size=120)
        centres = ego_to_map(crop_pixel_centres(120, 0.2).reshape(-1, 2), position, yaw)
        direct = world.classes_at(centres).reshape(120, 120)
        assert (crop == direct).mean() > 0.999  # exact but for floating-point ties on pixel edges
        assert crop[0, 60] == direct[0, 60]  # forward is up


def test_displacement_field_is_smooth_and_sized() -> None:
    field = DisplacementField(rms=1.5, wavelength=250.0, seed=4)
    pts = np.random.default_rng(1).uniform(-1000, 1000, (4000, 2))
    d = field(pts)
    assert 1.0 < np.sqrt((d**2).mean(0)).mean() < 2.0
    step = field(pts + np.array([1.0, 0.0])) - d
    assert np.abs(step).max() < 0.15  # metres per metre: smooth
