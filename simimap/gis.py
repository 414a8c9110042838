"""GIS files in and out: the satellite map as a GeoTIFF, the planned route and trajectories as GeoJSON (WGS84).

- `read_geotiff`: a north-up RGB GeoTIFF in a UTM zone -> GeoRaster (needs rasterio, the `geotiff` extra). The
  map frame's origin is the file's `SIMIMAP_MAP_ORIGIN_UTM_M` tag when it has one (`simimap world` writes it), else
  the raster's north-west corner rounded down to whole metres.
- `read_route_geojson`: the route LineString (RFC 7946 lon/lat; `properties.kind` "planned_route", as `simimap
  world` writes it, else "route", else the file's only LineString) -> (N,2) map metres.
- `trajectories_geojson`: trajectories (map frame) -> a FeatureCollection of LineStrings in lon/lat, one per
  trajectory, with the per-vertex times, for QGIS/geojson.io users (simimap/results.py writes it with every
  run's results as trajectories.geojson).

Library code: pyproj and (lazily) rasterio; no simulator import.
"""

from __future__ import annotations

import contextlib
import json
import math
import warnings
from pathlib import Path

import numpy as np

from simimap.geo import GeoFrame, GeoRaster, MapCanvas, check_ce90_m

MAP_ORIGIN_TAG = "SIMIMAP_MAP_ORIGIN_UTM_M"  # GDAL metadata item: "easting northing" of the map frame's origin
# "x_min_m y_max_m": the north-west corner in the map frame, exact (UTM +- origin in float64 is off by ~1e-10 m)
MAP_CANVAS_TAG = "SIMIMAP_MAP_CANVAS_M"
# the map's horizontal accuracy as its producer states it, CE90 in metres (GeoRaster.ce90_m; `simimap world` writes
# a field map's; `localize --map-ce90-m` states or overrides it)
MAP_CE90_TAG = "SIMIMAP_CE90_M"


# A user's orthophoto must resolve the trails: the BEV is 0.2 m/px and trails are 2.4-3.2 m wide, so above 1 m/px a
# trail is under 3 pixels across and the road similarity finds nothing to match; below 0.02 m/px the file is
# more likely in the wrong units than a real 2 cm orthophoto.
MIN_MAP_M_PER_PX = 0.02
MAX_MAP_M_PER_PX = 1.0


def _rasterio():
    try:
        import rasterio
    except ImportError:
        raise ImportError("reading a GeoTIFF map needs rasterio: pip install 'simimappose[geotiff]'") from None
    return rasterio


@contextlib.contextmanager
def open_geotiff(path: str | Path, flag: str = "--map"):
    """An opened rasterio dataset of a usable orthophoto: readable, georeferenced in a projected CRS with an EPSG
    code, north-up square pixels of MIN_MAP_M_PER_PX..MAX_MAP_M_PER_PX, 8-bit bands; else a one-line ValueError
    (FileNotFoundError) naming `flag` and the file."""
    rasterio = _rasterio()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{flag} {path}: no such file")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # NotGeoreferencedWarning: reported below as an error
        try:
            src = rasterio.open(path)
        except rasterio.errors.RasterioError as err:
            raise ValueError(f"{flag} {path}: not a readable raster ({_first_line(err)})") from None
    with src:
        _check_georeference(src, path, flag)
        yield src


def _first_line(err: BaseException) -> str:
    return (str(err).strip().splitlines() or [type(err).__name__])[0]


