"""Georeference: map frame <-> UTM <-> WGS84, and the one metres <-> pixels conversion (MapCanvas).

Map frame = UTM (easting, northing) minus a scene origin, so that float32 work stays precise. All pyproj
transformers use always_xy=True (lon/lat and easting/northing order everywhere).

Raster convention (north-up, used by every image in the project): pixel (row 0, col 0) is the north-west
corner; a pixel's centre sits at integer coordinates (col, row) — OpenCV's convention — so

    col = (x_map_m - x_min_m) / m_per_px - 0.5
    row = (y_max_m - y_map_m) / m_per_px - 0.5
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from pyproj import CRS, Transformer

from simimap.types import GnssFix, Pose2, wrap_angle


@dataclass(frozen=True)
class GeoFrame:
    """A local map frame anchored at a UTM origin."""

    epsg: int  # EPSG code of the UTM zone (e.g. 32648 for UTM 48N)
    origin_easting_m: float
    origin_northing_m: float

    @staticmethod
    def from_lonlat(lon_deg: float, lat_deg: float, epsg: int) -> GeoFrame:
        """Origin at the given WGS84 point, projected into the given UTM zone."""
        crs = CRS.from_epsg(epsg)
        if not crs.is_projected:
            raise ValueError(f"EPSG:{epsg} is not a projected CRS; give the EPSG code of a UTM zone (e.g. 32648)")
        e, n = Transformer.from_crs(4326, epsg, always_xy=True).transform(lon_deg, lat_deg)
        return GeoFrame(epsg, float(e), float(n))

    def __getstate__(self) -> dict:
        """Pickled (sent to a worker process) without the cached pyproj transformers: they are rebuilt there on
        first use."""
        return {k: v for k, v in self.__dict__.items() if k not in ("_to_lonlat", "_from_lonlat")}

    @cached_property
    def _to_lonlat(self) -> Transformer:
        return Transformer.from_crs(self.epsg, 4326, always_xy=True)

    @cached_property
    def _from_lonlat(self) -> Transformer:
        return Transformer.from_crs(4326, self.epsg, always_xy=True)

    def map_to_utm(self, xy_map_m: np.ndarray) -> np.ndarray:
        """(N,2) map metres -> (N,2) UTM easting/northing metres (float64)."""
        xy = np.asarray(xy_map_m, dtype=np.float64)
        return xy + np.array([self.origin_easting_m, self.origin_northing_m])

    def utm_to_map(self, en_utm_m: np.ndarray) -> np.ndarray:
        en = np.asarray(en_utm_m, dtype=np.float64)
        return en - np.array([self.origin_easting_m, self.origin_northing_m])

    def map_to_lonlat(self, xy_map_m: np.ndarray) -> np.ndarray:
        """(N,2) map metres -> (N,2) WGS84 [lon_deg, lat_deg]."""
        en = self.map_to_utm(np.atleast_2d(xy_map_m))
        lon, lat = self._to_lonlat.transform(en[:, 0], en[:, 1])
        return np.stack([lon, lat], axis=1)

    def lonlat_to_map(self, lonlat_deg: np.ndarray) -> np.ndarray:
        """(N,2) WGS84 [lon_deg, lat_deg] -> (N,2) map metres."""
        ll = np.atleast_2d(np.asarray(lonlat_deg, dtype=np.float64))
        e, n = self._from_lonlat.transform(ll[:, 0], ll[:, 1])
        return self.utm_to_map(np.stack([e, n], axis=1))

    def grid_convergence_rad(self, xy_map_m: np.ndarray) -> np.ndarray:
        """(N,) meridian convergence at (N,2) map points: the map-frame yaw of true east (radians, CCW).

        UTM grid north differs from true north by up to a few degrees away from the central meridian, so an
        ENU (true) yaw and a map-frame yaw differ by this angle: yaw_map = yaw_enu + grid_convergence_rad.
        Computed numerically (a 10 m step along the meridian through pyproj).
        """
        xy = np.atleast_2d(np.asarray(xy_map_m, dtype=np.float64))
        ll = self.map_to_lonlat(xy)
        north = self.lonlat_to_map(ll + np.array([0.0, 1e-4]))  # ~11 m towards true north
        d = north - xy
        return np.arctan2(d[:, 1], d[:, 0]) - np.pi / 2


@dataclass(frozen=True)
class MapCanvas:
    """A north-up raster over the map frame: its extent and resolution. The only metres<->pixels conversion."""

    x_min_m: float  # west edge (map frame)
    y_max_m: float  # north edge (map frame)
    m_per_px: float
    width_px: int
    height_px: int

    @staticmethod
    def around(center_xy_map_m: np.ndarray, size_px: int | tuple[int, int], m_per_px: float) -> MapCanvas:
        """A canvas of size_px (width, height) centred on a point (the centre lies between pixels if even)."""
        w, h = (size_px, size_px) if isinstance(size_px, int) else size_px
        cx, cy = float(center_xy_map_m[0]), float(center_xy_map_m[1])
        return MapCanvas(cx - w * m_per_px / 2, cy + h * m_per_px / 2, m_per_px, int(w), int(h))

    @staticmethod
    def covering(xy_min_m: np.ndarray, xy_max_m: np.ndarray, m_per_px: float) -> MapCanvas:
        """The smallest canvas, aligned to a multiple of m_per_px, that covers the box."""
        x0 = np.floor(xy_min_m[0] / m_per_px) * m_per_px
        y1 = np.ceil(xy_max_m[1] / m_per_px) * m_per_px
        w = int(np.ceil((xy_max_m[0] - x0) / m_per_px))
        h = int(np.ceil((y1 - xy_min_m[1]) / m_per_px))
        return MapCanvas(float(x0), float(y1), m_per_px, w, h)

    @property
    def shape(self) -> tuple[int, int]:
        """(height_px, width_px), numpy order."""
        return (self.height_px, self.width_px)

    @property
    def x_max_m(self) -> float:
        return self.x_min_m + self.width_px * self.m_per_px

    @property
    def y_min_m(self) -> float:
        return self.y_max_m - self.height_px * self.m_per_px

    def map_to_px(self, xy_map_m: np.ndarray) -> np.ndarray:
        """(...,2) map metres -> (...,2) float pixel coordinates [col, row] (centres at integers)."""
        xy = np.asarray(xy_map_m, dtype=np.float64)
        col = (xy[..., 0] - self.x_min_m) / self.m_per_px - 0.5
        row = (self.y_max_m - xy[..., 1]) / self.m_per_px - 0.5
        return np.stack([col, row], axis=-1)

    def px_to_map(self, colrow_px: np.ndarray) -> np.ndarray:
        """(...,2) pixel coordinates [col, row] -> (...,2) map metres."""
        cr = np.asarray(colrow_px, dtype=np.float64)
        x = self.x_min_m + (cr[..., 0] + 0.5) * self.m_per_px
        y = self.y_max_m - (cr[..., 1] + 0.5) * self.m_per_px
        return np.stack([x, y], axis=-1)

    def pixel_centers_map_m(self) -> tuple[np.ndarray, np.ndarray]:
        """(W,) x of column centres and (H,) y of row centres (north to south)."""
        x = self.x_min_m + (np.arange(self.width_px) + 0.5) * self.m_per_px
        y = self.y_max_m - (np.arange(self.height_px) + 0.5) * self.m_per_px
        return x, y

    def sub_canvas(self, col0: int, row0: int, width_px: int, height_px: int) -> MapCanvas:
        """The canvas of the pixel block [row0:row0+h, col0:col0+w] of this one."""
        return MapCanvas(
            self.x_min_m + col0 * self.m_per_px, self.y_max_m - row0 * self.m_per_px, self.m_per_px,
            width_px, height_px,
        )

    def geotransform(self, geo: GeoFrame) -> tuple[float, float, float, float, float, float]:
        """GDAL-style affine (x0, dx, 0, y0, 0, -dy) of pixel *corners* in UTM metres."""
        e0, n0 = geo.map_to_utm(np.array([self.x_min_m, self.y_max_m]))
        return (float(e0), self.m_per_px, 0.0, float(n0), 0.0, -self.m_per_px)


@dataclass(frozen=True)
class GeoRaster:
    """A georeferenced north-up raster: the satellite orthophoto (H,W,3) uint8, or a road-similarity map
    (H,W) float32, over `canvas` in the map frame of `geo`. `ce90_m`: the horizontal accuracy its producer states
    for the georeference (90 % circular error, m, as imagery vendors give it), None where none is declared."""

    pixels: np.ndarray
    canvas: MapCanvas
    geo: GeoFrame
    ce90_m: float | None = None

    def __post_init__(self) -> None:
        if self.pixels.shape[:2] != self.canvas.shape:
            raise ValueError(f"raster shape {self.pixels.shape[:2]} does not match its canvas {self.canvas.shape}")


# CE90 of a circular normal error with this standard deviation per axis: P(r <= R) = 1 - exp(-R^2 / 2 sigma^2) = 0.9
CE90_PER_SIGMA = math.sqrt(2.0 * math.log(10.0))


def check_ce90_m(value: str | float) -> float:
    """A stated CE90 (m) read from text or a number: 0 up to 10 km; ValueError "<value> is not a distance in
    metres" otherwise (NaN and text that is no number included)."""
    try:
        ce90_m = float(value)
    except ValueError:
        ce90_m = math.nan
    if not 0.0 <= ce90_m < 1e4:  # NaN fails too
        raise ValueError(f"{value!r} is not a distance in metres")
    return ce90_m


def ce90_variance_m2(ce90_m: float | None) -> float:
    """The per-axis variance (m^2) of a stated CE90 (0 where none is stated)."""
    return 0.0 if ce90_m is None else (ce90_m / CE90_PER_SIGMA) ** 2


def gnss_pose_map(fix: GnssFix, geo: GeoFrame) -> Pose2:
    """A GNSS/INS fix as a map-frame pose: position projected to UTM, and the ENU (true-north) heading turned
    into a map (grid) yaw by adding the meridian convergence at that point."""
    xy = geo.lonlat_to_map(np.array([[fix.lon_deg, fix.lat_deg]]))
    yaw = fix.yaw_enu_rad + float(geo.grid_convergence_rad(xy)[0])
    return Pose2(float(xy[0, 0]), float(xy[0, 1]), float(wrap_angle(yaw)))
