"""The global satellite road-similarity map, precomputed offline and cached (paper §III-C, Fig. 7).

Points are sampled every `spacing_m` along the planned route; around each, a `patch_px` square of the
satellite map is run through the U-Net; the features at the route's pixels inside the patch (swept by
`route_half_width_m`) are clustered online into prototypes, and the patch's road similarity is the max cosine
similarity to them. Patches are stitched with a feathered (tent) weight so that overlapping patches blend
without seams. Pixels no patch covers (far from the route) are 0. The result is georeferenced exactly like the
satellite map (same canvas, same GeoFrame).

Cache: one `.npz` per key = sha256 of (satellite pixels, canvas, GeoFrame, route, weights file, config, cache
format version). The file stores its key and a checksum of the map; a file that is unreadable, truncated, of
another key or shape, or whose checksum disagrees is rebuilt. Writes are atomic (temporary file + rename).
The returned map is rounded to float16 precision on both paths, so a cache hit returns identical numbers.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from simimap.geo import GeoRaster
from simimap.similarity.config import SatSimilarityConfig
from simimap.similarity.prototypes import (
    OnlinePrototypes,
    normalize_features,
    polyline_pixels,
    sample_features,
)

log = logging.getLogger(__name__)

CACHE_FORMAT = 1


def resample_polyline(xy: np.ndarray, spacing: float) -> np.ndarray:
    """(N,2) polyline -> (M,2) points every `spacing` along it (first point included, last if it is 1/2 step
    away or more from the previous sample)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(xy) < 2:
        return xy.copy()
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    if s[-1] <= 0:
        return xy[:1].copy()
    t = np.arange(0.0, s[-1] + 1e-9, spacing)
    if s[-1] - t[-1] >= spacing / 2:
        t = np.append(t, s[-1])
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1)


def _tent(n: int) -> np.ndarray:
    """(n,) feather weight: 1 in the middle, falling linearly to ~0 at the borders (never exactly 0)."""
    i = np.arange(n, dtype=np.float32)
    return np.minimum(i + 1, n - i) / ((n + 1) / 2)