def _check_georeference(src, path: Path, flag: str) -> None:
    a = src.transform
    if src.crs is None or a.is_identity:
        raise ValueError(f"{flag} {path}: no georeference (no CRS or geotransform); give the file its UTM CRS and "
                         "corner coordinates (gdal_edit.py -a_srs EPSG:326NN -a_ullr ...)")
    epsg = src.crs.to_epsg()
    if epsg is None or not src.crs.is_projected:
        raise ValueError(f"{flag} {path}: CRS {src.crs} is not a projected CRS with an EPSG code; reproject it "
                         "to its UTM zone (gdalwarp -t_srs EPSG:326NN)")
    if abs(a.b) > 1e-12 or abs(a.d) > 1e-12 or a.e >= 0 or not math.isclose(a.a, -a.e, rel_tol=1e-9):
        raise ValueError(f"{flag} {path}: the raster must be north-up with square pixels (affine {tuple(a)[:6]}); "
                         "warp it first (gdalwarp -tr R R)")
    if not MIN_MAP_M_PER_PX <= a.a <= MAX_MAP_M_PER_PX:
        raise ValueError(f"{flag} {path}: {a.a:g} m per pixel, outside {MIN_MAP_M_PER_PX}-{MAX_MAP_M_PER_PX} m/px "
                         "(trails must span pixels, the BEV is 0.2 m/px); resample it (gdalwarp -tr 0.2 0.2)")
    if src.dtypes[0] != "uint8":
        raise ValueError(f"{flag} {path}: bands are {src.dtypes[0]}, expected 8-bit (uint8) RGB")


def read_bands(src, path: Path, flag: str = "--map", **kwargs) -> np.ndarray:
    """src.read(RGB bands, **kwargs), a truncated or corrupt file as a one-line ValueError naming it."""
    rasterio = _rasterio()
    try:
        return src.read([1, 2, 3] if src.count >= 3 else [1, 1, 1], **kwargs)
    except rasterio.errors.RasterioError as err:
        raise ValueError(f"{flag} {path}: the raster data is unreadable, truncated or corrupt "
                         f"({_first_line(err)}); copy the file again") from None


def check_covers(bounds_utm: tuple[float, float, float, float], xy_utm_m: np.ndarray, path: Path,
                 flag: str = "--map") -> None:
    """The map (left, bottom, right, top UTM metres) must hold every point (N,2) of the planned route."""
    left, bottom, right, top = bounds_utm
    e, n = xy_utm_m[:, 0], xy_utm_m[:, 1]
    outside = (e < left) | (e > right) | (n < bottom) | (n > top)
    if outside.any():
        raise ValueError(f"{flag} {path}: {int(outside.sum())} of {len(e)} route points lie outside the map "
                         f"(E {left:.0f}-{right:.0f}, N {bottom:.0f}-{top:.0f}); give a map covering the whole route "
                         "in the same UTM zone")


def stated_ce90_tag(tags: dict[str, str], path: Path, flag: str) -> float | None:
    """The stated accuracy (CE90, m) of a GeoTIFF's MAP_CE90_TAG, None without one."""
    text = tags.get(MAP_CE90_TAG)
    if not text:
        return None
    try:
        return check_ce90_m(text)
    except ValueError as err:
        raise ValueError(f"{flag} {path}: tag {MAP_CE90_TAG} = {err}; remove the tag (gdal_edit.py -unsetmd) or "
                         "state the accuracy with --map-ce90-m") from None


def read_geotiff(path: str | Path, flag: str = "--map") -> GeoRaster:
    """A north-up, square-pixel, 8-bit RGB(A) or grey GeoTIFF in a projected (UTM) CRS -> GeoRaster (H,W,3)."""
    path = Path(path)
    with open_geotiff(path, flag) as src:
        epsg = src.crs.to_epsg()
        a = src.transform
        data = read_bands(src, path, flag)
        tags = src.tags()
    try:
        if tags.get(MAP_ORIGIN_TAG):
            e0, n0 = (float(v) for v in tags[MAP_ORIGIN_TAG].split())
        else:
            e0, n0 = math.floor(a.c), math.floor(a.f)
        geo = GeoFrame(int(epsg), e0, n0)
        x_min, y_max = float(a.c - e0), float(a.f - n0)
        if tags.get(MAP_CANVAS_TAG):
            xt, yt = (float(v) for v in tags[MAP_CANVAS_TAG].split())
            if abs(xt - x_min) < 1e-6 and abs(yt - y_max) < 1e-6:  # the tag agrees with the affine: use it
                x_min, y_max = xt, yt
    except ValueError:
        raise ValueError(f"{flag} {path}: tag {MAP_ORIGIN_TAG} or {MAP_CANVAS_TAG} is not two numbers; remove "
                         "the tag (gdal_edit.py -unsetmd) or rewrite the map with `simimap world`") from None
    ce90_m = stated_ce90_tag(tags, path, flag)
    canvas = MapCanvas(x_min_m=x_min, y_max_m=y_max, m_per_px=float(a.a),
                       width_px=int(data.shape[2]), height_px=int(data.shape[1]))
    return GeoRaster(np.ascontiguousarray(np.moveaxis(data, 0, 2)), canvas, geo, ce90_m)


