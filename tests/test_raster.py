"""Semantic maps from disk: a GeoTIFF in a foreign CRS gives the crops the generated world gives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tridentnet import TridentError
from tridentnet.cli import main
from tridentnet.osm.ingest import read_map
from tridentnet.osm.projection import LocalFrame
from tridentnet.osm.town import TownConfig, write_town
from tridentnet.world.raster import SemanticRaster, read_semantic_map
from tridentnet.world.render import World, build_world

rasterio = pytest.importorskip("rasterio")
from rasterio.crs import CRS  # noqa: E402
from rasterio.warp import transform as crs_transform  # noqa: E402


@pytest.fixture(scope="module")
def town(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, World]:
    path = tmp_path_factory.mktemp("raster") / "town.osm"
    write_town(path, TownConfig(blocks_x=3, blocks_y=3, seed=1))
    return path, build_world(read_map(path))


def _web_mercator_geotiff(path: Path, world: World, frame: LocalFrame, colours: bool = False) -> None:
    """The world resampled onto a Web Mercator grid (EPSG:3857) by an independent route: each pixel centre to
    lat/lon with PROJ's EPSG definitions, then to the map frame with LocalFrame.to_xy, then the nearest class."""
    lo = world.origin + np.array([0.0, -world.raster.shape[0] * world.config.resolution])
    hi = world.origin + np.array([world.raster.shape[1] * world.config.resolution, 0.0])
    lat, lon = frame.to_latlon(np.array([lo, hi]))
    (x0, x1), (y0, y1) = crs_transform(CRS.from_epsg(4326), CRS.from_epsg(3857), lon, lat)
    step = world.config.resolution / np.cos(np.radians(frame.lat0))  # 0.2 m on the ground
    cols, rows = int((x1 - x0) / step), int((y1 - y0) / step)
    cx, cy = np.meshgrid(x0 + (np.arange(cols) + 0.5) * step, y1 - (np.arange(rows) + 0.5) * step)
    lon_c, lat_c = crs_transform(CRS.from_epsg(3857), CRS.from_epsg(4326), cx.ravel(), cy.ravel())
    ids = world.classes_at(frame.to_xy(np.array(lat_c), np.array(lon_c))).reshape(rows, cols).astype(np.uint8)
    from tridentnet.semantic import PALETTE

    data = np.moveaxis(PALETTE[ids], -1, 0) if colours else ids[None]
    with rasterio.open(path, "w", driver="GTiff", dtype="uint8", count=len(data), height=rows, width=cols,
                       crs=CRS.from_epsg(3857), transform=rasterio.Affine(step, 0, x0, 0, -step, y1)) as dst:
        dst.write(data)


@pytest.mark.parametrize("colours", [False, True])
def test_a_web_mercator_geotiff_crops_like_the_world(town: tuple[Path, World], tmp_path: Path, colours: bool) -> None:
    path, world = town
    road_map = read_map(path)
    _web_mercator_geotiff(tmp_path / "map.tif", world, road_map.frame, colours)
    raster = read_semantic_map(tmp_path / "map.tif", road_map.frame, resolution=world.config.resolution)
    assert raster.resolution == pytest.approx(world.config.resolution)
    rng = np.random.default_rng(0)
    nodes = np.array(list(road_map.xy.values()))
    agree = []
    for i in rng.choice(len(nodes), 6, replace=False):
        yaw = float(rng.uniform(-np.pi, np.pi))
        want, got = world.crop(nodes[i], yaw, 400), raster.crop(nodes[i], yaw, 400)
        inside = want > 0  # the GeoTIFF covers the world: compare where the world has a class
        agree.append(np.mean(got[inside] == want[inside]))
        assert np.mean(want == 1) > 0.05  # crops on a road (not an empty margin)
    # two nearest-neighbour resamplings could move class borders by a pixel; on these grids they agree exactly
    assert min(agree) > 0.96, agree


def test_geotiff_round_trip_in_the_map_frame_is_exact(town: tuple[Path, World], tmp_path: Path) -> None:
    path, world = town
    frame = read_map(path).frame
    raster = SemanticRaster(world.raster, world.origin, world.config.resolution)
    raster.write_geotiff(tmp_path / "w.tif", frame)
    back = SemanticRaster.read_geotiff(tmp_path / "w.tif", frame)
    np.testing.assert_array_equal(back.raster, world.raster)
    np.testing.assert_allclose(back.origin, world.origin, atol=1e-6)
    assert back.resolution == pytest.approx(world.config.resolution)


def test_bad_geotiffs_are_one_clear_error(town: tuple[Path, World], tmp_path: Path) -> None:
    path, _ = town
    frame = read_map(path).frame
    (tmp_path / "text.tif").write_text("not a tiff")
    with pytest.raises(TridentError, match="not a readable GeoTIFF"):
        read_semantic_map(tmp_path / "text.tif", frame)
    ids = np.full((1, 20, 20), 9, np.uint8)
    with rasterio.open(tmp_path / "nine.tif", "w", driver="GTiff", dtype="uint8", count=1, height=20, width=20,
                       crs=CRS.from_epsg(3857), transform=rasterio.Affine(1, 0, 0, 0, -1, 0)) as dst:
        dst.write(ids)
    with pytest.raises(TridentError, match="class ids 0-5"):
        read_semantic_map(tmp_path / "nine.tif", frame)
    with rasterio.open(tmp_path / "nocrs.tif", "w", driver="GTiff", dtype="uint8", count=1, height=20,
                       width=20, transform=rasterio.Affine(1, 0, 0, 0, -1, 0)) as dst:
        dst.write(ids * 0)
    with pytest.raises(TridentError, match="no coordinate reference system"):
        read_semantic_map(tmp_path / "nocrs.tif", frame)
    with pytest.raises(TridentError, match="no such semantic map"):
        read_semantic_map(tmp_path / "absent.tif", frame)


