"""Synthetic road images for the similarity tests (numpy + OpenCV only): a curved trail band through a
textured background, with a known road mask."""

from __future__ import annotations

import cv2
import numpy as np

PALETTES = {
    # (road rgb, background rgb, background blob rgb)
    "summer": ((150, 120, 85), (70, 120, 50), (40, 80, 30)),
    "winter": ((225, 225, 230), (200, 205, 215), (110, 100, 90)),
    "ir": ((180, 180, 180), (90, 90, 90), (60, 60, 60)),
}


def _noise(rng: np.random.Generator, size: int, blur: float) -> np.ndarray:
    n = rng.standard_normal((size, size)).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), blur)
    return n / (n.std() + 1e-6)


def synthetic_road(
    rng: np.random.Generator, size: int = 128, palette: str = "summer", width_px: float = 10.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """-> image (S,S,3) uint8, road mask (S,S) bool, road centreline (N,2) [col,row] pixels."""
    road_c, bg_c, blob_c = (np.array(c, np.float32) for c in PALETTES[palette])
    rows = np.arange(size, dtype=np.float64)
    a, ph = rng.uniform(0.05, 0.15) * size, rng.uniform(0, 2 * np.pi)
    cols = size / 2 + a * np.sin(2 * np.pi * rows / size * rng.uniform(0.5, 1.2) + ph)
    centre = np.stack([cols, rows], axis=1)
    yy, xx = np.mgrid[0:size, 0:size]
    mask = np.abs(xx - cols[yy]) < width_px / 2
    blobs = _noise(rng, size, 4.0) > 0.6
    img = np.where(blobs[..., None], blob_c, bg_c) + 18.0 * _noise(rng, size, 1.0)[..., None]
    road = road_c + 6.0 * _noise(rng, size, 2.0)[..., None]
    img = np.where(mask[..., None], road, img)
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    return np.clip(img, 0, 255).astype(np.uint8), mask, centre
