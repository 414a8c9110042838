"""IMU helpers of the odometry: gyro propagation over a scan interval, tilt from the accelerometer.

Samples are in the IMU frame (`simimap.types.ImuSamples`); `R_base_imu` (3,3) rotates them into the base frame.
Non-finite samples are skipped everywhere (a sensor fault must not poison the estimate).
"""

from __future__ import annotations

import numpy as np

from simimap.deskew import Motion
from simimap.lie import so3_exp, so3_rotate
from simimap.types import ImuSamples

GRAVITY_M_S2 = 9.80665


def integrate_imu(
    t_start_s: float,
    t_end_s: float,
    imu: ImuSamples,
    R_base_imu: np.ndarray,
    gyro_bias_base_rad_s: np.ndarray,
    omega_fallback_base_rad_s: np.ndarray,
    v_base_m_s: np.ndarray,
) -> Motion:
    """Gyro-integrated rotation and constant-velocity translation from `t_start_s` to `t_end_s`, relative to
    the base at `t_start_s` (knots at the start, at every sample inside and at the end).

    The gyro is bias-corrected (`gyro_bias_base_rad_s` (3,)) and held per interval (zero-order hold: a sample's
    rate holds over the interval that ends at it); the body-frame velocity `v_base_m_s` (3,) is rotated by the
    mid-interval attitude. Without samples in the interval the last known rate `omega_fallback_base_rad_s` (3,)
    is held.
    """
    t_imu = np.asarray(imu.t_s, dtype=np.float64)
    gyro = np.asarray(imu.gyro_rad_s, dtype=np.float64)
    ok = np.isfinite(t_imu) & np.all(np.isfinite(gyro), axis=1)
    t_imu, gyro = t_imu[ok], gyro[ok]
    inside = (t_imu > t_start_s) & (t_imu < t_end_s)
    omega = (gyro @ R_base_imu.T) - gyro_bias_base_rad_s  # (M,3) base-frame rates
    knots = np.concatenate([[t_start_s], t_imu[inside], [t_end_s]])
    rates = np.empty((len(knots) - 1, 3))
    after = np.searchsorted(t_imu, knots[1:], side="left")  # first sample at or after each interval's end
    for k in range(len(knots) - 1):
        j = after[k]
        if j < len(t_imu) and t_imu[j] <= t_end_s + 0.5 * (knots[k + 1] - knots[k]) + 1e-9:
            rates[k] = omega[j]
        elif len(t_imu):
            rates[k] = omega[-1]
        else:
            rates[k] = omega_fallback_base_rad_s
    R = np.empty((len(knots), 3, 3))
    p = np.zeros((len(knots), 3))
    R[0] = np.eye(3)
    dts = np.diff(knots)
    steps = so3_exp(rates * dts[:, None])
    for k in range(len(dts)):
        R[k + 1] = R[k] @ steps[k]
        # translation: body velocity rotated by the mid-interval attitude (trapezoid on the rotation)
        R_mid = R[k] @ so3_exp(0.5 * rates[k] * dts[k])
        p[k + 1] = p[k] + R_mid @ v_base_m_s * dts[k]
    return Motion(knots, R, p)


def last_rate_base(imu: ImuSamples, R_base_imu: np.ndarray, gyro_bias_base_rad_s: np.ndarray) -> np.ndarray | None:
    """(3,) bias-corrected base-frame rate of the last finite gyro sample, rad/s; None without one."""
    if not len(imu):
        return None
    g = np.asarray(imu.gyro_rad_s, dtype=np.float64)
    g = g[np.all(np.isfinite(g), axis=1)]
    if not len(g):
        return None
    return R_base_imu @ g[-1] - gyro_bias_base_rad_s


def mean_accel_base(imu: ImuSamples, R_base_imu: np.ndarray) -> np.ndarray | None:
    """(3,) mean specific force of the finite samples in base axes, m/s^2; None without one."""
    if len(imu) == 0:
        return None
    a = np.asarray(imu.accel_m_s2, dtype=np.float64)
    a = a[np.all(np.isfinite(a), axis=1)]
    if len(a) == 0:
        return None
    return R_base_imu @ a.mean(axis=0)


def tilt_from_accel(f_base_m_s2: np.ndarray) -> np.ndarray:
    """(3,3) rotation R_odom_base with zero yaw whose z axis matches the measured specific force (at rest).

    `f_base_m_s2` (3,) specific force in the base frame (+g up at rest). Roll and pitch only (yaw undefined).
    """
    f = np.asarray(f_base_m_s2, dtype=np.float64)
    n = np.linalg.norm(f)
    if not np.isfinite(n) or n < 1e-6:
        return np.eye(3)
    fx, fy, fz = f / n
    roll = np.arctan2(fy, fz)
    pitch = np.arctan2(-fx, np.hypot(fy, fz))
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Ry @ Rx


