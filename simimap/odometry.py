"""LiDAR-inertial odometry (LIO): kiss-icp registration fused with the IMU (paper §III-A's motion model).

The paper uses FAST-LIO; this module builds a loosely coupled LIO on kiss-icp's stages (voxel hash map, adaptive
threshold, robust point-to-point ICP) and the IMU. One frame (`_update_lio`) is shaped like kiss-icp's
`register_frame`, a named step each:

1. Predict: the gyro (bias-corrected) is integrated over the scan period (`simimap.imu.integrate_imu`);
   translation follows a constant-velocity model in the body frame (velocity from the previous LIO increments),
   or the accelerometer with `accel_prediction`.
2. Deskew: every point is moved from the base frame *at its own timestamp* to the base frame at the scan's end
   stamp, with the IMU-integrated rotation and the constant-velocity translation (`simimap.deskew`).
3. Register: kiss-icp's ICP against its local map, initial guess = last pose ⊕ IMU prediction (the gyro's yaw
   rate is the prior that keeps ICP out of wrong minima).
4. Gate: a result that departs from the prediction more than a frame's physics allows is rejected (degraded
   frame, the prediction is used).
5. Fuse: the rotation is a complementary blend of the gyro prediction (high frequency) and ICP (low frequency);
   the gyro bias is estimated from their disagreement. Geometry check: the point-to-plane information of the
   scan (`simimap.normals`) tells which translation directions the scan constrains; along weakly constrained
   ones (long straights in open terrain, where the ground gives no along-track information) the translation
   falls back towards the prediction, with a matching covariance. Roll and pitch are pulled towards gravity
   from the accelerometer (corrected with the LIO's own acceleration estimate): the odometry frame's z is up.
6. Map: the scan (re-deskewed with the velocity ICP measured, when that moves its points) extends the local map
   at the final pose.

Output per LiDAR frame (`OdometryOutput`): 3D pose `T_odom_base`, planar increment `delta` (in the previous base
frame) with covariance, and health. A bad frame (no scan, too few finite points, a gap in time, ICP rejected)
never raises: it is DEGRADED and the pose is predicted with the IMU and the last velocity. A frame whose scan
sees under `min_azimuth_coverage` of its azimuth, or that has no IMU samples, is registered as usual but DEGRADED
(with the inflated covariance): the fit cannot show what the missing data would have constrained. So is a frame
with IMU samples set aside as a shock (`simimap.imu.shocked_samples`): those are never integrated. `mode="kiss"`
runs kiss-icp alone (its own constant-velocity deskew, no IMU), for the benchmark. The only module importing kiss_icp.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
from kiss_icp.config import load_config
from kiss_icp.kiss_icp import KissICP
from kiss_icp.mapping import get_voxel_hash_map
from kiss_icp.registration import get_registration
from kiss_icp.threshold import get_threshold_estimator
from kiss_icp.voxelization import voxel_down_sample

from simimap.deskew import Motion
from simimap.imu import (
    GravityFilter,
    accel_translation,
    integrate_imu,
    last_rate_base,
    mean_accel_base,
    shocked_samples,
    tilt_from_accel,
)
from simimap.lie import orthonormalize, se3, se3_inverse, so3_exp, so3_log
from simimap.normals import horizontal_information
from simimap.odometry_config import OdometryConfig
from simimap.scan import azimuth_coverage, checked_scan, in_range_to_base
from simimap.types import Frame, Health, OdometryOutput, Pose2, SensorRig, pose2_from_matrix

log = logging.getLogger(__name__)


@dataclass
class _Prediction:
    """The predict step's result for one frame (registration frame, the previous pose composed with the IMU)."""

    motion: Motion  # gyro + velocity motion over [t_start_s, t], relative to the base at t_start_s
    t_start_s: float  # start of the motion: the previous frame's stamp or the scan's first point, if earlier
    T_reg_base: np.ndarray  # (4,4) predicted pose at the frame's stamp
    v_reg_m_s: np.ndarray  # (3,) predicted velocity


