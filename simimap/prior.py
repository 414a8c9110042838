"""The map prior: what the vehicle knows before driving (satellite orthophoto, georeference, planned route),
stored with a sensor log as attachments, and built into the `MapPrior` the methods of a run need."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from simimap.geo import GeoFrame, GeoRaster, MapCanvas
from simimap.logio import ATTACHMENTS_DIR, Log, LogError, decode_png, png_damage
from simimap.methods import MapPrior, method_spec

PRIOR_IMAGE = "satellite.png"
PRIOR_META = "prior.json"


def prior_attachments(satellite: GeoRaster, route_xy_map_m: np.ndarray) -> dict[str, bytes]:
    """The map prior (satellite orthophoto + georeference + planned route) as files for a sensor log."""
    import cv2

    ok, png = cv2.imencode(".png", np.ascontiguousarray(satellite.pixels[..., ::-1]))
    if not ok:
        raise ValueError("could not encode the satellite map as PNG")
    meta = {
        "canvas": dataclasses.asdict(satellite.canvas),
        "geo": dataclasses.asdict(satellite.geo),
        "route_xy_map_m": np.asarray(route_xy_map_m).tolist(),
        "ce90_m": satellite.ce90_m,  # the map's stated georegistration accuracy (None: not declared)
    }
    return {PRIOR_IMAGE: png.tobytes(), PRIOR_META: json.dumps(meta).encode()}


def prior_from_log(log_: Log) -> tuple[GeoRaster, np.ndarray]:
    """(satellite GeoRaster, route (N,2)) stored in a sensor log by `prior_attachments`."""

    meta_path = log_.path / ATTACHMENTS_DIR / PRIOR_META
    try:
        meta = json.loads(log_.attachment(PRIOR_META).decode("utf-8"))
        canvas, geo = MapCanvas(**meta["canvas"]), GeoFrame(**meta["geo"])
        route = np.asarray(meta["route_xy_map_m"], dtype=np.float64)
        ce90_m = meta.get("ce90_m")  # logs recorded before it was declared carry none
        if ce90_m is not None and not (isinstance(ce90_m, (int, float)) and 0.0 <= ce90_m < 1e4):
            raise ValueError(f"ce90_m = {ce90_m!r} is not a distance in metres")
        corners = [canvas.x_min_m, canvas.y_max_m, geo.origin_easting_m, geo.origin_northing_m]
        if not (float(canvas.m_per_px) > 0 and np.isfinite(corners).all() and 32601 <= int(geo.epsg) <= 32760):
            raise ValueError("canvas or georeference out of range (m_per_px > 0, finite corners, a UTM EPSG code)")
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        raise LogError(f"{meta_path}: malformed map prior ({type(err).__name__}: {err}); the log was "
                       "modified, record it again") from None
    data = log_.attachment(PRIOR_IMAGE)
    px = decode_png(data)
    if px is None:
        raise LogError(f"{log_.path / ATTACHMENTS_DIR / PRIOR_IMAGE}: the satellite map attachment is not a "
                       f"readable PNG ({png_damage(data) or 'not decodable'}); the log was modified, record it again")
    if px.shape[:2] != canvas.shape:
        raise LogError(f"{meta_path}: the map prior's canvas ({canvas.height_px}x{canvas.width_px} px) does not match "
                       f"the satellite image ({px.shape[0]}x{px.shape[1]} px); the log was modified, record it again")
    sat = GeoRaster(np.ascontiguousarray(px[..., ::-1]), canvas, geo, None if ce90_m is None else float(ce90_m))
    return sat, route


def prior_geo(log_: Log) -> GeoFrame | None:
    """The georeference of a sensor log's map prior (None: the log carries none)."""
    try:
        meta = json.loads(log_.attachment(PRIOR_META))
    except LogError:  # no prior attached
        return None
    return GeoFrame(**meta["geo"])


def build_prior(satellite: GeoRaster, route_xy_map_m: np.ndarray, methods: Sequence[str],
                cache_dir: Path | None) -> MapPrior:
    """The MapPrior the methods need; the satellite similarity map only when one of them matches in the
    road-similarity space (computed once, cached in `cache_dir`)."""
    sat_sim = None
    if any(method_spec(m).needs_satellite_similarity for m in methods):
        from simimap.similarity import satellite_similarity

        sat_sim = satellite_similarity(satellite, route_xy_map_m, cache_dir=cache_dir)
    return MapPrior(satellite, route_xy_map_m, sat_sim)