class GravityFilter:
    """Roll/pitch from gravity: a low-pass filter of the accelerometer's gravity reaction in the registration
    frame, and the rotation R_odom_reg (3,3) that makes it +z (the odometry frame's z is up).

    The map is never rotated (ICP keeps registering in its own frame): only the output is. The filtered reaction
    `f_reg_m_s2` (3,) (gravity + the slow part of the accelerometer bias) is also what the translation
    prediction removes; `count` says how many frames it has averaged.
    """

    def __init__(self, period_s: float, time_constant_s: float) -> None:
        self.period_s = period_s
        self.time_constant_s = time_constant_s
        self.count = 0
        self.f_reg_m_s2 = np.zeros(3)

    def update(self, R_reg_base: np.ndarray, a_reg: np.ndarray, f_mean: np.ndarray | None) -> np.ndarray | None:
        """Add one frame; returns the new R_odom_reg (3,3), or None when the frame is skipped.

        `R_reg_base` (3,3) the current attitude, `a_reg` (3,) the vehicle's centripetal acceleration omega x v
        in the registration frame (it would otherwise tilt the estimate on every curve; the longitudinal
        acceleration, whose estimate from LiDAR velocities is too noisy, averages out over the time constant),
        `f_mean` (3,) the mean specific force of the frame (base axes).
        """
        if f_mean is None:
            return None
        if not np.all(np.isfinite(a_reg)) or np.linalg.norm(a_reg) > 4.0:
            return None  # an implausible acceleration (a bad velocity estimate): skip rather than tilt the output
        g = R_reg_base @ f_mean - a_reg
        n = np.linalg.norm(g)
        if not np.isfinite(n) or n < 0.85 * GRAVITY_M_S2 or n > 1.15 * GRAVITY_M_S2:
            return None
        self.count += 1
        k = max(min(1.0, self.period_s / self.time_constant_s), 1.0 / self.count)
        self.f_reg_m_s2 = (1.0 - k) * self.f_reg_m_s2 + k * g
        u = self.f_reg_m_s2 / np.linalg.norm(self.f_reg_m_s2)
        axis = np.cross(u, np.array([0.0, 0.0, 1.0]))  # rotates u onto +z
        s_ang = np.linalg.norm(axis)
        ang = np.arctan2(s_ang, u[2])
        return so3_exp(axis / s_ang * ang) if s_ang > 1e-12 else np.eye(3)


def shocked_samples(imu: ImuSamples, R_base_imu: np.ndarray, gyro_bias_base_rad_s: np.ndarray,
                    omega_ref_base_rad_s: np.ndarray, max_jump_rad_s: float) -> np.ndarray | None:
    """(M,) bool of the samples whose bias-corrected base-frame rate departs from `omega_ref_base_rad_s` (3,) by
    more than `max_jump_rad_s` (a shock, not motion: OdometryConfig.max_gyro_jump_rad_s), or None when none does.
    Non-finite samples are not flagged (the integration skips them)."""
    g = np.asarray(imu.gyro_rad_s, dtype=np.float64)
    if not len(g):
        return None
    jump = np.linalg.norm(g @ R_base_imu.T - gyro_bias_base_rad_s - omega_ref_base_rad_s, axis=1)
    shocked = jump > max_jump_rad_s  # NaN compares False
    return shocked if shocked.any() else None


def accel_translation(motion: Motion, imu: ImuSamples, R_base_imu: np.ndarray, T_prev: np.ndarray,
                      v_prev_m_s: np.ndarray, t_prev_s: float, t_end_s: float,
                      gravity_reg_m_s2: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Translation prediction over a frame (the odometry's `accel_prediction`): position (3,) and velocity (3,) of
    the base at `t_end_s` in the registration frame, from the previous pose `T_prev` (4,4) and velocity (3,) at
    `t_prev_s` and the accelerometer with the filtered gravity reaction `gravity_reg_m_s2` (3,) removed (a = R f -
    f_rest; f_rest also absorbs the slow part of the accelerometer bias). Gravity unknown (None) or no samples:
    constant velocity."""
    p = T_prev[:3, 3].copy()
    v = np.array(v_prev_m_s, dtype=np.float64)
    t_last = t_prev_s
    if gravity_reg_m_s2 is not None and len(imu):
        t = np.asarray(imu.t_s, dtype=np.float64)
        f = np.asarray(imu.accel_m_s2, dtype=np.float64)
        ok = np.isfinite(t) & np.all(np.isfinite(f), axis=1) & (t > t_prev_s) & (t <= t_end_s + 1e-9)
        t, f = t[ok], f[ok]
        if len(t):
            R_reg_start = T_prev[:3, :3] @ motion.transform_at(t_prev_s)[:3, :3].T
            a_reg = (so3_rotate(motion.rotvec_at(t), f @ R_base_imu.T) @ R_reg_start.T) - gravity_reg_m_s2
            for k in range(len(t)):  # each sample's acceleration held over the interval that ends at it
                h = t[k] - t_last
                p += v * h + 0.5 * a_reg[k] * h * h
                v += a_reg[k] * h
                t_last = t[k]
    p += v * (t_end_s - t_last)
    return p, v
