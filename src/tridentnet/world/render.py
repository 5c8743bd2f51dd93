"""The true world of a map and its semantic raster (docs/design.md §4 classes), rendered once at 0.2 m/px.

OSM is coarse: the true road geometry is OSM's moved by a smooth random displacement field. Roads get
widths from their lane counts, junctions a paved disc, dead ends a turning circle, urban roads sidewalks
(others a vegetation verge), lanes dashed or solid markings, crossings zebra crosswalks; OSM's vegetation
polygons and mapped sidewalks are drawn too. Optional perception noise (misclassified blobs, unmapped
holes) mimics an automatically built semantic map. A crop is one affine warp of the raster (:meth:`World.crop`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from tridentnet.frames import crop_affine, map_to_raster
from tridentnet.geometry import GEOMETRY
from tridentnet.osm.ingest import FEATURE_CROSSING, RoadMap, Way
from tridentnet.semantic import SemanticClass
from tridentnet.world.config import WorldConfig
from tridentnet.world.displacement import DisplacementField
from tridentnet.world.geometry import dashes, offset, resample, tangents
from tridentnet.world.roads import true_roads

_SHIFT = 2  # OpenCV fixed-point bits: quarter-pixel precision


def road_width(way: Way, config: WorldConfig) -> float:
    return max(1, way.lanes) * config.lane_width


def right_lane_offset(way: Way, config: WorldConfig) -> float:
    """Metres right of the road centre line of the rightmost lane's centre (right-hand traffic)."""
    width = road_width(way, config)
    if way.oneway == 0 and way.lanes < 2:
        return 0.0
    return width / 2 - config.lane_width / 2


@dataclass
class World:
    config: WorldConfig
    raster: np.ndarray  # (H, W) uint8 class ids, north up
    origin: np.ndarray  # (x0, y1): map coordinates of the raster's top-left corner
    field: DisplacementField
    roads: RoadMap | None = None  # the roads it was rendered from (world.roads: OSM's as the world has them)

    @property
    def resolution(self) -> float:
        """Metres a pixel."""
        return self.config.resolution

    def true_points(self, osm_points: np.ndarray, step: float = 2.0) -> np.ndarray:
        """The true (displaced) geometry of an OSM polyline, densified every ``step`` metres first."""
        dense = _densify_edges(osm_points, step)
        return self.field.true_position(dense)

    def to_pixel(self, points: np.ndarray) -> np.ndarray:
        """Continuous (col, row) raster coordinates (OpenCV's: pixel centres at integers) of map points."""
        return map_to_raster(points, self.origin, self.config.resolution)

    def classes_at(self, points: np.ndarray) -> np.ndarray:
        """Class ids at map points (N, 2); outside the raster: unknown."""
        cr = np.floor(self.to_pixel(points) + 0.5).astype(np.int64)
        h, w = self.raster.shape
        inside = (cr[:, 0] >= 0) & (cr[:, 0] < w) & (cr[:, 1] >= 0) & (cr[:, 1] < h)
        out = np.zeros(len(points), np.uint8)
        out[inside] = self.raster[cr[inside, 1], cr[inside, 0]]
        return out

    def crop(self, position: np.ndarray, yaw: float, size: int = GEOMETRY.crop_size,
             resolution: float | None = None) -> np.ndarray:
        """Ego-centric class-id crop (size, size) at a pose."""
        return crop_raster(self.raster, self.origin, self.config.resolution, position, yaw, size,
                           resolution or self.config.resolution)


