"""LiDAR-inertial odometry on synthetic scans of a known scene with a known motion (no simulator needed).

The scene: smooth bumpy ground z = h(x, y) plus vertical tree trunks. A rolling 32x512 LiDAR sweeps it while
the vehicle drives a known curve with roll/pitch vibration; every column is cast from the pose at its own time
(the scan is motion-distorted like a real one). The IMU measures the true body rates and specific force.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest

from simimap.imu import GRAVITY_M_S2, integrate_imu, tilt_from_accel
from simimap.lie import so3_log
from simimap.odometry import LidarInertialOdometry, OdometryConfig
from simimap.scan import azimuth_coverage, checked_scan
from simimap.types import (
    Frame,
    Health,
    ImuSamples,
    LidarModel,
    LidarScan,
    SensorRig,
    TruthState,
    pose2_from_matrix,
)

LIDAR_HEIGHT_M = 1.9
RATE_HZ = 10.0
BEAMS, COLS = 32, 512
IMU_HZ = 200.0


def ground_h(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 0.6 * np.sin(x / 7.0) * np.cos(y / 9.0) + 0.25 * np.sin(x / 3.1 + y / 4.3) + 0.02 * x


class SyntheticWorld:
    """Ground heights + tree trunks (x, y, radius), 8 m tall."""

    def __init__(self, rng: np.random.Generator, n_trees: int = 600, extent_m: float = 90.0) -> None:
        self.trees = np.column_stack(
            [
                rng.uniform(-extent_m, extent_m, n_trees),
                rng.uniform(-extent_m, extent_m, n_trees),
                rng.uniform(0.2, 0.5, n_trees),
            ]
        )

    def cast(self, o: np.ndarray, d: np.ndarray, n_beams: int, max_range_m: float = 80.0) -> np.ndarray:
        """Ranges (N,) of rays o (N,3) + s d (N,3) (unit d, beam-major order, N = n_beams x columns); inf
        for a
        miss."""
        n = len(o)
        hit = np.full(n, np.inf)
        # ground: march at 0.5 m (rays pointing down or slightly up only), refine by linear interpolation
        act = np.flatnonzero(d[:, 2] < 0.15)
        oa, da = o[act], d[act]
        s_prev = np.zeros(len(act))
        f_prev = oa[:, 2] - ground_h(oa[:, 0], oa[:, 1])
        ha = np.full(len(act), np.inf)
        step = 0.5
        for s in np.arange(step, max_range_m, step):
            p = oa + s * da
            f = p[:, 2] - ground_h(p[:, 0], p[:, 1])
            cross = np.isinf(ha) & (f_prev > 0) & (f <= 0)
            ha[cross] = s_prev[cross] + step * f_prev[cross] / (f_prev[cross] - f[cross])
            f_prev, s_prev = f, np.full(len(act), s)
        hit[act] = ha
        # trunks: 2D ray-circle intersection, between the ground and 8 m above it. Rays come in columns of
        # nearly equal azimuth: prune the trees per column with a 1 m margin, then test only the candidates.
        cols = o.reshape(n_beams, -1, 3).shape[1]
        o3, d3, hit3 = o.reshape(n_beams, cols, 3), d.reshape(n_beams, cols, 3), hit.reshape(n_beams, cols)
        txy, tr = self.trees[:, :2], self.trees[:, 2]
        tz = ground_h(txy[:, 0], txy[:, 1])
        for c in range(cols):
            oc = o3[0, c, :2]
            dc = d3[n_beams // 2, c, :2]
            dc = dc / np.linalg.norm(dc)
            rel = txy - oc
            along = rel @ dc
            perp = np.abs(rel[:, 0] * dc[1] - rel[:, 1] * dc[0])
            cand = np.flatnonzero((along > 0) & (along < max_range_m) & (perp < tr + 1.0))
            for j in cand:
                dxy = d3[:, c, :2]
                ocj = o3[:, c, :2] - txy[j]
                a = np.sum(dxy**2, axis=1)
                b = 2 * np.sum(ocj * dxy, axis=1)
                cc = np.sum(ocj**2, axis=1) - tr[j] ** 2
                disc = b * b - 4 * a * cc
                ok = disc > 0
                sj = np.where(ok, (-b - np.sqrt(np.where(ok, disc, 0.0))) / (2 * a), np.inf)
                z = o3[:, c, 2] + sj * d3[:, c, 2]
                good = ok & (sj > 0) & (z < tz[j] + 8.0) & (sj < hit3[:, c])
                hit3[good, c] = sj[good]
        hit = hit3.reshape(-1)
        hit[hit > max_range_m] = np.inf
        return hit


def true_pose(t: np.ndarray, yaw_rate: float = 0.15, speed: float = 5.0, vib_deg: float = 1.5) -> np.ndarray:
    """(len(t),4,4) T_map_base along a circle arc with roll/pitch vibration; z follows the ground."""
    t = np.atleast_1d(t)
    yaw = yaw_rate * t
    if abs(yaw_rate) > 1e-9:
        x = speed / yaw_rate * np.sin(yaw)
        y = speed / yaw_rate * (1 - np.cos(yaw))
    else:
        x, y = speed * t, np.zeros_like(t)
    z = ground_h(x, y)
    roll = np.radians(vib_deg) * np.sin(2 * np.pi * 1.3 * t)
    pitch = np.radians(vib_deg) * np.sin(2 * np.pi * 0.9 * t + 1.0)
    T = np.tile(np.eye(4), (len(t), 1, 1))
    for i in range(len(t)):
        cy, sy = np.cos(yaw[i]), np.sin(yaw[i])
        cp, sp = np.cos(pitch[i]), np.sin(pitch[i])
        cr, sr = np.cos(roll[i]), np.sin(roll[i])
        Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        T[i, :3, :3] = Rz @ Ry @ Rx
        T[i, :3, 3] = [x[i], y[i], z[i]]
    return T


def make_rig() -> SensorRig:
    T_bl = np.eye(4)
    T_bl[2, 3] = LIDAR_HEIGHT_M
    lidar = LidarModel(
        T_base_lidar=T_bl, beams=BEAMS, azimuth_steps=COLS, rate_hz=RATE_HZ, max_range_m=80.0, min_range_m=1.0
    )
    return SensorRig(lidar=lidar, cameras=(), T_base_imu=np.eye(4), imu_rate_hz=IMU_HZ)


class SyntheticDrive:
    """Frames of a known motion through a SyntheticWorld (distorted scans, exact IMU)."""

    def __init__(self, seed: int = 0, **motion) -> None:
        self.rng = np.random.default_rng(seed)
        self.world = SyntheticWorld(self.rng)
        self.motion = motion
        self.rig = make_rig()
        el = np.radians(np.linspace(-22.5, 22.5, BEAMS))
        az = np.linspace(0, 2 * np.pi, COLS, endpoint=False)
        # the scan turns counter-clockwise starting backwards (az = pi), like a real spinning sensor
        A, E = np.meshgrid(az + np.pi, el)  # (BEAMS, COLS)
        self.dirs_lidar = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1)
        self.ring = np.repeat(np.arange(BEAMS, dtype=np.uint16)[:, None], COLS, axis=1)
        self._cache: dict[tuple[int, bool], Frame] = {}

    def pose(self, t):
        return true_pose(np.asarray(t, dtype=np.float64), **self.motion)

    def scan(self, t_end: float, distort: bool = True) -> LidarScan:
        period = 1.0 / RATE_HZ
        t_cols = t_end - period + (np.arange(COLS) + 1) * period / COLS
        T_cols = self.pose(t_cols if distort else np.full(COLS, t_end)) @ self.rig.lidar.T_base_lidar
        pts, ts, rings = [], [], []
        o = np.repeat(T_cols[None, :, :3, 3], BEAMS, axis=0).reshape(-1, 3)
        d_map = np.einsum("cij,bcj->bci", T_cols[:, :3, :3], self.dirs_lidar).reshape(-1, 3)
        r = self.world.cast(o, d_map, BEAMS)
        ok = np.isfinite(r)
        r = r + 0.01 * self.rng.standard_normal(r.shape)
        p_lidar = (self.dirs_lidar.reshape(-1, 3) * r[:, None])[ok]
        ts = np.broadcast_to(t_cols[None, :], (BEAMS, COLS)).reshape(-1)[ok]
        rings = self.ring.reshape(-1)[ok]
        del pts
        return LidarScan(t_s=t_end, points_lidar_m=p_lidar, t_point_s=ts.copy(), ring=rings.copy())

    def imu(self, t0: float, t1: float) -> ImuSamples:
        """Exact body rates and specific force at IMU_HZ samples in (t0, t1]."""
        k0, k1 = int(np.floor(t0 * IMU_HZ + 1e-9)) + 1, int(np.floor(t1 * IMU_HZ + 1e-9))
        t = np.arange(k0, k1 + 1) / IMU_HZ
        h = 1e-4
        Tm, T0, Tp = self.pose(t - h), self.pose(t), self.pose(t + h)
        gyro = np.array([so3_log(T0[i, :3, :3].T @ Tp[i, :3, :3]) / h for i in range(len(t))])
        acc_map = (Tp[:, :3, 3] - 2 * T0[:, :3, 3] + Tm[:, :3, 3]) / h**2
        f = np.einsum("nji,nj->ni", T0[:, :3, :3], acc_map + np.array([0, 0, GRAVITY_M_S2]))
        return ImuSamples(t_s=t, gyro_rad_s=gyro.reshape(-1, 3), accel_m_s2=f.reshape(-1, 3))

    def frame(self, k: int, distort: bool = True) -> Frame:
        """Frame k (stamped (k+1)/RATE_HZ), cached: tests replay the same frames through several configs."""
        key = (k, distort)
        if key not in self._cache:
            self._cache[key] = self._frame(k, distort)
        return self._cache[key]

    def _frame(self, k: int, distort: bool) -> Frame:
        t = (k + 1) / RATE_HZ
        T = self.pose(t)[0]
        return Frame(
            index=k,
            t_s=t,
            scan=self.scan(t, distort),
            images=(),
            imu=self.imu(t - 1 / RATE_HZ, t),
            gnss=None,
            truth=TruthState(t_s=t, T_map_base=T, v_map_m_s=np.zeros(3)),
        )


def run(drive: SyntheticDrive, n: int, cfg: OdometryConfig, distort: bool = True):
    odo = LidarInertialOdometry(drive.rig, cfg)
    outs, truths = [], []
    for k in range(n):
        f = drive.frame(k, distort)
        outs.append(odo.update(f))
        truths.append(f.truth.T_map_base)
    # odometry frame = first base pose (heading) with gravity-aligned z: compare relative to frame 0, planar
    T0 = truths[0]
    errs = []
    for o, T in zip(outs, truths, strict=True):
        rel_true = pose2_from_matrix(T0).between(pose2_from_matrix(T))
        p = pose2_from_matrix(o.T_odom_base)
        errs.append((np.hypot(p.x_m - rel_true.x_m, p.y_m - rel_true.y_m), abs(p.yaw_rad - rel_true.yaw_rad)))
    return outs, np.array(errs)


@pytest.fixture(scope="module")
def drive() -> SyntheticDrive:
    return SyntheticDrive(seed=1)


def test_tilt_from_accel_recovers_roll_pitch() -> None:
    T = true_pose(np.array([0.3]), vib_deg=5.0)[0]
    f = T[:3, :3].T @ np.array([0, 0, GRAVITY_M_S2])
    R = tilt_from_accel(f)
    assert np.allclose(R @ f / GRAVITY_M_S2, [0, 0, 1], atol=1e-9)


def test_deskew_recovers_undistorted_scan(drive: SyntheticDrive) -> None:
    """With the IMU rotation and the true velocity, deskewing moves each point to where an instantaneous scan
    at the end stamp would see it (error ~ mm), while the raw scan is off by decimetres."""
    t = 1.0
    scan = drive.scan(t, distort=True)
    T_bl = drive.rig.lidar.T_base_lidar
    p_base = scan.points_lidar_m @ T_bl[:3, :3].T + T_bl[:3, 3]
    # the truth: each point's map position, expressed in the base frame at t
    T_cols = drive.pose(scan.t_point_s)
    p_map = np.einsum("nij,nj->ni", T_cols[:, :3, :3], p_base) + T_cols[:, :3, 3]
    Te = drive.pose(t)[0]
    truth = (p_map - Te[:3, 3]) @ Te[:3, :3]
    t0 = t - 1 / RATE_HZ
    T0 = drive.pose(t0)[0]
    v_base = (T0[:3, :3].T @ (drive.pose(t0 + 1e-4)[0][:3, 3] - T0[:3, 3])) / 1e-4
    prop = integrate_imu(t0, t, drive.imu(t0 - 0.01, t), np.eye(3), np.zeros(3), np.zeros(3), v_base)
    desk = prop.deskew(p_base, scan.t_point_s)
    err_raw = np.linalg.norm(p_base - truth, axis=1)
    err_desk = np.linalg.norm(desk - truth, axis=1)
    assert np.median(err_raw) > 0.1
    assert np.percentile(err_desk, 99) < 0.03
    assert np.median(err_desk) < 0.1 * np.median(err_raw)


def test_deskew_kernel_equals_the_reference_bit_for_bit() -> None:
    """simimap.deskew computes the interpolated motion once per distinct stamp; simimap.reference's kernel per
    point: the same points, bit for bit, on a real scan (shared column stamps) and on points of one stamp (BEV)."""
    from simimap.deskew import _deskew_points
    from simimap.reference import deskew_points_reference

    drive = SyntheticDrive(seed=3)  # its own: the module's drive's noise stream is shared by the tests after
    t = 1.0
    scan = drive.scan(t, distort=True)
    prop = integrate_imu(t - 1 / RATE_HZ, t, drive.imu(t - 1 / RATE_HZ - 0.01, t), np.eye(3), np.zeros(3),
                         np.array([0.01, -0.02, 0.3]), np.array([4.0, 0.1, 0.0]))
    T_to = prop.transform_at(t - 0.03)
    p = np.ascontiguousarray(scan.points_lidar_m)
    assert len(np.unique(scan.t_point_s)) < len(p) / 4  # columns share their stamps
    for stamps in (np.ascontiguousarray(scan.t_point_s), np.full(len(p), t - 0.02)):
        args = (p, stamps, prop.t_knots_s, prop.phi_knots, prop.p_knots_m, T_to[:3, :3].copy(), T_to[:3, 3].copy())
        assert np.array_equal(_deskew_points(*args), deskew_points_reference(*args))


def test_known_motion_recovered(drive: SyntheticDrive) -> None:
    outs, errs = run(drive, 25, OdometryConfig())
    assert all(o.health is Health.OK for o in outs[1:])
    # 12 m of an arc with vibration: position within 10 cm, yaw within 0.3 deg
    assert errs[-1, 0] < 0.10, errs[-1]
    assert np.degrees(errs[-1, 1]) < 0.3
    # the planar increments chain to the same trajectory and match the true increments
    p_true = [pose2_from_matrix(drive.pose((k + 1) / RATE_HZ)[0]) for k in range(25)]
    d_err = [abs(o.delta.x_m - p_true[k - 1].between(p_true[k]).x_m) for k, o in enumerate(outs) if k > 0]
    assert np.median(d_err) < 0.03
    assert np.all(np.linalg.eigvalsh(outs[-1].delta_cov) > 0)


def test_deskewing_reduces_error() -> None:
    """Fast turn + vibration: LIO with deskewing beats the same LIO fed the scan as if it were
    instantaneous."""
    drive = SyntheticDrive(seed=2, yaw_rate=0.8, vib_deg=3.0)
    _, e_desk = run(drive, 20, OdometryConfig())
    _, e_none = run(drive, 20, OdometryConfig(deskew=False))
    assert e_desk[-1, 0] < e_none[-1, 0]
    assert e_desk[:, 1].mean() < e_none[:, 1].mean()


def test_kiss_mode_runs(drive: SyntheticDrive) -> None:
    outs, errs = run(drive, 15, OdometryConfig(mode="kiss"))
    assert errs[-1, 0] < 0.5


def _bad(frame: Frame, **kw) -> Frame:
    return Frame(
        index=frame.index,
        t_s=kw.pop("t_s", frame.t_s),
        scan=kw.pop("scan", frame.scan),
        images=(),
        imu=kw.pop("imu", frame.imu),
        gnss=None,
        truth=frame.truth,
    )


@pytest.mark.parametrize("mode", ["lio", "kiss"])
def test_bad_frames_degrade_not_crash(drive: SyntheticDrive, mode: str) -> None:
    odo = LidarInertialOdometry(drive.rig, OdometryConfig(mode=mode))
    frames = [drive.frame(k) for k in range(13)]
    for f in frames[:5]:
        assert odo.update(f).health is Health.OK
    s = frames[5].scan
    nan_pts = s.points_lidar_m.copy()
    nan_pts[:] = np.nan
    bad = [
        _bad(frames[5], scan=None),
        _bad(frames[6], scan=LidarScan(s.t_s, np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.uint16))),
        _bad(frames[7], scan=LidarScan(s.t_s, nan_pts, s.t_point_s, s.ring)),
        _bad(frames[8], scan=LidarScan(s.t_s, s.points_lidar_m[:20], s.t_point_s[:20], s.ring[:20])),
    ]
    for f in bad:
        out = odo.update(f)
        assert out.health is Health.DEGRADED
        assert np.all(np.isfinite(out.T_odom_base))
    # predicted through with the IMU and the last velocity: still near the truth
    T0 = frames[0].truth.T_map_base
    p = pose2_from_matrix(out.T_odom_base)
    rel = pose2_from_matrix(T0).between(pose2_from_matrix(frames[8].truth.T_map_base))
    assert np.hypot(p.x_m - rel.x_m, p.y_m - rel.y_m) < 0.5
    # a gap in time (frames 9, 10 missing) with no IMU samples; then all-equal point stamps: no exception
    out = odo.update(_bad(frames[11], imu=ImuSamples.empty()))
    assert out.health is Health.DEGRADED
    s12 = frames[12].scan
    flat = np.full(len(s12.t_point_s), s12.t_s)
    out = odo.update(_bad(frames[12], scan=LidarScan(s12.t_s, s12.points_lidar_m, flat, s12.ring)))
    assert np.all(np.isfinite(out.T_odom_base))


def test_a_half_blind_scan_or_a_frame_without_imu_samples_is_degraded(drive: SyntheticDrive) -> None:
    """The odometry's own evidence of a fault it cannot see in the fit: the front half of the window blocked
    (every return ahead gone; the rear half still registers) and a frame whose IMU samples are missing."""
    odo = LidarInertialOdometry(drive.rig, OdometryConfig())
    frames = [drive.frame(k) for k in range(10)]
    for f in frames[:5]:
        assert odo.update(f).health is Health.OK
    for f in frames[5:8]:
        s = f.scan
        rear = s.points_lidar_m[:, 0] < 0.0
        out = odo.update(_bad(f, scan=LidarScan(s.t_s, s.points_lidar_m[rear], s.t_point_s[rear], s.ring[rear])))
        assert out.health is Health.DEGRADED
        assert np.all(np.isfinite(out.T_odom_base))
    assert odo.update(frames[8]).health is Health.OK
    assert odo.update(_bad(frames[9], imu=ImuSamples.empty())).health is Health.DEGRADED


def _shocked(frame: Frame, samples: slice) -> Frame:
    """The frame with 4 rad/s and 60 m/s^2 added to its IMU samples in `samples` (a shock, issue 16's imu_spike)."""
    imu = frame.imu
    gyro, accel = np.array(imu.gyro_rad_s, float), np.array(imu.accel_m_s2, float)
    gyro[samples] += 4.0 * np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
    accel[samples] += 60.0 * np.array([0.0, 0.6, 0.8])
    return _bad(frame, imu=ImuSamples(imu.t_s, gyro, accel))


@pytest.mark.parametrize("straddles", [False, True])
def test_an_imu_shock_is_set_aside_not_integrated(drive: SyntheticDrive, straddles: bool) -> None:
    """50 ms of shock on top of the true IMU: integrated, it turned the prediction ~11 deg and the ICP, 8
    iterations from there, kept most of it (10.8 deg, reported OK). The shock check sets the frame's samples
    aside: DEGRADED, and the heading stays within a tenth of a degree. Straddling two frames, the shock's first
    sample ends frame 7: checked per sample against the pose increment's rate (not the last raw sample, which
    the shock corrupts), both frames lose their shocked samples and the clean frames after them stay OK."""
    frames = [drive.frame(k) for k in range(25)]
    n = len(frames[8].imu)
    if straddles:
        frames[7] = _shocked(frames[7], slice(n - 1, n))
        frames[8] = _shocked(frames[8], slice(0, n // 2 - 1))
    else:
        frames[8] = _shocked(frames[8], slice(n // 4, n // 4 + n // 2))
    rel = pose2_from_matrix(frames[0].truth.T_map_base).between(pose2_from_matrix(frames[-1].truth.T_map_base))
    yaw_err_deg, health = {}, {}
    for name, cfg in (("checked", OdometryConfig()), ("unchecked", OdometryConfig(max_gyro_jump_rad_s=1e3))):
        odo = LidarInertialOdometry(drive.rig, cfg)
        outs = [odo.update(f) for f in frames]
        yaw_err_deg[name] = np.degrees(abs(pose2_from_matrix(outs[-1].T_odom_base).yaw_rad - rel.yaw_rad))
        health[name] = [o.health for o in outs]
    assert yaw_err_deg["unchecked"] > 5.0  # what the check prevents (mid-frame, reported OK throughout)
    assert straddles or set(health["unchecked"]) == {Health.OK}
    first = 7 if straddles else 8  # the frames holding shocked samples are DEGRADED, and only they
    assert health["checked"] == [Health.OK] * first + [Health.DEGRADED] * (9 - first) + [Health.OK] * 16
    assert yaw_err_deg["checked"] < 0.1


def test_azimuth_coverage_counts_the_sectors_that_see() -> None:
    az = np.deg2rad(np.arange(-179.5, 180.0, 1.0))  # one point a degree all around
    ring = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=1)
    assert azimuth_coverage(ring, 36, 10) == 1.0
    assert azimuth_coverage(ring, 36, 11) == 0.0  # 10 points a 10 deg sector
    assert azimuth_coverage(ring[ring[:, 0] < 0.0], 36, 10) == 0.5
    assert azimuth_coverage(ring[:90], 36, 10) == 0.25  # the first quarter turn, from -180 deg
    assert azimuth_coverage(np.zeros((0, 3)), 36, 1) == 0.0


def test_partly_invalid_scan_keeps_the_valid_points(drive: SyntheticDrive) -> None:
    """Non-finite points, non-finite stamps and points outside [min, max] range are dropped; the rest come out
    in the base frame with their own stamps (a scan with a few bad returns stays usable)."""
    odo = LidarInertialOdometry(drive.rig, OdometryConfig())
    s = drive.frame(3).scan
    p, t = s.points_lidar_m.astype(np.float64).copy(), s.t_point_s.astype(np.float64).copy()
    p[0] = np.nan
    t[1] = np.inf
    p[2] = p[2] / np.linalg.norm(p[2]) * 0.5 * odo._min_range  # inside the blind zone
    p[3] = p[3] / np.linalg.norm(p[3]) * 2.0 * odo._max_range  # beyond the maximum range
    frame = _bad(drive.frame(3), scan=LidarScan(s.t_s, p, t, s.ring))
    p_base, t_out = odo._usable_points(frame)
    r = np.linalg.norm(p, axis=1)
    keep = np.isfinite(r) & np.isfinite(t) & (r >= odo._min_range) & (r <= odo._max_range)
    assert keep[4:].all() and not keep[:4].any()
    T = drive.rig.lidar.T_base_lidar
    np.testing.assert_allclose(p_base, p[keep] @ T[:3, :3].T + T[:3, 3], atol=1e-12)
    np.testing.assert_array_equal(t_out, t[keep])


def test_scan_with_a_timestamp_count_mismatch_is_dropped(
    drive: SyntheticDrive, caplog: pytest.LogCaptureFixture
) -> None:
    """One scan check for the odometry and the BEV (`simimap.scan.checked_scan`): timestamps that cannot be
    paired with the points (one missing, or a (N,1) column) drop the scan with a warning; the frame is DEGRADED
    and predicted, never deskewed with made-up stamps."""
    s = drive.frame(3).scan
    for t_bad in (s.t_point_s[:-1], s.t_point_s[:, None]):
        bad = _bad(drive.frame(3), scan=LidarScan(s.t_s, s.points_lidar_m, t_bad, s.ring))
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="simimap.scan"):
            assert checked_scan(bad) is None
        assert "timestamps" in caplog.text
    p, t = checked_scan(drive.frame(3))
    assert np.array_equal(p, s.points_lidar_m) and np.array_equal(t, s.t_point_s)
    odo = LidarInertialOdometry(drive.rig, OdometryConfig())
    for k in range(3):
        assert odo.update(drive.frame(k)).health is Health.OK
    out = odo.update(bad)
    assert out.health is Health.DEGRADED and np.all(np.isfinite(out.T_odom_base))