def test_map_semantic_command_writes_a_geotiff_and_refuses_other_suffixes(town: tuple[Path, World], tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture[str]) -> None:
    path, world = town
    assert main(["map", "semantic", str(path), "--out", str(tmp_path / "w.tif")]) == 0
    back = SemanticRaster.read_geotiff(tmp_path / "w.tif", read_map(path).frame)
    np.testing.assert_array_equal(back.raster, world.raster)  # seed 0: the generator's default world
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.tif"]  # no .part left behind
    assert main(["map", "semantic", str(path), "--out", str(tmp_path / "w.jpg")]) == 2
    assert "write a .tif" in capsys.readouterr().err


@pytest.mark.parametrize("colours", [False, True])
def test_a_geotiff_read_in_tiles_crops_as_the_whole_read(town: tuple[Path, World], tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch, colours: bool) -> None:
    """The tiled reader (any GeoTIFF above WINDOWED_ABOVE pixels) gives the crops the whole read gives, across
    tile borders: here every GeoTIFF is read in tiles of 256 pixels."""
    import tridentnet.world.raster as wr

    path, world = town
    road_map = read_map(path)
    _web_mercator_geotiff(tmp_path / "map.tif", world, road_map.frame, colours)
    whole = read_semantic_map(tmp_path / "map.tif", road_map.frame, resolution=world.config.resolution)
    monkeypatch.setattr(wr, "WINDOWED_ABOVE", 0)
    monkeypatch.setattr(wr, "TILE", 256)
    tiled = read_semantic_map(tmp_path / "map.tif", road_map.frame, resolution=world.config.resolution)
    assert isinstance(tiled, wr.TiledGeoTiff) and isinstance(whole, SemanticRaster)
    assert tiled.shape == whole.shape and np.allclose(tiled.origin, whole.origin)
    rng = np.random.default_rng(1)
    nodes = np.array(list(road_map.xy.values()))
    for i in rng.choice(len(nodes), 6, replace=False):
        yaw = float(rng.uniform(-np.pi, np.pi))
        want, got = whole.crop(nodes[i], yaw, 400), tiled.crop(nodes[i], yaw, 400)
        assert np.mean(want == 1) > 0.05 and np.mean(got == want) > 0.995  # the warper's seams, at most
    far = tiled.crop(nodes.max(0) + 10_000.0, 0.0, 400)  # off the map: unknown
    assert not far.any()


def test_a_two_gigapixel_geotiff_crops_in_bounded_memory(tmp_path: Path) -> None:
    """A city-sized class map (44,800 x 44,800 pixels at 0.2 m: 2 Gpx, beyond the whole read's bound) is read in
    tiles: its crops are right, and the process stays under 2 GB. The file is sparse (GDAL's SPARSE_OK: tiles
    never written are nodata), so the test writes only the roads it reads."""
    import subprocess
    import sys

    from tridentnet.osm.projection import LocalFrame

    side, res = 44_800, 0.2
    frame = LocalFrame(lat0=60.17, lon0=24.94)
    crs = CRS.from_proj4(frame.proj4)
    tif = tmp_path / "city.tif"
    with rasterio.open(tif, "w", driver="GTiff", dtype="uint8", count=1, height=side, width=side, crs=crs,
                       transform=rasterio.Affine(res, 0, -side * res / 2, 0, -res, side * res / 2), tiled=True,
                       blockxsize=512, blockysize=512, sparse_ok=True, compress="deflate", nodata=0) as dst:
        road = np.full((512, 4096), 1, np.uint8)  # an east-west road 102 m wide, 3.6-4.4 km east of the centre
        dst.write(road[None], window=rasterio.windows.Window(side // 2 + 18_000, side // 2 - 256, 4096, 512))
    script = (
        "import resource, sys, numpy as np\n"
        "from tridentnet.osm.projection import LocalFrame\n"
        "from tridentnet.world.raster import read_semantic_map\n"
        "m = read_semantic_map(sys.argv[1], LocalFrame(lat0=60.17, lon0=24.94))\n"
        "on = m.crop(np.array([4000.0, 0.0]), 0.3, 400)\n"
        "off = m.crop(np.array([-3000.0, 2000.0]), 0.0, 400)\n"
        "print(type(m).__name__, float((on == 1).mean()), int(off.any()),"
        " resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024)\n")
    out = subprocess.run([sys.executable, "-c", script, str(tif)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    kind, on_road, off_any, peak_mb = out.stdout.split()
    assert kind == "TiledGeoTiff" and float(on_road) > 0.99 and off_any == "0"
    assert int(peak_mb) < 2048, peak_mb
