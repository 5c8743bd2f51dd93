"""The online generator: pose in, 12 modes out, at the car's rate (``OnlineGenerator.step``).

Each step builds the plan graph and the semantic crop exactly as the dataset generator does (the same
functions: ``generate.samples.plan_graph`` and the semantic source's ``crop``), so a model sees online what it
saw in training. Everything ``step`` needs is in memory: the map, the route, the semantic raster.

Frames: poses, GPS positions and headings are in the map's local metric frame (east, north metres from the
OSM file's centre; ``RoadMap.frame.to_xy`` converts lat/lon), yaw counter-clockwise from east. Predictions come
back in the ego frame (x forward, y left) and in the map frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tridentnet.api import Model, Prediction, Sample
from tridentnet.data.plan import plan_from_graph
from tridentnet.errors import TridentError
from tridentnet.frames import ego_to_map
from tridentnet.generate.samples import TRACK_WINDOW_M, RasterPlans, RoutePlan, SampleConfig, SemanticSource
from tridentnet.geometry import Geometry, check_same
from tridentnet.osm.ingest import RoadMap
from tridentnet.osm.planner import Planner, Route
from tridentnet.world.config import WorldConfig
from tridentnet.world.raster import SemanticRaster  # noqa: F401  (re-exported: the README's import)


@dataclass(frozen=True)
class OnlineConfig:
    replan_distance_m: float = 20.0  # re-plan (Dijkstra from here) when the GPS is this far from the route
    arrive_distance_m: float = 5.0  # the destination is reached within this distance (along the route)
    track_window_m: float = TRACK_WINDOW_M  # the route's stretch searched for the ego, around the last match
    sample: SampleConfig = field(default_factory=SampleConfig)
    # OpenCV's threads for the crop (cv2.setNumThreads, process-wide; None leaves them): one 400 x 400 warp is
    # faster on one, and OpenCV's pool left spinning slows the model's next call (2 AVX2 cores, int8/onnx:
    # step p50 8.3 -> 6.9 ms, p99 12.2 -> 8.9 ms; results/speed/README.md)
    opencv_threads: int | None = 1


@dataclass
class OnlineStep:
    """What one ``step`` returns."""

    prediction: Prediction  # modes, probabilities, the chosen mode, ego frame
    trajectory_map: np.ndarray  # (H, 2) the chosen mode's trajectory in the map frame
    modes_map: np.ndarray  # (K, H, 2) every mode in the map frame
    sample: Sample  # the model's input (plan graph and crop) of this step
    graph: dict  # the plan graph as the dataset JSON stores it
    route_s: float  # metres along the route
    remaining_m: float  # metres of route left
    arrived: bool
    replanned: bool
    latency_s: float  # wall time of this step


class OnlineGenerator:
    """A trained model driven by live poses along a route to a destination."""

    def __init__(self, model: Model | None, road_map: RoadMap, semantic: SemanticSource, *,
                 route: Route | None = None, destination: int | tuple[float, float] | None = None,
                 start: int | tuple[float, float] | None = None, config: OnlineConfig | None = None,
                 rasters: bool = False) -> None:
        """``model`` None: the inputs alone (``inputs``), for a policy that is not a model (closed loop);
        ``rasters``: draw the raster plan into them even so (a policy that runs the raster baseline itself)."""
        self.model, self.map, self.semantic = model, road_map, semantic
        self.config = config or OnlineConfig()
        sample = self.config.sample
        raster = rasters or (model is not None and model.net.plan_key == "raster")
        if model is not None:
            check_same(model.config.geometry, Geometry(traversed=sample.traversed, planned=sample.planned,
                                                       crop_size=sample.crop_size, raster_size=sample.raster_size,
                                                       raster_resolution=sample.raster_resolution),
                       model_name=model.config.name, other_name="online config",
                       fields=("traversed", "planned", "crop_size",
                               *(("raster_size", "raster_resolution") if raster else ())))
        # the raster baseline's plan: the route drawn over the map's roads as the dataset generator draws it
        self.rasters = RasterPlans(road_map, sample, WorldConfig().margin) if raster else None
        if self.config.opencv_threads is not None:
            import cv2

            cv2.setNumThreads(self.config.opencv_threads)
        self.planner = Planner(road_map)
        if route is None:
            if destination is None or start is None:
                raise TridentError("the online generator needs a route, or a start and a destination")
            route = self.planner.route(start, destination)
        self.destination = int(route.nodes[-1])
        self._set_route(route)

    @classmethod
    def from_files(cls, model: str | Path, osm: str | Path, semantic: str | Path, *,
                   destination: int | tuple[float, float], start: int | tuple[float, float],
                   backend: str = "auto", precision: str = "auto", config: OnlineConfig | None = None,
                   ) -> OnlineGenerator:
        """Everything read from disk once, before the first step: the model (``.safetensors``, ``.ckpt`` or the
        authors' ``.pth``), the OSM map and the semantic map (a GeoTIFF in any CRS, or a PNG with its world file)."""
        from tridentnet.api import load
        from tridentnet.osm.ingest import read_map
        from tridentnet.world.raster import read_semantic_map

        road_map = read_map(osm)
        raster = read_semantic_map(semantic, road_map.frame, bounds=road_map.bounds())
        return cls(load(model, backend=backend, precision=precision), road_map, raster,
                   start=start, destination=destination, config=config)

    def _set_route(self, route: Route) -> None:
        if len(route.nodes) < 2:
            raise TridentError("the route has fewer than two nodes")
        self.route = route
        self.plan = RoutePlan.along(self.map, route, self.config.sample.max_node_spacing)
        self.s: float | None = None  # the ego's arc position, unknown until the first step

    def _track(self, gps: np.ndarray, heading: float) -> tuple[float, float]:
        """(arc position, distance to the route) of the GPS fix, searched around the last match."""
        return self.plan.track(gps, heading, self.s, self.config.track_window_m)

    def _replan(self, gps: np.ndarray) -> None:
        """A new shortest route from the road node nearest the car to the destination."""
        _, index = self.planner.tree.query(gps)
        start = int(self.planner.ids[index])
        if start == self.destination:
            return
        self._set_route(self.planner.route(start, self.destination))

    def step(self, pose: np.ndarray, gps: np.ndarray, imu_heading: float, time_s: float) -> OnlineStep:
        """One prediction. ``pose`` (x, y, yaw): where the semantic map is cropped (the localisation pose);
        ``gps`` (x, y): where the plan is matched; ``imu_heading`` (rad): the plan raster of the baseline is
        turned by it (TridentNetV2 does not read it); ``time_s`` the frame's time."""
        start = time.perf_counter()
        if self.model is None:
            raise TridentError("step: this online generator has no model (it gives its inputs only)")
        pose = np.asarray(pose, np.float64)
        sample, graph, s, replanned = self.inputs(pose, gps, imu_heading)
        pred = self.model.predict(sample)
        assert isinstance(pred, Prediction)
        yaw = float(pose[2])
        modes_map = ego_to_map(pred.modes.reshape(-1, 2), pose[:2], yaw).reshape(pred.modes.shape)
        remaining = float(self.plan.s[-1] - s)
        return OnlineStep(prediction=pred, trajectory_map=modes_map[pred.best], modes_map=modes_map, sample=sample,
                          graph=graph, route_s=s, remaining_m=remaining,
                          arrived=remaining <= self.config.arrive_distance_m, replanned=replanned,
                          latency_s=time.perf_counter() - start)

    def inputs(self, pose: np.ndarray, gps: np.ndarray, imu_heading: float) -> tuple[Sample, dict, float, bool]:
        """The model's input of this pose (``step`` without the model): the sample, its plan graph as the dataset
        JSON stores it, the metres along the route, and whether the route was planned again."""
        pose, gps = np.asarray(pose, np.float64), np.asarray(gps, np.float64)
        if pose.shape != (3,) or gps.shape != (2,) or not (np.isfinite(pose).all() and np.isfinite(gps).all()):
            raise TridentError("step: expected a finite pose (x, y, yaw) and gps (x, y) in the map frame")
        if self.rasters is not None and not np.isfinite(imu_heading):
            name = self.model.config.name if self.model is not None else "the raster plan"
            raise TridentError(f"step: {name} needs a finite IMU heading to turn its plan raster")
        s, off_route = self._track(gps, float(pose[2]))
        replanned = False
        if off_route > self.config.replan_distance_m:
            self._replan(gps)
            s, off_route = self._track(gps, float(pose[2]))
            replanned = True
        self.s = s
        graph = self.plan.graph(gps, s, self.config.sample)
        xy, flags = plan_from_graph(graph, self.config.sample.traversed, self.config.sample.planned, "ego")
        size = self.model.config.crop_size if self.model is not None else self.config.sample.crop_size
        crop = self.semantic.crop(pose[:2], float(pose[2]), size)
        raster = None if self.rasters is None else self.rasters(self.route, gps, imu_heading)
        return Sample(semantic=crop, plan_xy=xy, plan_flags=flags, raster=raster), graph, s, replanned