def crop_raster(raster: np.ndarray, origin: np.ndarray, raster_resolution: float, position: np.ndarray, yaw: float,
                size: int, resolution: float) -> np.ndarray:
    """Ego-centric class-id crop (size, size) of a north-up raster whose top-left corner is ``origin``: one
    nearest-neighbour affine warp (outside the raster: unknown)."""
    matrix = crop_affine(position, yaw, size, resolution, origin, raster_resolution)
    return cv2.warpAffine(raster, matrix, (size, size), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _densify_edges(points: np.ndarray, step: float) -> np.ndarray:
    pieces = [resample(points[i : i + 2], step)[:-1] for i in range(len(points) - 1)]
    return np.concatenate([*pieces, points[-1:]]) if pieces else points.copy()


class _Canvas:
    def __init__(self, world: World) -> None:
        self.world = world
        self.r = world.config.resolution

    def _pts(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(np.round(self.world.to_pixel(points) * (1 << _SHIFT)).astype(np.int32))

    def line(self, points: np.ndarray, width_m: float, cls: int) -> None:
        thickness = max(1, round(width_m / self.r))
        cv2.polylines(self.world.raster, [self._pts(points)], False, int(cls), thickness, cv2.LINE_8, _SHIFT)

    def polygon(self, points: np.ndarray, cls: int) -> None:
        cv2.fillPoly(self.world.raster, [self._pts(points)], int(cls), cv2.LINE_8, _SHIFT)

    def disc(self, centre: np.ndarray, radius_m: float, cls: int) -> None:
        c = self._pts(centre[None])[0]
        cv2.circle(self.world.raster, (int(c[0]), int(c[1])), round(radius_m / self.r * (1 << _SHIFT)),
                   int(cls), -1, cv2.LINE_8, _SHIFT)


def build_world(road_map: RoadMap, config: WorldConfig | None = None, noise: bool = True) -> World:
    """Render the true world of a road map: OSM's roads as the world has them (``world.roads``: lane counts off,
    ways closed and paved over as pedestrian streets, where the config says so)."""
    config = config or WorldConfig()
    osm = road_map
    road_map, closed = true_roads(osm, config)
    lo, hi = road_map.bounds()
    lo, hi = lo - config.margin, hi + config.margin
    shape = (int(np.ceil((hi[1] - lo[1]) / config.resolution)), int(np.ceil((hi[0] - lo[0]) / config.resolution)))
    field = DisplacementField(config.displacement_rms, config.displacement_wavelength, config.seed)
    world = World(config, np.zeros(shape, np.uint8), np.array([lo[0], hi[1]]), field, road_map)
    canvas = _Canvas(world)
    ways = [(way, world.true_points(road_map.node_xy(way.nodes))) for way in road_map.ways]

    for polygon in road_map.vegetation:
        canvas.polygon(world.true_points(polygon, 5.0), SemanticClass.VEGETATION)
    shut = [(way, world.true_points(road_map.node_xy(way.nodes))) for way in closed]
    for way, pts in ways + shut:  # verges and sidewalks below the road
        width = road_width(way, config)
        if way.sidewalk:
            canvas.line(pts, width + 2 * config.sidewalk_width, SemanticClass.SIDEWALK)
        else:
            canvas.line(pts, width + 2 * config.verge_width, SemanticClass.VEGETATION)
    for sidewalk in road_map.sidewalks:
        canvas.line(world.true_points(sidewalk), 2.0, SemanticClass.SIDEWALK)
    for way, pts in shut:  # a closed street: paved for walking, no road
        canvas.line(pts, road_width(way, config), SemanticClass.SIDEWALK)
    dead_ends = osm.turning_places(config.turning_min_stub)  # where drives can turn round (OSM's, as routes do)
    for node in dead_ends:  # the kerb of a turning circle
        canvas.disc(world.true_points(road_map.xy[node][None])[0],
                    config.turning_circle_radius + config.sidewalk_width, SemanticClass.SIDEWALK)
    for way, pts in ways:
        canvas.line(pts, road_width(way, config), SemanticClass.ROAD)
    for way, pts in ways:
        _markings(canvas, way, pts, config)
    junctions = _junction_radii(road_map, config)
    for node, radius in junctions.items():
        canvas.disc(world.true_points(road_map.xy[node][None])[0], radius, SemanticClass.ROAD)
    for node in dead_ends:
        canvas.disc(world.true_points(road_map.xy[node][None])[0], config.turning_circle_radius, SemanticClass.ROAD)
    _crosswalks(canvas, road_map, world, config)
    if noise:
        _perception_noise(world, config)
    return world


def _markings(canvas: _Canvas, way: Way, pts: np.ndarray, config: WorldConfig) -> None:
    """Centre line and lane dividers of one way (dashed, but a solid centre line on 4+ lane roads)."""
    lanes, lane = max(1, way.lanes), config.lane_width
    if lanes < 2:
        return
    dense = resample(pts, 0.5)
    width = lanes * lane
    for k in range(1, lanes):
        d = -width / 2 + k * lane
        line = offset(dense, d)
        centre = way.oneway == 0 and abs(d) < 1e-6
        if centre and lanes >= 4:
            canvas.line(line, config.marking_width, SemanticClass.LANE_MARKING)
        else:
            for dash in dashes(line, config.dash_on, config.dash_off):
                canvas.line(dash, config.marking_width, SemanticClass.LANE_MARKING)


def _junction_radii(road_map: RoadMap, config: WorldConfig) -> dict[int, float]:
    width: dict[int, float] = {}
    for way in road_map.ways:
        for n in way.nodes:
            width[n] = max(width.get(n, 0.0), road_width(way, config))
    return {n: width[n] / 2 + config.junction_margin for n, d in road_map.degree.items() if d >= 3}


def _crosswalks(canvas: _Canvas, road_map: RoadMap, world: World, config: WorldConfig) -> None:
    for way in road_map.ways:
        width = road_width(way, config)
        for i, node in enumerate(way.nodes):
            if FEATURE_CROSSING not in road_map.features.get(node, ()):
                continue
            ids = list(dict.fromkeys(way.nodes[max(0, i - 1) : i + 2]))  # the node and its neighbours
            pts = world.true_points(road_map.node_xy(ids))
            centre = world.true_points(road_map.xy[node][None])[0]
            t = tangents(pts)[np.argmin(np.linalg.norm(pts - centre, axis=1))]
            n = np.array([-t[1], t[0]])
            half = config.crosswalk_length / 2
            for j in range(int(width / (2 * config.stripe)) + 1):
                a0 = -width / 2 + 2 * j * config.stripe
                a1 = min(a0 + config.stripe, width / 2)
                if a1 <= a0:
                    continue
                quad = np.stack([centre - half * t + a0 * n, centre + half * t + a0 * n,
                                 centre + half * t + a1 * n, centre - half * t + a1 * n])
                canvas.polygon(quad, SemanticClass.CROSSWALK)


def _perception_noise(world: World, config: WorldConfig) -> None:
    rng = np.random.default_rng([config.seed, 11])
    h, w = world.raster.shape
    area_km2 = h * w * config.resolution**2 / 1e6
    canvas = _Canvas(world)
    corner = world.origin
    for count, classes, radius in ((config.noise_blobs_per_km2, (1, 2, 3, 4, 5), (0.3, 1.5)),
                                   (config.noise_holes_per_km2, (0,), (0.5, 3.0))):
        n = int(rng.poisson(count * area_km2))
        xs = corner[0] + rng.uniform(0, w * config.resolution, n)
        ys = corner[1] - rng.uniform(0, h * config.resolution, n)
        rs = rng.uniform(*radius, n)
        cs = rng.choice(classes, n)
        for x, y, r, c in zip(xs, ys, rs, cs, strict=True):
            canvas.disc(np.array([x, y]), float(r), int(c))
