"""The LiDAR's numba kernels after the cast: ground-vegetation returns, the blind zone, noisy points.

Inputs are bundles as in sim.sensors.lidar_kernels (`ColumnPoses`, `TerrainGrid`) plus the ground-vegetation
layer (`VegetationGrid`).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from sim.sensors.lidar_kernels import HIT_TERRAIN
from sim.sensors.lidar_terrain import bilinear_height


class VegetationGrid(NamedTuple):
    """The ground-vegetation layer (sim.world.ground_cover): height (H,W) m and extinction (H,W) 1/m, north-up,
    on its own canvas (x of its west edge, y of its north edge, cell size)."""

    height_m: np.ndarray
    extinction_per_m: np.ndarray
    x_min_m: float
    y_max_m: float
    m_per_px: float


# Step along the ray (m) of the march that finds where a beam enters the ground-vegetation layer; the entry is
# then refined linearly between the last two samples. 0.1 m: well under the layer heights (0.1-0.5 m) and the
# 1 m cells of the layer, and the march costs ~ path in the layer / step lookups per terrain return.
LAYER_STEP_M = 0.1


@numba.njit(cache=True, inline="always")
def _above_layer_top(t, ox, oy, oz, dx, dy, dz, veg_h, x_min, y_max, m_per_px, z, tx_min, ty_max, inv_tm):
    """Height (m) of the ray point o + t d above the vegetation layer's top there (terrain + layer height,
    nearest layer cell, 0 outside the layer's canvas)."""
    x, y = ox + t * dx, oy + t * dy
    col = np.rint((x - x_min) / m_per_px - 0.5)
    row = np.rint((y_max - y) / m_per_px - 0.5)
    h = 0.0
    if 0 <= col < veg_h.shape[1] and 0 <= row < veg_h.shape[0]:
        h = veg_h[int(row), int(col)]
    return oz + t * dz - bilinear_height(x, y, z, tx_min, ty_max, inv_tm, z.shape[0], z.shape[1]) - h


@numba.njit(cache=True)
def vegetation_returns(r, kind, poses, dirs, n_beams, layer, terrain, unit_exp):
    """In place: every finite terrain return r[i] (ray i = column * n_beams + beam, direction dirs[i] in the
    LiDAR frame) whose ground hit lies in the ground-vegetation layer (VegetationGrid) moved into the layer as
    GroundVegetation.apply does (same march, same nearest-cell lookups), the j-th such ray using unit_exp[j].

    The layer entry: marched back from the ground hit at range r in LAYER_STEP_M steps over the real terrain and
    layer heights until the ray is above the layer's top, then refined linearly between the last two samples (0 if
    it never leaves the layer). ~9 steps a ray on default (548k a scan); the height above the top at the hit itself
    is evaluated only when the first step already leaves the layer (the only time the refinement needs it)."""
    origins, rots = poses
    veg_h, veg_k, x_min, y_max, m_per_px = layer
    z, tx_min, ty_max, t_m = terrain
    inv_tm = 1.0 / t_m
    H, W = veg_h.shape
    j = 0
    for i in range(r.shape[0]):
        if kind[i] != HIT_TERRAIN or not np.isfinite(r[i]):
            continue
        c = i // n_beams
        R = rots[c]
        dx = R[0, 0] * dirs[i, 0] + R[0, 1] * dirs[i, 1] + R[0, 2] * dirs[i, 2]
        dy = R[1, 0] * dirs[i, 0] + R[1, 1] * dirs[i, 1] + R[1, 2] * dirs[i, 2]
        dz = R[2, 0] * dirs[i, 0] + R[2, 1] * dirs[i, 1] + R[2, 2] * dirs[i, 2]
        ox, oy, oz = origins[c, 0], origins[c, 1], origins[c, 2]
        ri = r[i]
        gx, gy = ox + ri * dx, oy + ri * dy
        col = np.rint((gx - x_min) / m_per_px - 0.5)
        row = np.rint((y_max - gy) / m_per_px - 0.5)
        e = unit_exp[j]
        j += 1
        if col < 0 or col >= W or row < 0 or row >= H:
            continue
        if veg_h[int(row), int(col)] <= 0:
            continue
        entry, t_in, f_in = 0.0, ri, np.nan
        while t_in > 0.0:
            t = max(t_in - LAYER_STEP_M, 0.0)
            f = _above_layer_top(t, ox, oy, oz, dx, dy, dz, veg_h, x_min, y_max, m_per_px, z, tx_min, ty_max, inv_tm)
            if f >= 0.0:
                if t_in == ri:  # the first step: the previous sample is the hit itself
                    f_in = _above_layer_top(ri, ox, oy, oz, dx, dy, dz, veg_h, x_min, y_max, m_per_px, z, tx_min,
                                            ty_max, inv_tm)
                entry = t + (t_in - t) * f / (f - f_in) if f > f_in else t
                break
            t_in, f_in = t, f
        depth = e / veg_k[int(row), int(col)]
        if entry + depth < ri:
            r[i] = entry + depth


@numba.njit(cache=True)
def count_returns(r, kind, min_r):
    """Rays with a surface hit at or beyond min_r (the blind zone)."""
    n = 0
    for i in range(r.shape[0]):
        if kind[i] != 0 and r[i] >= min_r:
            n += 1
    return n


@numba.njit(cache=True)
def assemble_points(r, kind, min_r, max_r, noise, lost, dirs, t_cols, n_beams):
    """Noisy points of the returns in ray order; the k-th return (as counted by count_returns) gets noise[k]
    and lost[k]. Returns (points (N,3), t_point (N,), ring (N,) uint16)."""
    n = noise.shape[0]
    pts = np.empty((n, 3))
    tp = np.empty(n)
    ring = np.empty(n, dtype=np.uint16)
    k = 0
    m = 0
    for i in range(r.shape[0]):
        if kind[i] != 0 and r[i] >= min_r:
            rr = r[i] + noise[k]
            if not lost[k] and min_r <= rr <= max_r:
                pts[m, 0] = rr * dirs[i, 0]
                pts[m, 1] = rr * dirs[i, 1]
                pts[m, 2] = rr * dirs[i, 2]
                tp[m] = t_cols[i // n_beams]
                ring[m] = i % n_beams
                m += 1
            k += 1
    return pts[:m].copy(), tp[:m].copy(), ring[:m].copy()
