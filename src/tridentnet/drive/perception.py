"""The semantic map as the car perceives it: a sensor range, occlusion, class confusion at boundaries, thin
classes missed, and views accumulated along the drive (docs/design.md §8, "Perception").

The world is the truth; a perceived crop is made from it around a sample's pose:

1. a window larger than the crop (``WINDOW_SCALE`` times its side, the same rotation and resolution) is cut
   from the world, so the views of the last ``accumulate_s`` seconds, taken from the car's poses behind it,
   fall inside it;
2. each view sees the cells within ``range_m`` of the sensor whose ray from it is not blocked
   (``occlusion``): the world has no building class, so the built-up land beyond the verges (class 0,
   unknown) is what blocks, less its small holes (``MIN_OCCLUDER_M``); the first blocked cell (a facade)
   is seen;
3. the window's classes are perturbed once: boundaries displaced by a smooth random field of ``boundary_m``
   (road/sidewalk, sidewalk/vegetation: a segmentation network's wobbly edges), and each connected piece
   of lane marking or crosswalk missed with probability ``thin_miss`` (read as road);
4. what no view saw is unknown (class 0); the crop is the window's centre.

Every level at its default (``PerceptionConfig()``, ``perfect``) gives the world's own crop, untouched.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import cv2
import numpy as np

from tridentnet.frames import map_to_ego
from tridentnet.semantic import SemanticClass

WINDOW_SCALE = 1.5  # the window's side against the crop's: room for the views from poses behind the car
MIN_OCCLUDER_M = 6.5  # unknown patches narrower than this (the world's unmapped holes) block no ray
THIN = (SemanticClass.LANE_MARKING, SemanticClass.CROSSWALK)
THIN_GAP_M = 0.8  # metres: thin pieces closer than this are one (a crosswalk's stripes, 0.5 m apart)


@dataclass(frozen=True)
class PerceptionConfig:
    range_m: float = 0.0  # metres the sensor sees (0: unlimited)
    occlusion: bool = False  # rays stop at the built-up land beyond the verges
    boundary_m: float = 0.0  # metres (std) class boundaries are displaced by
    boundary_wavelength_m: float = 4.0  # metres over which that displacement varies
    thin_miss: float = 0.0  # probability a piece of lane marking or crosswalk is missed (seen as road)
    accumulate_s: float = 0.0  # seconds of past views merged into the map (0: the current view alone)
    view_every_s: float = 0.5  # seconds between the views merged
    seed: int = 0  # of the perturbations (each sample's own draw from it)

    @property
    def perfect(self) -> bool:
        """Nothing to do: every crop is the world's."""
        return (self.range_m <= 0 and not self.occlusion and self.boundary_m <= 0 and self.thin_miss <= 0)


# the levels of the robustness map and of `generate --perception LEVEL` (sources: docs/design.md §8)
PERCEPTION_LEVELS: dict[str, PerceptionConfig] = {
    "perfect": PerceptionConfig(),
    "realistic": PerceptionConfig(range_m=50.0, occlusion=True, boundary_m=0.3, thin_miss=0.3, accumulate_s=3.0),
    "poor": PerceptionConfig(range_m=30.0, occlusion=True, boundary_m=1.0, thin_miss=0.8, accumulate_s=0.0),
}


def level(name: str) -> PerceptionConfig:
    if name not in PERCEPTION_LEVELS:
        raise ValueError(f"unknown perception level {name!r}; choose one of {', '.join(PERCEPTION_LEVELS)}")
    return PERCEPTION_LEVELS[name]


def window_size(crop_size: int) -> int:
    """The window's side, pixels: even, so the crop sits at its centre exactly."""
    return 2 * math.ceil(crop_size * WINDOW_SCALE / 2)


def opaque_cells(window: np.ndarray, resolution: float) -> np.ndarray:
    """(W, W) uint8 1 where a ray stops: unknown land, less the patches narrower than MIN_OCCLUDER_M."""
    unknown = (window == SemanticClass.UNKNOWN).astype(np.uint8)
    k = max(1, round(MIN_OCCLUDER_M / resolution))
    return cv2.morphologyEx(unknown, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))