def cache_key(
    sat: GeoRaster, route_xy_map_m: np.ndarray, cfg: SatSimilarityConfig, weights_sha256: str
) -> str:
    """sha256 hex of everything the map depends on."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(sat.pixels).view(np.uint8).data)
    pix_digest = h.hexdigest()
    route = np.ascontiguousarray(np.asarray(route_xy_map_m, dtype=np.float64))
    parts = {
        "format": CACHE_FORMAT,
        "pixels": pix_digest,
        "pixels_shape": list(sat.pixels.shape),
        "pixels_dtype": str(sat.pixels.dtype),
        "canvas": [
            sat.canvas.x_min_m,
            sat.canvas.y_max_m,
            sat.canvas.m_per_px,
            sat.canvas.width_px,
            sat.canvas.height_px,
        ],
        "geo": [sat.geo.epsg, sat.geo.origin_easting_m, sat.geo.origin_northing_m],
        "route": hashlib.sha256(route.data).hexdigest(),
        "weights": weights_sha256,
        "cfg": cfg.model_dump(mode="json"),
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def _checksum(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).data).hexdigest()


def _load_cache(path: Path, key: str, shape: tuple[int, int]) -> np.ndarray | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            stored_key = str(z["key"])
            sim16 = z["similarity"]
            checksum = str(z["checksum"])
    except Exception as err:  # noqa: BLE001 - any unreadable file is a corrupt cache
        log.warning("satellite similarity cache %s is unreadable (%s): rebuilding", path, err)
        return None
    if stored_key != key:
        log.warning("satellite similarity cache %s was made for other inputs: rebuilding", path)
        return None
    if sim16.shape != shape or sim16.dtype != np.float16 or _checksum(sim16) != checksum:
        log.warning("satellite similarity cache %s is corrupt (shape/checksum): rebuilding", path)
        return None
    return sim16.astype(np.float32)


def _write_cache(path: Path, key: str, sim16: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, key=np.array(key), similarity=sim16, checksum=np.array(_checksum(sim16)))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def cache_path(cache_dir: Path | str, key: str) -> Path:
    return Path(cache_dir) / f"satsim_{key[:24]}.npz"


def satellite_similarity(
    sat: GeoRaster,
    route_xy_map_m: np.ndarray,
    cfg: SatSimilarityConfig | None = None,
    cache_dir: Path | str | None = None,
    extractor=None,
) -> GeoRaster:
    """Satellite map (H,W,3) uint8 + planned route (N,2) map metres -> road-similarity GeoRaster (H,W) float32
    in [0,1] on the same canvas and GeoFrame. Reads/writes the cache in `cache_dir` (None: no cache).

    `extractor`: a features.FeatureExtractor (default: one for cfg.weights_path).
    """
    from simimap.similarity.features import FeatureExtractor  # torch only when the map is needed

    cfg = cfg or SatSimilarityConfig()
    if sat.pixels.ndim != 3 or sat.pixels.shape[2] != 3 or sat.pixels.dtype != np.uint8:
        raise ValueError(f"satellite map must be (H,W,3) uint8, got {sat.pixels.shape} {sat.pixels.dtype}")
    route = np.asarray(route_xy_map_m, dtype=np.float64)
    if route.ndim != 2 or route.shape[1] != 2 or len(route) < 2:
        raise ValueError(f"route_xy_map_m must be (N>=2, 2) map metres, got shape {route.shape}")
    extractor = extractor or FeatureExtractor(cfg.weights_path)
    key = path = None
    if cache_dir is not None:
        key = cache_key(sat, route, cfg, extractor.weights_sha256)
        path = cache_path(cache_dir, key)
        cached = _load_cache(path, key, sat.canvas.shape)
        if cached is not None:
            log.info("satellite similarity: cache hit %s", path)
            return GeoRaster(cached, sat.canvas, sat.geo)
    t0 = time.perf_counter()
    sim = compute_satellite_similarity(sat, route, cfg, extractor)
    sim16 = sim.astype(np.float16)
    if path is not None:
        _write_cache(path, key, sim16)
    log.info("satellite similarity: %d x %d map in %.1f s", *sat.canvas.shape, time.perf_counter() - t0)
    return GeoRaster(sim16.astype(np.float32), sat.canvas, sat.geo)


def compute_satellite_similarity(
    sat: GeoRaster, route: np.ndarray, cfg: SatSimilarityConfig, extractor
) -> np.ndarray:
    """The uncached computation: (H,W) float32 road similarity (see module docstring)."""
    H, W = sat.canvas.shape
    m_per_px = sat.canvas.m_per_px
    route_px = sat.canvas.map_to_px(route)
    road_px = polyline_pixels(route_px, cfg.route_half_width_m / m_per_px, step_px=1.0)
    centres = sat.canvas.map_to_px(resample_polyline(route, cfg.spacing_m))
    num = np.zeros((H, W), np.float32)
    den = np.zeros((H, W), np.float32)
    P = cfg.patch_px
    for c, r in centres:
        c0 = int(np.clip(round(c - P / 2), 0, max(W - P, 0)))
        r0 = int(np.clip(round(r - P / 2), 0, max(H - P, 0)))
        c1, r1 = min(c0 + P, W), min(r0 + P, H)
        patch = sat.pixels[r0:r1, c0:c1]
        ph, pw = patch.shape[:2]
        feats = extractor.features(patch, None, scale=cfg.feature_scale)
        fh, fw = feats.shape[1:]
        feats = normalize_features(feats, None, cfg.feature_norm)
        # road pixels of this patch, in feature-map pixels
        local = road_px - np.array([c0, r0])
        inside = (local[:, 0] > -1) & (local[:, 0] < pw) & (local[:, 1] > -1) & (local[:, 1] < ph)
        local_s = (local[inside] + 0.5) * np.array([fw / pw, fh / ph]) - 0.5
        samples = sample_features(feats, local_s)
        if len(samples) == 0:
            continue
        protos = OnlinePrototypes(cfg.prototypes, feats.shape[0])
        protos.update(samples)
        s = protos.similarity(feats)
        if (fh, fw) != (ph, pw):
            import cv2

            s = cv2.resize(s, (pw, ph), interpolation=cv2.INTER_LINEAR)
        wgt = np.outer(_tent(ph), _tent(pw)).astype(np.float32)
        num[r0:r1, c0:c1] += wgt * s
        den[r0:r1, c0:c1] += wgt
    out = np.zeros((H, W), np.float32)
    np.divide(num, den, out=out, where=den > 0)
    return np.clip(out, 0.0, 1.0)
