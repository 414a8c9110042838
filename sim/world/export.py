"""export_world(world, out_dir): the files of `simimap world` — satellite map, georeference, route, previews.

Written into out_dir:
  satellite.png          the orthophoto at satellite.m_per_px, north-up (streamed band by band: memory stays
                         one band of tiles, whatever the map size); the real one if satellite.geotiff_path
  satellite.json         georeference: EPSG, GDAL affine (pixel corners, UTM metres), size, map-frame origin
  satellite.pgw, .prj    the same as an ESRI world file + WKT, so GIS tools place the PNG
  satellite.tif          the same pixels as a GeoTIFF with its CRS (EPSG) and affine, tiled and deflated, tagged
                         with the map frame's origin (needs rasterio, the `geotiff` extra; skipped without it)
  route.geojson          the planned route (kind "planned_route", full precision), every trail (the route's trail
                         is kind "route"), start and goal in WGS84 lon/lat, through pyproj
  preview_strip.png      one place (a junction) as: satellite, summer, autumn, winter, IR day, IR night
  preview_<view>.png     each panel of the strip alone
  satellite_preview.png  the whole map downsampled (<= 1600 px), the route drawn on it (README picture)
"""

from __future__ import annotations

import json
import logging
import math
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
from pyproj import CRS

from sim.scenario import Season, TimeOfDay
from sim.world.appearance import render_ground
from sim.world.model import TrailKind, World
from sim.world.orthophoto import TILE_PX, is_exact_render, render_orthophoto, satellite_canvas, satellite_map
from simimap.geo import GeoFrame, GeoRaster, MapCanvas
from simimap.gis import MAP_CANVAS_TAG, MAP_CE90_TAG, MAP_ORIGIN_TAG
from simimap.types import Modality

log = logging.getLogger(__name__)

PREVIEW_MAX_PX = 1600
PREVIEW_SIZE_M = 60.0
PREVIEW_M_PER_PX = 0.1


class PngStreamWriter:
    """Writes an 8-bit RGB PNG row band by row band (zlib stream, 'Up' filter), never holding the image."""

    def __init__(self, path: Path, width_px: int, height_px: int, level: int = 3) -> None:
        self.path, self.width, self.height = path, width_px, height_px
        self._f = open(path, "wb")  # noqa: SIM115 (closed in close())
        self._f.write(b"\x89PNG\r\n\x1a\n")
        self._chunk(b"IHDR", struct.pack(">IIBBBBB", width_px, height_px, 8, 2, 0, 0, 0))
        self._z = zlib.compressobj(level)
        self._prev = np.zeros((1, width_px, 3), np.uint8)
        self._rows = 0

    def _chunk(self, kind: bytes, data: bytes) -> None:
        self._f.write(struct.pack(">I", len(data)) + kind + data)
        self._f.write(struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    def write_rows(self, rows: np.ndarray) -> None:
        """rows: (n, width, 3) uint8, the next n rows from the top."""
        if rows.shape[1:] != (self.width, 3) or rows.dtype != np.uint8:
            raise ValueError(f"rows must be (n, {self.width}, 3) uint8, got {rows.shape} {rows.dtype}")
        up = rows - np.concatenate([self._prev, rows[:-1]])  # uint8 wraps: PNG filter type 2 ("Up")
        self._prev = rows[-1:].copy()
        raw = np.concatenate([np.full((len(rows), 1), 2, np.uint8), up.reshape(len(rows), -1)], axis=1)
        data = self._z.compress(raw.tobytes())
        if data:
            self._chunk(b"IDAT", data)
        self._rows += len(rows)

    def abort(self) -> None:
        """Close and delete an unfinished file."""
        self._f.close()
        self.path.unlink(missing_ok=True)

    def close(self) -> None:
        if self._rows != self.height:
            self._f.close()
            raise ValueError(f"{self.path}: wrote {self._rows} rows of {self.height}")
        self._chunk(b"IDAT", self._z.flush())
        self._chunk(b"IEND", b"")
        self._f.close()


def open_geotiff(path: Path, canvas: MapCanvas, geo: GeoFrame, ce90_m: float | None = None):
    """A rasterio dataset open for writing the satellite map as an RGB GeoTIFF (EPSG CRS, affine of the canvas,
    map origin tag, the stated accuracy's tag when one is given), or None when rasterio is not installed. Write
    rows with `write_geotiff_rows`; close it."""
    try:
        import rasterio
        from rasterio.transform import Affine
    except ImportError:
        log.warning("rasterio is not installed: no satellite.tif (pip install 'simimappose[geotiff]')")
        return None
    gt = canvas.geotransform(geo)
    ds = rasterio.open(
        path, "w", driver="GTiff", width=canvas.width_px, height=canvas.height_px, count=3, dtype="uint8",
        crs=f"EPSG:{geo.epsg}", transform=Affine(gt[1], gt[2], gt[0], gt[4], gt[5], gt[3]), photometric="RGB",
        tiled=True, blockxsize=256, blockysize=256, compress="deflate",
    )
    ds.update_tags(**{MAP_ORIGIN_TAG: f"{geo.origin_easting_m!r} {geo.origin_northing_m!r}",
                      MAP_CANVAS_TAG: f"{canvas.x_min_m!r} {canvas.y_max_m!r}"})
    if ce90_m is not None:
        ds.update_tags(**{MAP_CE90_TAG: repr(float(ce90_m))})
    return ds


def write_geotiff_rows(ds, r0: int, rows: np.ndarray) -> None:
    """rows: (n, width, 3) uint8, the rows r0..r0+n of the map."""
    from rasterio.windows import Window

    ds.write(np.moveaxis(rows, 2, 0), window=Window(0, r0, rows.shape[1], rows.shape[0]))


def _write_png(path: Path, rgb: np.ndarray) -> Path:
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"could not write {path}")
    return path