def read_route_geojson(path: str | Path, geo: GeoFrame) -> np.ndarray:
    """(N,2) map metres of the planned route in a GeoJSON file (WGS84 lon/lat): the LineString feature whose
    `properties.kind` is "planned_route", else "route", else the file's only LineString."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--route {path}: no such file")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"--route {path}: not JSON text ({err}); give a GeoJSON file (RFC 7946)") from None
    if not isinstance(doc, dict):
        raise ValueError(f"--route {path}: not a GeoJSON object; give a Feature or FeatureCollection (RFC 7946)")
    feats = doc.get("features", []) if doc.get("type") == "FeatureCollection" else [doc]
    feats = feats if isinstance(feats, list) else []
    lines = [f for f in feats if isinstance(f, dict) and (f.get("geometry") or {}).get("type") == "LineString"]
    line = None
    for kind in ("planned_route", "route"):
        marked = [f for f in lines if (f.get("properties") or {}).get("kind") == kind]
        if len(marked) == 1:
            line = marked[0]
            break
    if line is None and len(lines) == 1:
        line = lines[0]
    if line is None:
        raise ValueError(f"--route {path}: {len(lines)} LineStrings and none marked as the route; give the planned "
                         'route "properties": {"kind": "planned_route"}')
    try:
        ll = np.asarray(line["geometry"].get("coordinates"), dtype=np.float64)
    except (TypeError, ValueError):
        ll = np.zeros((0, 0))
    if ll.ndim != 2 or ll.shape[1] < 2 or len(ll) < 2 or not np.isfinite(ll).all():
        raise ValueError(f"--route {path}: the route needs at least 2 [lon, lat] points, all numbers")
    if np.any(np.abs(ll[:, 0]) > 180) or np.any(np.abs(ll[:, 1]) > 90):
        raise ValueError(f"--route {path}: coordinates are not WGS84 lon/lat degrees (RFC 7946)")
    return geo.lonlat_to_map(ll[:, :2])


def trajectories_geojson(t_s: np.ndarray, trajectories: dict[str, np.ndarray], geo: GeoFrame,
                         name: str = "trajectories") -> dict:
    """GeoJSON FeatureCollection (WGS84 lon/lat, RFC 7946) of planar trajectories.

    t_s: (N,) times; trajectories: name -> (N,>=2) map-frame [x_m, y_m, ...] (e.g. estimate, groundtruth,
    odometry). One LineString per trajectory; `properties.t_s` holds the time of each vertex."""
    t = np.asarray(t_s, dtype=np.float64)
    feats = []
    for key, xy in trajectories.items():
        xy = np.asarray(xy, dtype=np.float64)
        if len(xy) != len(t):
            raise ValueError(f"trajectory {key!r} has {len(xy)} poses for {len(t)} times")
        ll = geo.map_to_lonlat(xy[:, :2]) if len(xy) else np.zeros((0, 2))
        coords = [[round(float(a), 9), round(float(b), 9)] for a, b in ll]  # 1e-9 deg: 0.1 mm
        feats.append({
            "type": "Feature",
            "geometry": {"type": "LineString", "coordinates": coords},
            "properties": {"kind": key, "frames": len(t), "t_s": [round(float(v), 6) for v in t]},
        })
    return {"type": "FeatureCollection", "name": name, "features": feats}