def visible_cells(opaque: np.ndarray, centre: tuple[float, float], radius_px: float, occlusion: bool) -> np.ndarray:
    """(W, W) bool: the cells a sensor at ``centre`` (col, row; OpenCV's pixel centres) sees within
    ``radius_px``, rays stopping after the first opaque cell where ``occlusion``. One polar warp there and back:
    rows are the rays, columns their radius in pixels."""
    h, w = opaque.shape
    radii = max(2, math.ceil(radius_px))
    angles = math.ceil(2 * math.pi * radius_px)  # rays: one a pixel at the range's edge
    if occlusion:
        polar = cv2.warpPolar(opaque, (radii, angles), centre, radius_px, cv2.WARP_POLAR_LINEAR | cv2.INTER_NEAREST)
        polar[:, :2] = 0  # the sensor's own cell and its neighbour: it stands on the road
        blocked = np.maximum.accumulate(polar, axis=1)  # (angles, radii): an opaque cell at or before r
        seen = np.ones_like(polar)
        seen[:, 1:] = blocked[:, :-1] == 0  # the first opaque cell is seen, what lies behind it is not
    else:
        seen = np.ones((angles, radii), np.uint8)
    back = cv2.warpPolar(seen, (w, h), centre, radius_px,
                         cv2.WARP_POLAR_LINEAR | cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    rows, cols = np.ogrid[:h, :w]
    inside = (cols - centre[0]) ** 2 + (rows - centre[1]) ** 2 <= radius_px**2
    return (back > 0) & inside


def displace_boundaries(window: np.ndarray, amplitude_px: float, wavelength_px: float,
                        rng: np.random.Generator) -> np.ndarray:
    """The classes resampled through a smooth random displacement (std ``amplitude_px``, varying over
    ``wavelength_px``): interiors stay, boundaries wobble."""
    h, w = window.shape
    coarse = (max(2, math.ceil(h / wavelength_px) + 1), max(2, math.ceil(w / wavelength_px) + 1))
    field = rng.normal(0.0, amplitude_px, (*coarse, 2)).astype(np.float32)
    dx = cv2.resize(field[..., 0], (w, h), interpolation=cv2.INTER_CUBIC)
    dy = cv2.resize(field[..., 1], (w, h), interpolation=cv2.INTER_CUBIC)
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(window, cols + dx, rows + dy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)


def miss_thin(window: np.ndarray, share: float, resolution: float, rng: np.random.Generator) -> np.ndarray:
    """Each piece of lane marking (a dash, a line) or crosswalk (its stripes together: pieces closer than
    THIN_GAP_M are one) read as road with probability ``share``."""
    thin = np.isin(window, THIN).astype(np.uint8)
    k = 2 * math.ceil(THIN_GAP_M / resolution / 2) + 1
    grouped = cv2.dilate(thin, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
    count, found = cv2.connectedComponents(grouped, connectivity=8)
    labels = np.asarray(found, np.int64)  # (W, W) piece of each pixel, 0 none
    if count <= 1:
        return window
    missed = np.concatenate([[False], rng.random(count - 1) < share])  # label 0 is the background
    out = window.copy()
    out[missed[labels] & (thin > 0)] = SemanticClass.ROAD
    return out


def sample_rng(config: PerceptionConfig, drive: str, frame: int) -> np.random.Generator:
    """The perturbations' draw of one sample: the same drive name and frame give the same crop."""
    return np.random.default_rng([config.seed, zlib.crc32(drive.encode()), frame])


def perceive(window: np.ndarray, resolution: float, views: np.ndarray, config: PerceptionConfig,
             rng: np.random.Generator) -> np.ndarray:
    """The perceived window (W, W) uint8 from the true one, in the window's own ego frame (the sample's pose at
    its centre, x forward = up): ``views`` (V, 2) are the sensor positions of the views merged, metres in that
    frame (the sample's own first)."""
    size = window.shape[0]
    radius_m = config.range_m if config.range_m > 0 else size * resolution  # unlimited: the whole window
    opaque = opaque_cells(window, resolution)
    seen = np.zeros(window.shape, bool)
    for x, y in views:
        centre = (size / 2 - y / resolution - 0.5, size / 2 - x / resolution - 0.5)  # (col, row) of ego (x, y)
        seen |= visible_cells(opaque, centre, radius_m / resolution, config.occlusion)
    out = window
    if config.boundary_m > 0:
        out = displace_boundaries(out, config.boundary_m / resolution, config.boundary_wavelength_m / resolution, rng)
    if config.thin_miss > 0:
        out = miss_thin(out, config.thin_miss, resolution, rng)
    return np.where(seen, out, SemanticClass.UNKNOWN).astype(np.uint8)


def view_positions(poses: np.ndarray, time: np.ndarray, i: int, config: PerceptionConfig) -> np.ndarray:
    """The map-frame sensor positions (V, 2) of the views merged at frame i: frame i's, then one every
    ``view_every_s`` back over ``accumulate_s`` (``poses`` (T, 3), ``time`` (T,) seconds)."""
    picks = [i]
    if config.accumulate_s > 0:
        due = time[i] - config.view_every_s
        for j in range(i - 1, -1, -1):
            if time[j] < time[i] - config.accumulate_s - 1e-9:
                break
            if time[j] <= due + 1e-9:
                picks.append(j)
                due = time[j] - config.view_every_s
    return poses[picks, :2]


def crop_centre(window: np.ndarray, crop_size: int) -> np.ndarray:
    """The crop (S, S) at the window's centre (the same pixels a crop of side S at that pose has)."""
    a = (window.shape[0] - crop_size) // 2
    return window[a:a + crop_size, a:a + crop_size]


def perceived_crop(window: np.ndarray, resolution: float, pose: np.ndarray, past: np.ndarray, crop_size: int,
                   config: PerceptionConfig, rng: np.random.Generator) -> np.ndarray:
    """The perceived crop (S, S) at ``pose`` (x, y, yaw) from the true window around it (``window_size``):
    the views from the map-frame sensor positions ``past`` (V, 2) (``view_positions``)."""
    views = map_to_ego(past, pose[:2], float(pose[2]))
    return crop_centre(perceive(window, resolution, views, config, rng), crop_size)