def georeference(world: World, canvas: MapCanvas) -> dict:
    """The satellite map's georeference as a JSON-able dict (GDAL affine of pixel corners, UTM metres)."""
    gt = canvas.geotransform(world.geo)
    return {
        "epsg": world.geo.epsg,
        "crs": f"EPSG:{world.geo.epsg}",
        "geotransform": list(gt),
        "geotransform_doc": "GDAL: x_utm = gt[0] + col*gt[1] + row*gt[2]; "
        "y_utm = gt[3] + col*gt[4] + row*gt[5]"
        " (pixel corners; pixel centres at col+0.5, row+0.5)",
        "width_px": canvas.width_px,
        "height_px": canvas.height_px,
        "m_per_px": canvas.m_per_px,
        "map_origin_utm_m": [world.geo.origin_easting_m, world.geo.origin_northing_m],
        "map_canvas": {"x_min_m": canvas.x_min_m, "y_max_m": canvas.y_max_m},
        "capture_season": world.scenario.satellite.capture_season.value,
        "scene": world.scenario.name,
        "seed": world.scenario.seed,
    }


def route_geojson(world: World) -> dict:
    """GeoJSON FeatureCollection (RFC 7946: WGS84 lon/lat) of the route, its start and goal, all trails."""

    def line(xy: np.ndarray) -> list[list[float]]:
        return [[round(float(a), 8), round(float(b), 8)] for a, b in world.geo.map_to_lonlat(xy)]

    feats = []
    for i, t in enumerate(world.trails):
        seg = np.linalg.norm(np.diff(t.xy_map_m, axis=0), axis=1).sum()
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "LineString", "coordinates": line(t.xy_map_m)},
                "properties": {
                    "kind": TrailKind(t.kind).name.lower(),
                    "index": i,
                    "width_m": t.width_m,
                    "length_m": round(float(seg), 2),
                },
            }
        )
    # the planned route (the localizer's prior: digitised from the map in the field profile, the trail's centreline
    # in the ideal one), unrounded (shortest float repr): `simimap localize --route` reads it back
    planned = world.prior_route_xy_map_m
    route_ll = world.geo.map_to_lonlat(planned)
    seg = np.linalg.norm(np.diff(planned, axis=0), axis=1).sum()
    feats.append({
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": [[float(a), float(b)] for a, b in route_ll]},
        "properties": {"kind": "planned_route", "length_m": round(float(seg), 2)},
    })
    for name, p in (("start", world.route_xy_map_m[0]), ("goal", world.route_xy_map_m[-1])):
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": line(p[None])[0]},
                "properties": {"kind": name},
            }
        )
    return {"type": "FeatureCollection", "name": f"{world.scenario.name}_route", "features": feats}


