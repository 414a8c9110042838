"""Motion over a scan interval and the one deskew of the project (used by the odometry and the BEV).

A rolling LiDAR stamps each point with its own time, and the point is in the base frame *at that time*.
`Motion` holds the base's trajectory over an interval as knots (times, rotation vectors, positions, relative to
a reference frame); `Motion.deskew` moves every point from the base frame at its own time to the base frame at
one target time (per-point linear interpolation of the knots, Rodrigues rotation). The odometry builds the knots
from the gyro (`simimap.imu.integrate_imu`); a constant-velocity model (`Motion.constant_velocity`) gives them
from two poses.
"""

from __future__ import annotations

import numba
import numpy as np

from simimap.lie import se3, so3_exp, so3_log


class Motion:
    """The base's motion over an interval, relative to a reference base frame (that of the first knot, for
    the IMU's knots).

    Knot times `t_knots_s` (K,), rotations `R_knots` (K,3,3) and positions `p_knots_m` (K,3) of the base at each
    knot in the reference frame. Between knots the rotation vector and the position are interpolated linearly,
    which is exact to second order for the small rotations of one LiDAR period; outside the knots they are
    held (clamped).
    """

    def __init__(
        self, t_knots_s: np.ndarray, R_knots: np.ndarray, p_knots_m: np.ndarray, phi_knots: np.ndarray | None = None
    ) -> None:
        self.t_knots_s = t_knots_s
        self.R_knots = R_knots
        self.p_knots_m = p_knots_m
        # rotation vectors (K,3) of the knots; given directly where they are known exactly (constant velocity)
        self.phi_knots = np.array([so3_log(R) for R in R_knots]) if phi_knots is None else phi_knots

    @staticmethod
    def constant_velocity(
        t_from_s: float, t_to_s: float, phi_rad: np.ndarray, t_m: np.ndarray, t_span_s: tuple[float, float]
    ) -> Motion:
        """Constant-velocity motion that takes the base at `t_from_s` to the base at `t_to_s` by the rotation
        vector `phi_rad` (3,) and the translation `t_m` (3,) (both in the base frame at `t_from_s`, the
        reference), extended linearly over `t_span_s` (t_lo, t_hi) (two knots at its ends: no clamping inside)."""
        dt = t_to_s - t_from_s
        t_knots = np.array([t_span_s[0], t_span_s[1]], dtype=np.float64)
        tau = (t_knots - t_from_s) / dt
        phi = tau[:, None] * np.asarray(phi_rad, dtype=np.float64)
        p = tau[:, None] * np.asarray(t_m, dtype=np.float64)
        return Motion(t_knots, so3_exp(phi), p, phi)

    def end_transform(self) -> np.ndarray:
        """(4,4) pose of the base at the last knot in the reference frame."""
        return se3(self.R_knots[-1], self.p_knots_m[-1])

    def rotvec_at(self, t_s: np.ndarray) -> np.ndarray:
        """(M,3) rotation vectors of the base at the times `t_s` (M,) (interpolated) in the reference frame."""
        return np.stack([np.interp(t_s, self.t_knots_s, self.phi_knots[:, i]) for i in range(3)], axis=1)

    def transform_at(self, t_s: float) -> np.ndarray:
        """(4,4) pose of the base at time `t_s` (interpolated) in the reference frame."""
        tk = self.t_knots_s
        phi = np.array([np.interp(t_s, tk, self.phi_knots[:, i]) for i in range(3)])
        pos = np.array([np.interp(t_s, tk, self.p_knots_m[:, i]) for i in range(3)])
        return se3(so3_exp(phi), pos)

    def deskew(self, points_base_m: np.ndarray, t_point_s: np.ndarray, t_to_s: float | None = None) -> np.ndarray:
        """(N,3) points, each in the base frame at its own time (N,), -> (N,3) in the base frame at `t_to_s`
        (None: the last knot)."""
        T_to = self.end_transform() if t_to_s is None else self.transform_at(t_to_s)
        return _deskew_points(
            np.ascontiguousarray(points_base_m, dtype=np.float64),
            np.ascontiguousarray(t_point_s, dtype=np.float64),
            self.t_knots_s,
            self.phi_knots,
            self.p_knots_m,
            T_to[:3, :3].copy(),
            T_to[:3, 3].copy(),
        )


@numba.njit(cache=True)
def _deskew_points(p, t, tk, phi_k, pos_k, R_end, p_end, reuse_stamp=True):
    """Kernel of `Motion.deskew`: per point, the rotation vector and position interpolated linearly between the
    knots (clamped at the ends, as np.interp), Rodrigues rotation into the reference frame, then
    R_end^T (q - p_end) into the target frame. One pass, no temporaries (the numpy version took 20 ms per
    83k-point scan). The interpolated motion is computed once per distinct time: a LiDAR column's points share
    their stamp, the BEV's camera points all have one (the same arithmetic on the same numbers: the same result,
    at a fraction of the sines and cosines). `reuse_stamp=False` computes it for every point: the reference
    (simimap.reference.deskew_points_reference)."""
    n = p.shape[0]
    k_last = tk.shape[0] - 1
    out = np.empty((n, 3))
    t_last = np.nan
    wx = wy = wz = sa = sb = px = py = pz = dx = dy = dz = 0.0
    for i in range(n):
        ti = t[i]
        if not reuse_stamp or ti != t_last:  # (NaN never equals: the first point always computes)
            t_last = ti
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
            th = np.sqrt(wx * wx + wy * wy + wz * wz)
            if th < 1e-8:
                sa, sb = 1.0, 0.5
            else:
                sa, sb = np.sin(th) / th, (1.0 - np.cos(th)) / (th * th)
            px, py, pz = pos_k[j, 0], pos_k[j, 1], pos_k[j, 2]  # kept apart: the sums below in the same order
            dx = a * (pos_k[jn, 0] - px)
            dy = a * (pos_k[jn, 1] - py)
            dz = a * (pos_k[jn, 2] - pz)
        x, y, z = p[i, 0], p[i, 1], p[i, 2]
        c1x, c1y, c1z = wy * z - wz * y, wz * x - wx * z, wx * y - wy * x
        c2x, c2y, c2z = wy * c1z - wz * c1y, wz * c1x - wx * c1z, wx * c1y - wy * c1x
        qx = x + sa * c1x + sb * c2x + px + dx - p_end[0]
        qy = y + sa * c1y + sb * c2y + py + dy - p_end[1]
        qz = z + sa * c1z + sb * c2z + pz + dz - p_end[2]
        out[i, 0] = R_end[0, 0] * qx + R_end[1, 0] * qy + R_end[2, 0] * qz
        out[i, 1] = R_end[0, 1] * qx + R_end[1, 1] * qy + R_end[2, 1] * qz
        out[i, 2] = R_end[0, 2] * qx + R_end[1, 2] * qy + R_end[2, 2] * qz
    return out
