"""A georeferenced semantic map read from disk: the class-id raster a robot localises in, online.

Two formats:

- a class-colour PNG with a world file (``.pgw``/``.wld``) in the map's local frame (:meth:`SemanticRaster.read`);
- a GeoTIFF in any CRS (:meth:`SemanticRaster.read_geotiff`, needs ``rasterio``: ``pip install 'tridentnet[geo]'``),
  class ids in one band or class colours in three, reprojected once, nearest-neighbour, onto a north-up grid of
  the map's local frame (``LocalFrame.proj4``). After loading, a crop is one affine warp, as for a generated world.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tridentnet.errors import TridentError
from tridentnet.files import read_bytes, regular_file, shown, write_atomic, write_text
from tridentnet.geometry import GEOMETRY
from tridentnet.osm.projection import LocalFrame
from tridentnet.semantic import PALETTE

NUM_CLASSES = len(PALETTE)

GEOTIFF_SUFFIXES = (".tif", ".tiff", ".gtif")
# The largest semantic map we decode: Pillow's own decompression-bomb limit (2 x Image.MAX_IMAGE_PIXELS, 179 M
# pixels: a 2.7 km square at 0.2 m/px, ~0.5 GB as colours, 0.2 GB as class ids); the embedded Helsinki world is
# 50 M (8,912 x 5,640). A larger city: coarser pixels, or tiles. The same bound holds for a GeoTIFF and for
# its reprojection.
def max_map_pixels() -> int:
    from PIL import Image

    return 2 * int(Image.MAX_IMAGE_PIXELS or 89_478_485)


def _check_pixels(path: Path, width: int, height: int, what: str) -> None:
    if width * height > max_map_pixels():
        raise TridentError(f"{shown(path)}: {what} of {width} x {height} pixels is more than the "
                           f"{max_map_pixels():,} a semantic map may have (docs/errors.md)")


def _rasterio() -> Any:
    try:
        import rasterio
        import rasterio.warp
    except ImportError as err:
        raise TridentError("reading or writing GeoTIFF needs rasterio: pip install 'tridentnet[geo]'") from err
    return rasterio


@dataclass
class SemanticRaster:
    """A north-up class-id raster in the map's local frame.

    ``origin`` is the map-frame (x, y) of the top-left corner, ``resolution`` metres per pixel.
    """

    raster: np.ndarray  # (H, W) uint8 class ids
    origin: np.ndarray  # (x0, y1)
    resolution: float

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) pixels."""
        return (int(self.raster.shape[0]), int(self.raster.shape[1]))

    def footprint(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the map in the local frame."""
        (x0, y1), r = self.origin, self.resolution
        return x0, y1 - self.raster.shape[0] * r, x0 + self.raster.shape[1] * r, y1

    def crop(self, position: np.ndarray, yaw: float, size: int = GEOMETRY.crop_size,
             resolution: float | None = None) -> np.ndarray:
        from tridentnet.world.render import crop_raster

        return crop_raster(self.raster, self.origin, self.resolution, position, yaw, size,
                           resolution or self.resolution)

    @classmethod
    def read(cls, png: str | Path, world_file: str | Path | None = None, *,
             channel_order: str = "RGB") -> SemanticRaster:
        """A class-colour PNG and its world file (six lines A, D, B, E, C, F; C, F the centre of the top-left
        pixel, in the map's local frame)."""
        from PIL import Image


        png = Path(png)
        wld = Path(world_file) if world_file else png.with_suffix(".pgw")
        if not wld.is_file():
            raise TridentError(f"{png}: no world file {wld} (six lines: A, D, B, E, C, F)")
        try:
            a, d, b, e, c, f = (float(v) for v in read_bytes(wld, "world file", 4096).decode().split())
        except TridentError:  # too large, not a regular file: said as it is
            raise
        except (ValueError, UnicodeDecodeError) as err:
            raise TridentError(f"{wld}: expected six numbers (A, D, B, E, C, F)") from err
        if not all(math.isfinite(v) for v in (a, d, b, e, c, f)):
            raise TridentError(f"{wld}: expected six finite numbers (A, D, B, E, C, F)")
        if abs(b) > 1e-9 or abs(d) > 1e-9 or a <= 0 or not math.isclose(-e, a, rel_tol=1e-6):
            raise TridentError(f"{wld}: only north-up rasters with square pixels are supported")
        regular_file(png, "semantic map")
        try:
            with Image.open(png) as image:  # the header only: the size is checked before any pixel is decoded
                _check_pixels(png, *image.size, "an image")
                ids = _ids_of_image(image, png, channel_order)
        except Image.DecompressionBombError as err:
            raise TridentError(f"{shown(png)}: refused: more pixels than a semantic map may have ({err})") from err
        except OSError as err:
            raise TridentError(f"{shown(png)}: not a readable image ({err})") from err
        return cls(raster=ids, origin=np.array([c - a / 2, f + a / 2]), resolution=a)

    def write(self, png: str | Path, force: bool = False) -> None:
        """The raster as a class-colour PNG with its ``.pgw`` world file beside it (the world file first: a PNG
        is never there without the file that places it)."""
        png = Path(png)
        write_text(png.with_suffix(".pgw"), self.world_file(), force=force, what="the world file")
        write_atomic(png, self.write_png, force=force, what="the semantic map")

    def write_png(self, png: Path) -> None:
        from tridentnet.semantic import save_indexed_png

        save_indexed_png(png, self.raster)

    def world_file(self) -> str:
        """The six lines of a world file (A, D, B, E, C, F; C, F the centre of the top-left pixel)."""
        r = self.resolution
        return "\n".join(repr(float(v)) for v in (r, 0.0, 0.0, -r, self.origin[0] + r / 2,
                                                   self.origin[1] - r / 2)) + "\n"

    @classmethod
    def read_geotiff(cls, path: str | Path, frame: LocalFrame, *, resolution: float | None = None,
                     channel_order: str = "RGB") -> SemanticRaster:
        """A GeoTIFF in any CRS, reprojected onto the map's local frame at ``resolution`` m/px (default: what
        rasterio suggests for the source grid, about its own pixel size). One band: class ids 0-5 (nodata:
        unknown); three or four bands: class colours. Nearest-neighbour throughout, so ids stay ids."""
        rasterio = _rasterio()
        from rasterio.enums import Resampling
        from rasterio.warp import calculate_default_transform, reproject

        path = Path(path)
        try:
            with rasterio.open(path) as src:
                if src.crs is None:
                    raise TridentError(f"{path}: the GeoTIFF has no coordinate reference system")
                _check_pixels(path, src.width, src.height, "a GeoTIFF")
                ids = _class_ids(src, path, channel_order)
                dst_crs = rasterio.crs.CRS.from_proj4(frame.proj4)
                kwargs = {"resolution": resolution} if resolution else {}
                transform, width, height = calculate_default_transform(src.crs, dst_crs, src.width, src.height,
                                                                       *src.bounds, **kwargs)
                res = abs(transform.a)
                if not math.isclose(abs(transform.e), res, rel_tol=1e-6):  # make the pixels square
                    transform = rasterio.Affine(res, 0.0, transform.c, 0.0, -res, transform.f)
                    height = math.ceil(height * abs(transform.e) / res)
                _check_pixels(path, width, height, "its reprojection onto the map's frame")
                out = np.zeros((height, width), np.uint8)
                reproject(ids, out, src_transform=src.transform, src_crs=src.crs, src_nodata=None,
                          dst_transform=transform, dst_crs=dst_crs, dst_nodata=0, resampling=Resampling.nearest)
        except rasterio.errors.RasterioError as err:
            raise TridentError(f"{path}: not a readable GeoTIFF ({err})") from err
        return cls(raster=out, origin=np.array([transform.c, transform.f]), resolution=res)

    def write_geotiff(self, path: str | Path, frame: LocalFrame, notice: str | None = None) -> None:
        """The raster as a one-band class-id GeoTIFF (with the palette as its colour map) in the map's local
        frame's CRS, readable by any GIS and by :meth:`read_geotiff`; ``notice`` goes into its copyright tag."""
        rasterio = _rasterio()
        r = self.resolution
        profile = {"driver": "GTiff", "dtype": "uint8", "count": 1, "height": self.raster.shape[0],
                   "width": self.raster.shape[1], "crs": rasterio.crs.CRS.from_proj4(frame.proj4),
                   "transform": rasterio.Affine(r, 0.0, float(self.origin[0]), 0.0, -r, float(self.origin[1])),
                   "compress": "deflate"}
        sys.stderr.flush()
        with tempfile.TemporaryFile() as said:  # libtiff prints a failed write's reason on fd 2 itself
            saved = os.dup(2)
            os.dup2(said.fileno(), 2)
            try:
                with rasterio.open(path, "w", **profile) as dst:
                    dst.write(self.raster.astype(np.uint8), 1)
                    dst.write_colormap(1, {i: (*map(int, PALETTE[i]), 255) for i in range(NUM_CLASSES)})
                    if notice:
                        dst.update_tags(TIFFTAG_COPYRIGHT=notice)
                error = None
            except rasterio.errors.RasterioError as err:  # a full disk, a capped file size
                error = err
            finally:
                os.dup2(saved, 2)
                os.close(saved)
            said.seek(0)
            reason = said.read(2000).decode("utf-8", "replace").strip()
        if error is None and not self._reads_back(path):  # GDAL may report a failed write without raising
            error = rasterio.errors.RasterioIOError("the written file does not read back")
        if error is not None:
            cause = reason.splitlines()[0] if reason else str(error).splitlines()[0]
            raise TridentError(f"{path}: the GeoTIFF could not be written ({cause}); free space or write "
                               "elsewhere") from None
        if reason:
            print(reason, file=sys.stderr)


    def _reads_back(self, path: str | Path) -> bool:
        """Whether the GeoTIFF at ``path`` holds this raster, pixel for pixel."""
        rasterio = _rasterio()
        try:
            with rasterio.open(path) as src:
                return bool(src.shape == self.raster.shape and np.array_equal(src.read(1), self.raster))
        except rasterio.errors.RasterioError:
            return False


TILE = 1024  # pixels a side of the tiles a large GeoTIFF is reprojected in, on demand
TILES_KEPT = 16  # the tiles held at once (16 MB of class ids): a crop needs at most four
WINDOWED_ABOVE = 64_000_000  # pixels: a GeoTIFF larger than this is read in tiles, not whole


class TiledGeoTiff:
    """A GeoTIFF in any CRS, read in tiles of its reprojection onto the map's local frame as crops need them, so
    memory stays bounded however large the map (a city at 0.2 m/px is gigapixels). Each tile reads only the
    window of the source that covers it, classifies it (class ids, or class colours) and reprojects it,
    nearest-neighbour; the last ``TILES_KEPT`` tiles are kept. The same grid as ``SemanticRaster.read_geotiff``
    (``origin``, ``resolution``, ``shape``), so a crop is the same warp on the tiles around it."""

    def __init__(self, path: Path, frame: LocalFrame, resolution: float | None = None,
                 channel_order: str = "RGB") -> None:
        rasterio = _rasterio()
        from rasterio.warp import calculate_default_transform

        self.path, self.channel_order = Path(path), channel_order
        self._dataset = rasterio.open(self.path)
        src = self._dataset
        if src.crs is None:
            raise TridentError(f"{path}: the GeoTIFF has no coordinate reference system")
        if src.count not in (1, 3, 4):
            raise TridentError(f"{path}: expected one band of class ids or three of class colours, found "
                               f"{src.count} bands")
        self.crs = rasterio.crs.CRS.from_proj4(frame.proj4)
        kwargs = {"resolution": resolution} if resolution else {}
        transform, width, height = calculate_default_transform(src.crs, self.crs, src.width, src.height,
                                                               *src.bounds, **kwargs)
        res = abs(transform.a)
        if not math.isclose(abs(transform.e), res, rel_tol=1e-6):  # square pixels, as the whole read makes
            height = math.ceil(height * abs(transform.e) / res)
        self.resolution = res
        self.origin = np.array([transform.c, transform.f])
        self.shape = (height, width)
        self._tiles: dict[tuple[int, int], np.ndarray] = {}
        self._frame, self._asked = frame, resolution

    def __getstate__(self) -> dict[str, Any]:  # a worker process opens the file again; no tiles travel
        return {"path": self.path, "frame": self._frame, "resolution": self._asked, "order": self.channel_order}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["path"], state["frame"], state["resolution"], state["order"])  # type: ignore[misc]

    def footprint(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the map in the local frame."""
        (x0, y1), r = self.origin, self.resolution
        return x0, y1 - self.shape[0] * r, x0 + self.shape[1] * r, y1

    def _tile(self, ty: int, tx: int) -> np.ndarray:
        """(TILE, TILE) class ids of tile (row ty, column tx) of the local grid; 0 outside the source."""
        if (ty, tx) in self._tiles:
            self._tiles[(ty, tx)] = self._tiles.pop((ty, tx))  # the most recent last
            return self._tiles[(ty, tx)]
        rasterio = _rasterio()
        from rasterio.enums import Resampling
        from rasterio.warp import reproject, transform_bounds
        from rasterio.windows import Window, from_bounds

        src, r = self._dataset, self.resolution
        x0, y1 = self.origin[0] + tx * TILE * r, self.origin[1] - ty * TILE * r
        transform = rasterio.Affine(r, 0.0, x0, 0.0, -r, y1)
        out = np.zeros((TILE, TILE), np.uint8)
        left, bottom, right, top = transform_bounds(self.crs, src.crs, x0, y1 - TILE * r, x0 + TILE * r, y1,
                                                    densify_pts=21)
        cover = from_bounds(left, bottom, right, top, src.transform)  # fractional; a pixel's margin around it
        c0, r0 = math.floor(cover.col_off) - 1, math.floor(cover.row_off) - 1
        c1, r1 = math.ceil(cover.col_off + cover.width) + 1, math.ceil(cover.row_off + cover.height) + 1
        window = Window(c0, r0, c1 - c0, r1 - r0)
        full = Window(0, 0, src.width, src.height)
        try:
            window = window.intersection(full)
        except rasterio.errors.WindowError:  # the tile lies off the source: unknown
            window = None
        if window is not None and window.width > 0 and window.height > 0:
            _check_pixels(self.path, int(window.width), int(window.height), "a tile's source window")
            ids = _class_ids(src, self.path, self.channel_order, window)
            reproject(ids, out, src_transform=src.window_transform(window), src_crs=src.crs, src_nodata=None,
                      dst_transform=transform, dst_crs=self.crs, dst_nodata=0, resampling=Resampling.nearest)
        self._tiles[(ty, tx)] = out
        while len(self._tiles) > TILES_KEPT:
            self._tiles.pop(next(iter(self._tiles)))
        return out

    def crop(self, position: np.ndarray, yaw: float, size: int = GEOMETRY.crop_size,
             resolution: float | None = None) -> np.ndarray:
        """Ego-centric class-id crop (size, size) at a pose: the warp of ``SemanticRaster.crop`` on the mosaic
        of the tiles the crop's square touches."""
        from tridentnet.world.render import crop_raster

        r = self.resolution
        reach = size * (resolution or r) / math.sqrt(2) + 2 * r  # metres from the centre to a corner, and a margin
        col = (position[0] - self.origin[0]) / r
        row = (self.origin[1] - position[1]) / r
        ty0, ty1 = int((row - reach / r) // TILE), int((row + reach / r) // TILE)
        tx0, tx1 = int((col - reach / r) // TILE), int((col + reach / r) // TILE)
        rows_in = range(max(ty0, 0), min(ty1, (self.shape[0] - 1) // TILE) + 1)
        cols_in = range(max(tx0, 0), min(tx1, (self.shape[1] - 1) // TILE) + 1)
        if not rows_in or not cols_in:  # off the map: unknown
            return np.zeros((size, size), np.uint8)
        mosaic = np.concatenate([np.concatenate([self._tile(ty, tx) for tx in cols_in], 1) for ty in rows_in], 0)
        corner = self.origin + np.array([cols_in[0] * TILE * r, -rows_in[0] * TILE * r])
        return crop_raster(mosaic, corner, r, position, yaw, size, resolution or r)


STRIP_ROWS = 256  # rows of a colour image classified at a time: ~40 bytes a pixel of temporaries, per strip


def _ids_of_image(image: Any, path: Path, channel_order: str) -> np.ndarray:
    """(H, W) uint8 class ids of a PIL image, held at one byte a pixel: a palette image through its palette
    (256 colours classified once), any other row strip by row strip (a 12,500 x 12,500 map took 6.6 GB when
    classified whole, ~42 bytes a pixel)."""
    from tridentnet.semantic import classify_colours

    width, height = image.size
    if image.mode == "P":
        palette = np.array((image.getpalette() or [])[: 3 * 256], np.uint8).reshape(-1, 3)
        palette = np.concatenate([palette, np.zeros((256 - len(palette), 3), np.uint8)])
        lut, _ = classify_colours(palette[None], channel_order)  # (1, 256)
        used = np.array(image.histogram()[:256], np.int64)  # pixels per palette index (no copy of the image)
        far = np.array([classify_colours(palette[i:i + 1][None], channel_order)[1] > 0 for i in range(256)])
        foreign = used[far].sum() / max(1, width * height)
        ids = np.asarray(image)  # (H, W) uint8 palette indices, then class ids in place
        ids = lut[0][ids]
    else:
        rgb = image if image.mode == "RGB" else image.convert("RGB")  # PIL holds 4 bytes a pixel
        ids = np.empty((height, width), np.uint8)
        far_pixels = 0.0
        for top in range(0, height, STRIP_ROWS):
            bottom = min(height, top + STRIP_ROWS)
            strip, share = classify_colours(np.asarray(rgb.crop((0, top, width, bottom))), channel_order)
            ids[top:bottom] = strip
            far_pixels += share * strip.size
        foreign = far_pixels / max(1, ids.size)
    if foreign > 0.02:
        raise TridentError(f"{path}: {100 * foreign:.0f} % of its pixels are no class colour")
    return ids


def _ids_of_colours(image: np.ndarray, path: Path, channel_order: str) -> np.ndarray:
    """(H, W) class ids of an (H, W, 3) class-colour image; refused when more than 2 % is no class colour."""
    from tridentnet.semantic import classify_colours

    ids, foreign = classify_colours(image, channel_order)
    if foreign > 0.02:
        raise TridentError(f"{path}: {100 * foreign:.0f} % of its pixels are no class colour")
    return ids


def _class_ids(src: Any, path: Path, channel_order: str, window: Any = None) -> np.ndarray:
    """(H, W) uint8 class ids of an open rasterio dataset (or of a ``window`` of it): one band of ids, or 3-4 bands
    of class colours."""

    if src.count == 1:
        band = src.read(1, masked=True, window=window)
        values = np.ma.compressed(band)
        if values.size and (values.min() < 0 or values.max() >= NUM_CLASSES or not np.all(values == np.round(values))):
            raise TridentError(f"{path}: a one-band GeoTIFF must hold class ids 0-{NUM_CLASSES - 1}, "
                               f"found values {values.min()}..{values.max()}")
        return np.asarray(band.filled(0).astype(np.uint8))
    if src.count in (3, 4):
        bands = src.read([1, 2, 3], window=window)
        if bands.dtype != np.uint8:
            raise TridentError(f"{path}: class colours must be 8-bit bands, found {bands.dtype}")
        return _ids_of_colours(np.moveaxis(bands, 0, -1), path, channel_order)
    raise TridentError(f"{path}: expected one band of class ids or three of class colours, found {src.count} bands")


def read_semantic_map(path: str | Path, frame: LocalFrame, *, resolution: float | None = None,
                      bounds: tuple[np.ndarray, np.ndarray] | None = None) -> SemanticRaster | TiledGeoTiff:
    """A semantic map by its suffix: a GeoTIFF (any CRS; read whole up to WINDOWED_ABOVE pixels, in tiles as
    crops need them above) or a class-colour PNG with its world file. With
    ``bounds`` (the road map's (lo, hi) corners in its frame, ``RoadMap.bounds()``), a map that does not overlap
    the roads it is meant to serve is refused: its crops would all be unknown, and score DAC 1.000."""
    path = Path(path)
    regular_file(path, "semantic map")
    raster: SemanticRaster | TiledGeoTiff
    if path.suffix.lower() in GEOTIFF_SUFFIXES and _geotiff_pixels(path) > WINDOWED_ABOVE:
        raster = TiledGeoTiff(path, frame, resolution)
    elif path.suffix.lower() in GEOTIFF_SUFFIXES:
        raster = SemanticRaster.read_geotiff(path, frame, resolution=resolution)
    else:
        raster = SemanticRaster.read(path)
        if resolution and not math.isclose(resolution, raster.resolution, rel_tol=1e-6):
            raise TridentError(f"{path}: its world file says {raster.resolution} m/px, not {resolution}")
    if bounds is not None:
        check_overlap(raster, bounds, path)
    return raster


def _geotiff_pixels(path: Path) -> int:
    rasterio = _rasterio()
    try:
        with rasterio.open(path) as src:
            return int(src.width) * int(src.height)
    except rasterio.errors.RasterioError as err:
        raise TridentError(f"{path}: not a readable GeoTIFF ({str(err).splitlines()[0][:200]})") from err


def check_overlap(raster: SemanticRaster | TiledGeoTiff, bounds: tuple[np.ndarray, np.ndarray], path: Path) -> None:
    """Refuse a raster whose footprint misses the road map's bounding box."""
    x0, y0, x1, y1 = raster.footprint()
    (lx, ly), (hx, hy) = bounds
    if x1 < lx or x0 > hx or y1 < ly or y0 > hy:
        centre = ((x0 + x1) / 2 - (lx + hx) / 2, (y0 + y1) / 2 - (ly + hy) / 2)
        raise TridentError(f"{shown(path)}: the semantic map does not overlap the road map (its centre lies "
                           f"{math.hypot(*centre) / 1000:,.1f} km from the roads'); is it of another place?")