def preview_place(world: World) -> np.ndarray:
    """(2,) map point of the previews: the junction nearest the middle of the route (else the middle)."""
    mid = world.route_xy_map_m[len(world.route_xy_map_m) // 2]
    starts = [t.xy_map_m[0] for t in world.trails if t.kind == TrailKind.SIDE]
    if not starts:
        return mid
    starts = np.array(starts)
    return starts[np.argmin(np.linalg.norm(starts - mid, axis=1))]


def whole_satellite(world: World) -> GeoRaster | None:
    """The satellite map made whole where it must be (a real GeoTIFF, or a field-grade map whose effects span the
    map), None where the exact render can be streamed tile by tile (render_orthophoto of world.at_capture())."""
    return None if is_exact_render(world) else satellite_map(world)


def preview_panels(world: World, center_xy_map_m: np.ndarray | None = None,
                   real: GeoRaster | None = None) -> dict[str, np.ndarray]:
    """name -> (H,W,3) uint8 views of one 60 m place at 0.1 m/px: the satellite, each season, IR day/night.
    real: whole_satellite(world) where the caller has it already (None: made here when needed)."""
    c = preview_place(world) if center_xy_map_m is None else np.asarray(center_xy_map_m)
    n = int(PREVIEW_SIZE_M / PREVIEW_M_PER_PX)
    canvas = MapCanvas.around(c, n, PREVIEW_M_PER_PX)
    if real is None:
        real = whole_satellite(world)
    if real is not None:  # a real or field-grade orthophoto, resampled onto the preview canvas
        xs, ys = canvas.pixel_centers_map_m()
        cr = real.canvas.map_to_px(np.stack(np.meshgrid(xs, ys), axis=-1)).astype(np.float32)
        panels = {"satellite": cv2.remap(real.pixels, cr[..., 0], cr[..., 1], cv2.INTER_LINEAR)}
    else:
        sat = satellite_canvas(world)
        view = render_orthophoto(
            world.at_capture(), MapCanvas.around(c, int(PREVIEW_SIZE_M / sat.m_per_px), sat.m_per_px))
        panels = {"satellite": cv2.resize(view, (n, n), interpolation=cv2.INTER_LINEAR)}
    for s in Season:
        panels[s.value] = render_ground(world, canvas, s, TimeOfDay.DAY, Modality.RGB)
    drive = world.scenario.drive.season
    panels["ir_day"] = render_ground(world, canvas, drive, TimeOfDay.DAY, Modality.IR)
    panels["ir_night"] = render_ground(world, canvas, drive, TimeOfDay.NIGHT, Modality.IR)
    return panels


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (12 + 13 * len(text), 30), (0, 0, 0), -1)
    cv2.putText(out, text, (6, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _stream_satellite(world: World, out: Path, canvas: MapCanvas, factor: int,
                      real: GeoRaster | None) -> tuple[list[Path], np.ndarray]:
    """satellite.png (and satellite.tif with rasterio), streamed band by band, and the map downsampled by
    `factor` (assembled on the way); returns the paths and that small map. real: whole_satellite(world)."""
    band = (TILE_PX // factor) * factor
    small = np.zeros((math.ceil(canvas.height_px / factor), math.ceil(canvas.width_px / factor), 3), np.uint8)
    captured = world.at_capture()

    def block(c0: int, r0: int, w: int, h: int) -> np.ndarray:
        if real is not None:
            return real.pixels[r0 : r0 + h, c0 : c0 + w]
        return render_orthophoto(captured, canvas.sub_canvas(c0, r0, w, h))

    png = PngStreamWriter(out / "satellite.png", canvas.width_px, canvas.height_px)
    tif = open_geotiff(out / "satellite.tif", canvas, world.geo, None if real is None else real.ce90_m)
    try:
        for r0 in range(0, canvas.height_px, band):
            h = min(band, canvas.height_px - r0)
            rows = np.empty((h, canvas.width_px, 3), np.uint8)
            for c0 in range(0, canvas.width_px, band):
                w = min(band, canvas.width_px - c0)
                rows[:, c0 : c0 + w] = block(c0, r0, w, h)
            png.write_rows(rows)
            if tif is not None:
                write_geotiff_rows(tif, r0, rows)
            sh, sw = math.ceil(h / factor), small.shape[1]
            small[r0 // factor : r0 // factor + sh] = cv2.resize(rows, (sw, sh), interpolation=cv2.INTER_AREA)
            log.info("satellite.png: %d/%d rows", r0 + h, canvas.height_px)
        png.close()
        if tif is not None:
            tif.close()
    except BaseException:
        png.abort()
        if tif is not None:
            tif.close()
            (out / "satellite.tif").unlink(missing_ok=True)
        raise
    return [png.path] + ([out / "satellite.tif"] if tif is not None else []), small


def _write_georeference(world: World, out: Path, canvas: MapCanvas) -> list[Path]:
    """satellite.json, the ESRI world file satellite.pgw and satellite.prj."""
    geo = georeference(world, canvas)
    paths = [out / "satellite.json", out / "satellite.pgw", out / "satellite.prj"]
    paths[0].write_text(json.dumps(geo, indent=2))
    gt = geo["geotransform"]
    # ESRI world file: pixel size, rotations, centre of the upper-left pixel
    paths[1].write_text(
        "\n".join(f"{v:.6f}" for v in (gt[1], gt[4], gt[2], gt[5], gt[0] + 0.5 * gt[1], gt[3] + 0.5 * gt[5]))
        + "\n"
    )
    paths[2].write_text(CRS.from_epsg(world.geo.epsg).to_wkt(version="WKT1_ESRI"))
    return paths


def export_world(world: World, out_dir: str | Path) -> list[Path]:
    """Write the satellite map, its georeference, the route and previews into out_dir; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    canvas = satellite_canvas(world)
    factor = max(1, math.ceil(max(canvas.width_px, canvas.height_px) / PREVIEW_MAX_PX))
    real = whole_satellite(world)  # made once, for the streamed files and the preview
    paths, small = _stream_satellite(world, out, canvas, factor, real)
    paths += _write_georeference(world, out, canvas)

    p = out / "route.geojson"
    p.write_text(json.dumps(route_geojson(world)))
    paths.append(p)

    # the whole map with the route drawn
    small_canvas = MapCanvas(
        canvas.x_min_m, canvas.y_max_m, canvas.m_per_px * factor, small.shape[1], small.shape[0]
    )
    pts = np.rint(small_canvas.map_to_px(world.prior_route_xy_map_m) * 16).astype(np.int32).reshape(-1, 1, 2)
    lw = max(2, small.shape[1] // 500)
    cv2.polylines(small, [pts], False, (230, 30, 30), lw, cv2.LINE_AA, shift=4)
    for xy, col in ((world.route_xy_map_m[0], (40, 220, 40)), (world.route_xy_map_m[-1], (250, 220, 30))):
        cp = np.rint(small_canvas.map_to_px(xy)).astype(int)
        cv2.circle(small, (int(cp[0]), int(cp[1])), 4 * lw, col, -1, cv2.LINE_AA)
    paths.append(_write_png(out / "satellite_preview.png", small))

    panels = preview_panels(world, real=real)
    for name, img in panels.items():
        paths.append(_write_png(out / f"preview_{name}.png", img))
    gap = np.full((next(iter(panels.values())).shape[0], 6, 3), 255, np.uint8)
    strip = []
    for name, img in panels.items():
        strip += [_label(img, name.replace("_", " ")), gap]
    paths.append(_write_png(out / "preview_strip.png", np.concatenate(strip[:-1], axis=1)))
    log.info("exported %d files to %s", len(paths), out)
    return paths
