"""The reference paths: the slow, literal implementations that the fast ones are measured and tested against
(issue 15: keep them in one named module that the tests and the benchmark use).

- `ncc_reference`: eq. 3 per pose, one warp per particle (`NccConfig.method = "reference"` runs it in the
  localizer); `simimap.matching.ncc_fast` equals it at the snapped poses to ~1e-7 (tests/test_matching.py).
- `deskew_points_reference`: the deskew kernel with the motion interpolated per point (its stamp reuse off);
  `simimap.deskew`'s fast path equals it bit for bit (tests/test_odometry.py).
- Whole-pipeline reference, chosen where the stages are built (benchmarks/bench_pipeline.py runs it beside the
  fast path): the simulation in the localizer's process with all six cameras (`testbed.sources.SimulatedSource(
  worker=False, cameras="all")`), a log's every camera decoded in the localizer's thread (`LogSource(cameras="all",
  read_ahead=0)`). Both give the same frames to the methods as the fast path.
"""

from __future__ import annotations

import numpy as np

from simimap.deskew import _deskew_points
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


def deskew_points_reference(p, t, tk, phi_k, pos_k, R_end, p_end):
    """`simimap.deskew`'s kernel with the interpolated motion and its sines and cosines computed anew for every
    point, as it stood before issue 15 (the fast path computes them once per distinct stamp)."""
    return _deskew_points(p, t, tk, phi_k, pos_k, R_end, p_end, False)