class LidarInertialOdometry:
    """LiDAR-inertial odometry on kiss-icp + IMU. Call `update(frame)` once per LiDAR frame, in time order.

    Frames: the odometry frame's origin and heading are the first frame's base pose; its z axis is up (gravity
    from the accelerometer at the first frame, then held by the tilt filter). Outputs `OdometryOutput`.
    """

    def __init__(self, rig: SensorRig, cfg: OdometryConfig | None = None) -> None:
        self.rig = rig
        self.cfg = cfg or OdometryConfig()
        lidar = rig.lidar
        max_range = self.cfg.max_range_m if self.cfg.max_range_m is not None else lidar.max_range_m
        min_range = self.cfg.min_range_m if self.cfg.min_range_m is not None else max(lidar.min_range_m, 2.0)
        kcfg = load_config(None)
        kcfg.data.max_range = float(max_range)
        kcfg.data.min_range = float(min_range)
        kcfg.data.deskew = self.cfg.deskew
        kcfg.mapping.voxel_size = float(self.cfg.voxel_size_m or max_range / 100.0)
        kcfg.mapping.max_points_per_voxel = self.cfg.max_points_per_voxel
        # One registration thread: with more, kiss-icp's TBB parallel reduction sums the ICP normal equations
        # in an order that changes from run to run, so the same seed gave other poses (1e-15 m, amplified by the
        # particle filter to 1e-3 m in SimiMapPose's ATE on smoke). Same seed, same numbers.
        kcfg.registration.max_num_threads = 1
        kcfg.registration.max_num_iterations = self.cfg.max_iterations
        if self.cfg.mode == "lio":
            kcfg.adaptive_threshold.initial_threshold = self.cfg.initial_threshold_m
        self._kcfg = kcfg
        self._min_range, self._max_range = float(min_range), float(max_range)
        self._T_base_lidar = np.asarray(lidar.T_base_lidar, dtype=np.float64)
        self._R_base_imu = np.asarray(rig.T_base_imu, dtype=np.float64)[:3, :3]
        self._period_s = 1.0 / lidar.rate_hz
        if self.cfg.mode == "lio":
            self._registration = get_registration(kcfg)
        self.reset()  # the map and the threshold (or kiss-icp itself)

    # -- state -----------------------------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget everything (a fresh odometry frame at the next update)."""
        # Poses are tracked in the registration frame (the first base frame, where the kiss-icp map lives);
        # the output is A @ T with A = T_odom_reg, the roll/pitch rotation that makes z up (gravity filter).
        self._T = np.eye(4)  # T_reg_base at the last frame
        self._A = np.eye(4)  # T_odom_reg (rotation only)
        self._gravity = GravityFilter(self._period_s, self.cfg.tilt_time_constant_s)
        self._t_last: float | None = None
        self._v_base = np.zeros(3)  # body-frame velocity, m/s
        self._v_reg = np.zeros(3)  # velocity in the registration frame, m/s
        self._v_valid = False  # _v_reg measured (not the initial zero)
        self._omega_base = np.zeros(3)
        self._omega_odom_base = np.zeros(3)  # the last pose increment's rate (base frame, rad/s)
        self._gyro_bias = np.zeros(3)
        self._frames = 0
        self.last_deskewed_base_m: np.ndarray | None = None  # (N,3) last scan in the base frame at its stamp
        if self.cfg.mode == "kiss":
            self._kiss = KissICP(self._kcfg)
        else:
            self._local_map = get_voxel_hash_map(self._kcfg)
            self._threshold = get_threshold_estimator(self._kcfg)

    @property
    def gyro_bias_base_rad_s(self) -> np.ndarray:
        """(3,) current gyro bias estimate in the base frame."""
        return self._gyro_bias.copy()

    # -- input checks ----------------------------------------------------------------------------------------

    def _usable_points(self, frame: Frame) -> tuple[np.ndarray, np.ndarray] | None:
        """Finite, in-range scan points (N,3) in the base frame (each at its own time) and their times (N,)."""
        checked = checked_scan(frame)
        if checked is None:
            return None
        p_base, t, _ = in_range_to_base(*checked, self._T_base_lidar, self._min_range, self._max_range)
        if len(t) < self.cfg.min_points:
            return None
        if float(np.ptp(t)) <= 0.0:
            # all stamps equal (a global-shutter or badly stamped scan): nothing to deskew, and kiss-icp would
            # abort on it; give every point the frame stamp
            t = np.full(len(t), float(frame.t_s))
        return p_base, t

    # -- main ------------------------------------------------------------------------------------------------

    def update(self, frame: Frame) -> OdometryOutput:
        """Process one frame; never raises on bad sensor data (the output is DEGRADED instead)."""
        if self.cfg.mode == "kiss":
            return self._update_kiss(frame)
        return self._update_lio(frame)

    def _output(
        self, t_s: float, T_prev: np.ndarray, health: Health, info_xy: np.ndarray | None
    ) -> OdometryOutput:
        """Assemble the output; `T_prev` (4,4) is the previous frame's pose in the registration frame."""
        delta = pose2_from_matrix(self._A @ T_prev).between(pose2_from_matrix(self._A @ self._T))
        dist = float(np.hypot(delta.x_m, delta.y_m))
        c = self.cfg
        sxy = c.sigma_xy_m + c.sigma_xy_per_m * dist
        syaw = c.sigma_yaw_rad + c.sigma_yaw_per_m * dist
        cov = np.diag([sxy**2, sxy**2, syaw**2])
        if info_xy is not None:
            # weak geometric information along a direction inflates the variance along it (up to 10x std)
            w, V = np.linalg.eigh(info_xy)
            scale = np.clip(c.degeneracy_information / np.maximum(w, 1e-6), 1.0, 100.0)
            cov[:2, :2] = V @ np.diag(sxy**2 * scale) @ V.T
        if health is not Health.OK:
            cov = cov * c.degraded_sigma_factor**2
        return OdometryOutput(
            t_s=float(t_s), T_odom_base=self._A @ self._T, delta=delta, delta_cov=cov, health=health
        )

    def _update_lio(self, frame: Frame) -> OdometryOutput:
        """One frame, shaped like kiss-icp's `register_frame`: predict, deskew, register, gate, fuse, map."""
        t = float(frame.t_s)
        scan = self._usable_points(frame)
        shocked = None  # from the third frame on, a pose increment gives the reference rate
        if self._frames >= 2:
            shocked = shocked_samples(frame.imu, self._R_base_imu, self._gyro_bias, self._omega_odom_base,
                                      self.cfg.max_gyro_jump_rad_s)
        if shocked is not None:
            log.warning("frame %d: %d IMU samples depart over %.1f rad/s from the odometry's rate (a shock): set "
                        "aside", frame.index, int(shocked.sum()), self.cfg.max_gyro_jump_rad_s)
            frame = dataclasses.replace(frame, imu=frame.imu.subset(~shocked))
            self._omega_base = self._omega_odom_base.copy()  # integrate_imu holds it where no sample is left
        f_mean = mean_accel_base(frame.imu, self._R_base_imu)
        if self._t_last is None:
            return self._first_frame(frame, scan, f_mean)
        health = self._interval_health(frame)
        if health is None:
            return OdometryOutput(t, self._A @ self._T, Pose2(0.0, 0.0, 0.0), np.eye(3) * 1e-6, Health.DEGRADED)
        dt = t - self._t_last
        T_prev = self._T.copy()
        pred = self._predict(frame, scan, t)
        T_new, info_xy, icp_ok = pred.T_reg_base, None, False
        if len(frame.imu) == 0 or shocked is not None:
            log.info("frame %d: IMU samples missing or set aside: the rotation is held at the known rate where "
                     "no sample is left", frame.index)
            health = Health.DEGRADED
        if scan is None:
            log.info("frame %d: no usable scan: predicting with the IMU", frame.index)
            health = Health.DEGRADED
        else:
            down = self._deskew(scan, pred.motion)
            coverage = azimuth_coverage(down, self.cfg.azimuth_bins, self.cfg.azimuth_min_points)
            if coverage < self.cfg.min_azimuth_coverage:
                log.info("frame %d: the scan sees %.0f %% of its azimuth", frame.index, 100 * coverage)
                health = Health.DEGRADED
            T_icp, source = self._register(down, pred.T_reg_base)
            if self._gate(pred.T_reg_base, T_icp, dt, frame.index):
                T_new, info_xy = self._fuse(pred.T_reg_base, T_icp, dt, source, down)
                self._update_velocity(T_prev, pred, T_new, dt, f_mean)
                icp_ok = True
                down = self._redeskew(frame, scan, pred, T_new, down)
            else:
                health = Health.DEGRADED
            self._map(down, T_new, replace_first=icp_ok and self._frames == 1)
        self._advance(T_new, pred, icp_ok, t)
        return self._output(t, T_prev, health, info_xy)

    def _interval_health(self, frame: Frame) -> Health | None:
        """The time since the previous frame: None if the frame is not after it (to be ignored), DEGRADED
        after a gap (predicted), else OK."""
        dt = float(frame.t_s) - self._t_last
        if not np.isfinite(dt) or dt <= 0.0:
            log.warning("frame %d: time %.3f s not after the previous frame (%.3f s); ignored", frame.index,
                        frame.t_s, self._t_last)
            return None
        if dt > self.cfg.max_gap_factor * self._period_s:
            log.warning("frame %d: %.3f s since the previous frame (a gap): predicting", frame.index, dt)
            return Health.DEGRADED
        return Health.OK

    def _first_frame(
        self, frame: Frame, scan: tuple[np.ndarray, np.ndarray] | None, f_mean: np.ndarray | None
    ) -> OdometryOutput:
        """Start the odometry frame: gravity-aligned, heading = the first base's; the scan starts the map."""
        t = float(frame.t_s)
        if f_mean is not None:
            # provisional (the vehicle may be accelerating): refined by the gravity filter from frame 2 on
            self._A[:3, :3] = tilt_from_accel(f_mean)
        self._t_last = t
        self._frames = 1
        if scan is None:
            return self._output(t, self._T, Health.DEGRADED, None)
        # deskew with the gyro only (velocity unknown yet)
        motion = integrate_imu(float(scan[1].min()), t, frame.imu, self._R_base_imu, self._gyro_bias,
                               self._omega_base, self._v_base)
        self._local_map.update(self._deskew(scan, motion), self._T)
        return self._output(t, self._T, Health.OK, None)

    # -- the steps of a frame --------------------------------------------------------------------------------

    def _predict(self, frame: Frame, scan: tuple[np.ndarray, np.ndarray] | None, t: float) -> _Prediction:
        """Predict: the gyro over [min(previous stamp, first point), t]; translation by constant velocity (or
        the accelerometer filter). Also holds the frame's last gyro rate for a frame without samples."""
        t_start = self._t_last
        if scan is not None:
            t_start = min(t_start, float(scan[1].min()))
        motion = integrate_imu(t_start, t, frame.imu, self._R_base_imu, self._gyro_bias, self._omega_base,
                               self._v_base)
        # prediction of the base at t in the previous base frame (the propagation starts at t_start <= t_last)
        T_prev = self._T
        T_pred = T_prev @ (se3_inverse(motion.transform_at(self._t_last)) @ motion.end_transform())
        if self.cfg.accel_prediction:
            gravity = self._gravity.f_reg_m_s2 if self._gravity.count >= 3 else None  # known after 3 frames
            T_pred[:3, 3], v_pred = accel_translation(motion, frame.imu, self._R_base_imu, T_prev, self._v_reg,
                                                      self._t_last, t, gravity)
        else:
            v_pred = T_prev[:3, :3] @ self._v_base
        omega = last_rate_base(frame.imu, self._R_base_imu, self._gyro_bias)
        if omega is not None:
            self._omega_base = omega
        return _Prediction(motion, t_start, T_pred, v_pred)

    def _deskew(self, scan: tuple[np.ndarray, np.ndarray], motion: Motion) -> np.ndarray:
        """Deskew: the scan's points into the base frame at the frame's stamp (unless `deskew` is off), kept as
        `last_deskewed_base_m`; returns them voxelized for the map (kiss-icp's frame_downsample) (M,3)."""
        p_base, t_pt = scan
        pts = motion.deskew(p_base, t_pt) if self.cfg.deskew else p_base
        self.last_deskewed_base_m = pts
        return voxel_down_sample(pts, self._kcfg.mapping.voxel_size * 0.5)

    def _register(self, down: np.ndarray, T_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Register: kiss-icp's ICP of the source points (a coarser voxelization of `down` (M,3)) against the
        local map from the prediction `T_pred` (4,4). Returns the ICP pose (4,4) and the source points (S,3)."""
        source = voxel_down_sample(down, self._kcfg.mapping.voxel_size * self.cfg.source_voxel_factor)
        sigma = self._threshold.get_threshold()
        T_icp = self._registration.align_points_to_map(
            points=source,
            voxel_map=self._local_map,
            initial_guess=T_pred,
            max_correspondance_distance=3.0 * sigma,
            kernel=sigma,
        )
        return T_icp, source

    def _gate(self, T_pred: np.ndarray, T_icp: np.ndarray, dt: float, index: int) -> bool:
        """Gate: accept the ICP pose (4,4) if it is finite and departs from the prediction (4,4) by less than
        a frame's physics allows (scaled with the frame's length); an accepted one updates kiss-icp's adaptive
        threshold with the deviation."""
        c = self.cfg
        dev = se3_inverse(T_pred) @ T_icp
        dev_m = float(np.linalg.norm(dev[:3, 3]))
        dev_deg = float(np.degrees(np.linalg.norm(so3_log(dev[:3, :3]))))
        gate = dt / self._period_s
        if not np.all(np.isfinite(T_icp)) or dev_m > c.max_deviation_m * gate or dev_deg > c.max_deviation_deg * gate:
            log.warning("frame %d: ICP departs %.2f m / %.2f deg from the IMU prediction: rejected", index, dev_m,
                        dev_deg)
            return False
        self._threshold.update_model_deviation(dev)
        return True

    def _fuse(
        self, T_pred: np.ndarray, T_icp: np.ndarray, dt: float, source: np.ndarray, down: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Fuse: blend the ICP pose with the IMU prediction and update the gyro bias. Returns the pose (4,4) and
        the scan's horizontal information (2,2) (None: not computed, too few planar normals).

        Rotation: complementary filter, R = R_pred exp(w log(R_pred^T R_icp)) (gyro at high frequency, ICP at low
        frequency). Translation: along a horizontal direction the scan constrains weakly (point-to-plane
        information of `source` (N,3) with normals from `down` (M,3), base frame) the ICP correction is scaled
        down towards the constant-velocity prediction.
        """
        c = self.cfg
        dev = se3_inverse(T_pred) @ T_icp
        dphi = so3_log(dev[:3, :3])  # rotation ICP adds to the gyro prediction, in the predicted base frame
        # gyro bias: a persistent disagreement means the gyro reads too much (bias increment = -dphi/dt)
        k = min(1.0, dt / c.gyro_bias_time_constant_s)
        self._gyro_bias = self._gyro_bias - k * dphi / dt
        R_new = T_pred[:3, :3] @ so3_exp(c.icp_rotation_weight * dphi)

        t_new = T_icp[:3, 3].copy()
        info_xy = None
        if c.degeneracy_information > 0.0:
            info_xy = horizontal_information(source, down, T_icp[:3, :3], c.normal_samples)
            if info_xy is not None:
                w, V = np.linalg.eigh(info_xy)
                corr = T_icp[:3, 3] - T_pred[:3, 3]
                for i in range(2):
                    # trust of ICP along eigen-direction i: ~1 when well constrained, -> 0 when degenerate
                    trust = w[i] / (w[i] + c.degeneracy_information)
                    v = np.array([V[0, i], V[1, i], 0.0])
                    t_new -= (1.0 - trust) * (corr @ v) * v
        return se3(R_new, t_new), info_xy

    def _update_velocity(
        self, T_prev: np.ndarray, pred: _Prediction, T_new: np.ndarray, dt: float, f_mean: np.ndarray | None
    ) -> None:
        """After a fused frame: the velocity from the LiDAR increment (or the alpha-beta filter, which also
        corrects the position in `T_new` (4,4) in place), then the gravity filter with the centripetal term."""
        c = self.cfg
        T_pred = pred.T_reg_base
        e = T_new[:3, 3] - T_pred[:3, 3]  # innovation (after the geometry check)
        if c.accel_prediction:
            T_new[:3, 3] = T_pred[:3, 3] + c.icp_position_gain * e
            self._v_reg = pred.v_reg_m_s + c.icp_velocity_gain * e / dt
        else:
            self._v_reg = (T_new[:3, 3] - T_prev[:3, 3]) / dt
        if self._v_valid:  # the centripetal term needs a velocity from the LiDAR
            omega = so3_log(T_prev[:3, :3].T @ T_new[:3, :3]) / dt  # base frame, rad/s
            a_reg = T_new[:3, :3] @ np.cross(omega, T_new[:3, :3].T @ self._v_reg)
            R_odom_reg = self._gravity.update(T_new[:3, :3], a_reg, f_mean)
            if R_odom_reg is not None:
                self._A[:3, :3] = R_odom_reg
        self._v_valid = True

    def _redeskew(
        self,
        frame: Frame,
        scan: tuple[np.ndarray, np.ndarray],
        pred: _Prediction,
        T_new: np.ndarray,
        down: np.ndarray,
    ) -> np.ndarray:
        """Re-deskew the scan with the velocity ICP just measured before it enters the map (one iteration of the
        deskew/register loop) if that moves its points by more than the tolerance (the motion changed), and
        always on the second frame (the first entered the map deskewed without a velocity). Returns the
        voxelized points (M,3) for the map."""
        c = self.cfg
        v_new = T_new[:3, :3].T @ self._v_reg
        skew_change_m = float(np.linalg.norm(v_new - self._v_base)) * (float(frame.t_s) - pred.t_start_s)
        if not (c.deskew and (skew_change_m > c.redeskew_tolerance_m or self._frames == 1)):
            return down
        motion = integrate_imu(pred.t_start_s, float(frame.t_s), frame.imu, self._R_base_imu, self._gyro_bias,
                               self._omega_base, v_new)
        return self._deskew(scan, motion)

    def _map(self, down: np.ndarray, T_new: np.ndarray, replace_first: bool) -> None:
        """Map: extend the local map with the scan at the final pose (also for a degraded frame with a usable
        scan: the prediction is good over a frame, and a map that is not extended is lost after a few metres).
        `replace_first`: the first scan entered the map deskewed without a velocity (unknown then): drop it."""
        if replace_first:
            self._local_map.clear()
        self._local_map.update(down, T_new)

    def _advance(self, T_new: np.ndarray, pred: _Prediction, icp_ok: bool, t: float) -> None:
        """Keep the frame's pose (re-orthonormalized against round-off) and velocity for the next frame."""
        T_new[:3, :3] = orthonormalize(T_new[:3, :3])
        self._omega_odom_base = so3_log(self._T[:3, :3].T @ T_new[:3, :3]) / (t - self._t_last)  # base, rad/s
        self._T = T_new
        if icp_ok:
            self._v_base = T_new[:3, :3].T @ self._v_reg
        elif self.cfg.accel_prediction:
            self._v_reg = pred.v_reg_m_s
            self._v_base = T_new[:3, :3].T @ pred.v_reg_m_s
        self._t_last = t
        self._frames += 1

    def _update_kiss(self, frame: Frame) -> OdometryOutput:
        """kiss-icp alone: its own constant-velocity deskew, no IMU (the benchmark's baseline)."""
        t = float(frame.t_s)
        usable = self._usable_points(frame)
        T_prev = self._T.copy()
        health = Health.OK if self._t_last is None else self._interval_health(frame)
        if health is None:
            return OdometryOutput(t, self._T.copy(), Pose2(0.0, 0.0, 0.0), np.eye(3) * 1e-6, Health.DEGRADED)
        if usable is None:
            # constant-velocity prediction (kiss-icp's own model)
            self._kiss.last_pose = self._kiss.last_pose @ self._kiss.last_delta
            health = Health.DEGRADED
        else:
            p_base, t_pt = usable
            span = float(np.ptp(t_pt))
            # kiss-icp normalizes timestamps to [0,1] over the scan and aborts if they are all equal: an empty
            # array switches its deskew off instead.
            ts = (t_pt - t_pt.min()) / span if span > 0 else np.zeros(0)
            self._kiss.register_frame(p_base, ts)
        self._T = self._kiss.last_pose.copy()
        self._t_last = t
        self._frames += 1
        return self._output(t, T_prev, health, None)
