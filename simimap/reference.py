"""The reference paths: the slow, literal implementations that the fast ones are measured and tested against
(issue 15: keep them in one named module that the tests and the benchmark use).

- `ncc_reference`: eq. 3 per pose, one warp per particle (`NccConfig.method = "reference"` runs it in the
  localizer); `simimap.matching.ncc_fast` equals it at the snapped poses to ~1e-7 (tests/test_matching.py).
- `deskew_points_reference`: the deskew kernel with the motion interpolated per point; `simimap.deskew`'s equals
  it bit for bit (tests/test_odometry.py).
- Whole-pipeline reference, chosen where the stages are built (benchmarks/bench_pipeline.py runs it beside the
  fast path): the simulation in the localizer's process with all six cameras (`testbed.sources.SimulatedSource(
  worker=False, cameras="all")`), a log's every camera decoded in the localizer's thread (`LogSource(cameras="all",
  read_ahead=0)`). Both give the same frames to the methods as the fast path.
"""

from __future__ import annotations

import numba
import numpy as np

from simimap.geo import GeoRaster
from simimap.matching import as_hwc, check_inputs, ncc_from_sums, warp_patch


def ncc_reference(
    raster: GeoRaster,
    bev: np.ndarray,
    observed: np.ndarray,
    poses: np.ndarray,
    bev_m_per_px: float,
    zero_mean: bool = False,
) -> np.ndarray:
    """Eq. 3 per pose, literally: warp one patch per pose and correlate over observed pixels.

    raster: map (H_m,W_m[,C]); bev: (H,W[,C]) vehicle-aligned; observed: (H,W) bool; poses (N,3).
    zero_mean: subtract each channel's mean over the observed pixels from G and S first (ZNCC, not the
    paper's eq. 3: an option, measured against it). Returns (N,) float64 NCC (0 where a denominator vanishes).
    """
    p = check_inputs(raster, bev, observed, poses)
    g = as_hwc(bev).astype(np.float64) * observed[..., None]
    m = observed[..., None]
    n_obs = int(observed.sum())
    out = np.zeros(len(p))
    for i, pose in enumerate(p):
        s = warp_patch(raster, pose, observed.shape, bev_m_per_px).astype(np.float64)
        gi = g
        if zero_mean and n_obs:
            s = (s - np.sum(s * m, axis=(0, 1)) / n_obs) * m
            gi = (g - np.sum(g, axis=(0, 1)) / n_obs) * m
        out[i] = ncc_from_sums(
            np.array([np.sum(gi * s)]), float(np.sum(gi * gi)), np.array([np.sum(s * s * m)])
        )[0]
    return out


@numba.njit(cache=True)
def deskew_points_reference(p, t, tk, phi_k, pos_k, R_end, p_end):
    """`simimap.deskew`'s kernel as it stood before issue 15: the knots interpolated and the sines and cosines
    taken anew for every point (the current kernel does so once per distinct stamp, with the same arithmetic)."""
    n = p.shape[0]
    k_last = tk.shape[0] - 1
    out = np.empty((n, 3))
    for i in range(n):
        ti = t[i]
        j = np.searchsorted(tk, ti, side="right") - 1
        if j < 0:
            j, a = 0, 0.0
        elif j >= k_last:
            j, a = k_last - 1, 1.0
        else:
            a = (ti - tk[j]) / (tk[j + 1] - tk[j])
        if k_last == 0:
            j, a = 0, 0.0
        jn = min(j + 1, k_last)
        wx = phi_k[j, 0] + a * (phi_k[jn, 0] - phi_k[j, 0])
        wy = phi_k[j, 1] + a * (phi_k[jn, 1] - phi_k[j, 1])
        wz = phi_k[j, 2] + a * (phi_k[jn, 2] - phi_k[j, 2])
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        th = np.sqrt(wx * wx + wy * wy + wz * wz)
        if th < 1e-8:
            sa, sb = 1.0, 0.5
        else:
            sa, sb = np.sin(th) / th, (1.0 - np.cos(th)) / (th * th)
        c1x, c1y, c1z = wy * z - wz * y, wz * x - wx * z, wx * y - wy * x
        c2x, c2y, c2z = wy * c1z - wz * c1y, wz * c1x - wx * c1z, wx * c1y - wy * c1x
        qx = x + sa * c1x + sb * c2x + pos_k[j, 0] + a * (pos_k[jn, 0] - pos_k[j, 0]) - p_end[0]
        qy = y + sa * c1y + sb * c2y + pos_k[j, 1] + a * (pos_k[jn, 1] - pos_k[j, 1]) - p_end[1]
        qz = z + sa * c1z + sb * c2z + pos_k[j, 2] + a * (pos_k[jn, 2] - pos_k[j, 2]) - p_end[2]
        out[i, 0] = R_end[0, 0] * qx + R_end[1, 0] * qy + R_end[2, 0] * qz
        out[i, 1] = R_end[0, 1] * qx + R_end[1, 1] * qy + R_end[2, 1] * qz
        out[i, 2] = R_end[0, 2] * qx + R_end[1, 2] * qy + R_end[2, 2] * qz
    return out
