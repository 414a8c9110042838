"""The one check of a LiDAR scan's arrays, and the range filter into the base frame (odometry and BEV).

A scan is usable when it exists, its points are (N,3) with N > 0 and it has one timestamp per point. A count
mismatch means the arrays cannot be paired (a truncated or corrupt message: which stamp belongs to which
point is unknown), so the scan is dropped with a warning, never repaired by guessing stamps.
"""

from __future__ import annotations

import logging

import numba
import numpy as np

from simimap.types import Frame

log = logging.getLogger(__name__)


def checked_scan(frame: Frame) -> tuple[np.ndarray, np.ndarray] | None:
    """The frame's scan points (N,3) float64 in the LiDAR frame and their times (N,) float64, or None when the
    frame has no usable scan (none, not (N,3), empty, or not one timestamp per point: warned)."""
    scan = frame.scan
    if scan is None:
        return None
    p = np.asarray(scan.points_lidar_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        return None
    t = np.asarray(scan.t_point_s, dtype=np.float64)
    if t.shape != (len(p),):
        log.warning("frame %d: %d points but timestamps of shape %s; scan ignored", frame.index, len(p), t.shape)
        return None
    return p, t


def in_range_to_base(
    p_lidar_m: np.ndarray, t_point_s: np.ndarray, T_base_lidar: np.ndarray, min_range_m: float, max_range_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (N,3) in the LiDAR frame with finite coordinates, a finite time and a range in [min, max] ->
    (M,3) in the base frame (`T_base_lidar` (4,4)), their times (M,) and their ranges from the LiDAR (M,)."""
    return _in_range_to_base(
        np.ascontiguousarray(p_lidar_m, dtype=np.float64),
        np.ascontiguousarray(t_point_s, dtype=np.float64),
        np.ascontiguousarray(T_base_lidar, dtype=np.float64),
        float(min_range_m),
        float(max_range_m),
    )


@numba.njit(cache=True)
def _in_range_to_base(p_lidar, t, T_base_lidar, min_range, max_range):
    """Kernel of `in_range_to_base`: one pass (numpy's masks took 18 ms per 83k-point scan)."""
    n = p_lidar.shape[0]
    out = np.empty((n, 3))
    t_out = np.empty(n)
    r_out = np.empty(n)
    T = T_base_lidar
    m = 0
    for i in range(n):
        x, y, z = p_lidar[i, 0], p_lidar[i, 1], p_lidar[i, 2]
        r = np.sqrt(x * x + y * y + z * z)
        if not (min_range <= r <= max_range) or not np.isfinite(t[i]):  # NaN fails the comparison
            continue
        for k in range(3):
            out[m, k] = T[k, 0] * x + T[k, 1] * y + T[k, 2] * z + T[k, 3]
        t_out[m] = t[i]
        r_out[m] = r
        m += 1
    return out[:m], t_out[:m], r_out[:m]


def azimuth_coverage(p_m: np.ndarray, bins: int, min_points: int) -> float:
    """The fraction of `bins` equal azimuth sectors (about z, from -pi) holding at least `min_points` of the
    (N,3) points `p_m`: 1.0 for a scan that sees all around, 0.5 with half its window blocked."""
    counts = _azimuth_counts(np.ascontiguousarray(p_m, dtype=np.float64), int(bins))
    return float(np.count_nonzero(counts >= min_points)) / bins


@numba.njit(cache=True)
def _azimuth_counts(p, bins):
    """Kernel of `azimuth_coverage`: points per sector (0.7 ms for 18k points)."""
    counts = np.zeros(bins, np.int64)
    scale = bins / (2.0 * np.pi)
    for i in range(p.shape[0]):
        k = int((np.arctan2(p[i, 1], p[i, 0]) + np.pi) * scale)
        counts[min(k, bins - 1)] += 1
    return counts
