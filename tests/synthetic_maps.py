"""Synthetic inputs for the localization tests: a random trail network raster as the satellite (similarity)
map,
and BEV images cut out of it (rotated, cropped, with unobserved holes) at known poses."""

from __future__ import annotations

import cv2
import numpy as np

from simimap.geo import GeoFrame, GeoRaster, MapCanvas
from simimap.matching import warp_patch

GEO = GeoFrame(32648, 500000.0, 4270000.0)


def trail_network(
    rng: np.random.Generator,
    size_m: float = 200.0,
    m_per_px: float = 0.2,
    n_trails: int = 7,
    width_m: float = 3.0,
    route: np.ndarray | None = None,
) -> GeoRaster:
    """(H,W) float32 'road similarity' map in [0,1]: curvy trails ~0.9 on a noisy ~0.2 background, centred on
    0."""
    canvas = MapCanvas.around(np.zeros(2), int(round(size_m / m_per_px)), m_per_px)
    img = np.zeros(canvas.shape, np.float32)
    curves = [random_curve(rng, size_m) for _ in range(n_trails)]
    if route is not None:
        curves.append(route)
    for xy in curves:
        px = np.round(canvas.map_to_px(xy) * 8).astype(np.int32)
        cv2.polylines(img, [px.reshape(-1, 1, 2)], False, 1.0, int(round(width_m / m_per_px)), cv2.LINE_AA, 3)
    noise = cv2.GaussianBlur(rng.random(canvas.shape).astype(np.float32), (0, 0), 3.0)
    img = 0.15 + 0.7 * img + 0.4 * (noise - noise.mean())
    return GeoRaster(np.clip(img, 0, 1).astype(np.float32), canvas, GEO)


def random_curve(rng: np.random.Generator, size_m: float, step_m: float = 1.0) -> np.ndarray:
    """(N,2) a smooth random walk across the square [-size/2, size/2]^2."""
    p = rng.uniform(-size_m / 2, size_m / 2, 2)
    h = rng.uniform(-np.pi, np.pi)
    dh = 0.0
    pts = [p.copy()]
    for _ in range(int(2 * size_m / step_m)):
        dh = 0.9 * dh + rng.normal(0, 0.02)
        h += dh
        p = p + step_m * np.array([np.cos(h), np.sin(h)])
        pts.append(p.copy())
    return np.array(pts)


def rgb_map(sim: GeoRaster, rng: np.random.Generator) -> GeoRaster:
    """An (H,W,3) uint8 'orthophoto' whose colour follows the trail map (brown trails, green-ish
    background)."""
    s = sim.pixels[..., None]
    trail = np.array([150, 120, 90], np.float32)
    grass = np.array([60, 110, 50], np.float32)
    img = s * trail + (1 - s) * grass + rng.normal(0, 6, sim.pixels.shape + (3,))
    return GeoRaster(np.clip(img, 0, 255).astype(np.uint8), sim.canvas, sim.geo)


def bev_from_map(
    raster: GeoRaster,
    pose: np.ndarray,
    size_px: int,
    m_per_px: float,
    rng: np.random.Generator,
    hole_fraction: float = 0.3,
    noise_std: float = 0.03,
) -> tuple[np.ndarray, np.ndarray]:
    """A vehicle-aligned BEV (size_px, size_px[,C]) float32 seen from `pose`, with random blob holes.

    Returns (image, observed); unobserved pixels are set to 0 (the paper's black holes).
    """
    img = warp_patch(raster, pose, (size_px, size_px), m_per_px)
    img = img[..., 0] if raster.pixels.ndim == 2 else img
    img = img + rng.normal(0, noise_std * (1 if raster.pixels.ndim == 2 else 255), img.shape).astype(
        np.float32
    )
    blobs = cv2.GaussianBlur(rng.random((size_px, size_px)).astype(np.float32), (0, 0), size_px / 25)
    observed = blobs > np.quantile(blobs, hole_fraction)
    img = np.where(observed if img.ndim == 2 else observed[..., None], img, 0).astype(np.float32)
    return img, observed
