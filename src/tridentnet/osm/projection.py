"""Local metric frame of a map: east-north metres about a reference latitude/longitude (equirectangular).

On the 1.0 km x 1.7 km Helsinki extract, distances between road nodes differ from great-circle distances by at
most 0.2 m (2e-4 relative), well below OSM's own metre-level accuracy; use a UTM projection for larger maps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EARTH_RADIUS = 6_371_008.8  # metres, mean radius


@dataclass(frozen=True)
class LocalFrame:
    lat0: float
    lon0: float

    @property
    def proj4(self) -> str:
        """This frame as a PROJ string (an equirectangular projection on the same sphere): the CRS in which a
        GeoTIFF is reprojected onto the map (``world.raster``); it agrees with ``to_xy`` to 1e-9 m."""
        return (f"+proj=eqc +lat_ts={self.lat0!r} +lat_0={self.lat0!r} +lon_0={self.lon0!r} +x_0=0 +y_0=0 "
                f"+R={EARTH_RADIUS!r} +units=m +no_defs")

    def to_xy(self, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        """(..., 2) east, north metres of lat/lon degrees."""
        lat, lon = np.asarray(lat, np.float64), np.asarray(lon, np.float64)
        x = np.radians(lon - self.lon0) * EARTH_RADIUS * np.cos(np.radians(self.lat0))
        y = np.radians(lat - self.lat0) * EARTH_RADIUS
        return np.stack([x, y], -1)

    def to_latlon(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xy = np.asarray(xy, np.float64)
        lat = self.lat0 + np.degrees(xy[..., 1] / EARTH_RADIUS)
        lon = self.lon0 + np.degrees(xy[..., 0] / (EARTH_RADIUS * np.cos(np.radians(self.lat0))))
        return lat, lon
