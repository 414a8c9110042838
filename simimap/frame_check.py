"""The entry check of a frame stream (a sensor log, a ROS 2 bag, the simulator): what a real driver would drop is
dropped and counted, what makes the run meaningless is an error.

Dropped and counted (metrics.json `input_skipped`), as a LiDAR/camera driver or a message filter would:
- a frame whose time is not finite, repeats the previous frame's, goes back before it (a duplicated or
  reordered message: robot_localization and AMCL drop data older than what they have already used) or jumps
  more than MAX_FRAME_GAP_S ahead;
- IMU samples that are not finite or beyond any IMU's range, not (M,)/(M,3) shaped, stamped outside their
  frame's interval (by more than MAX_STAMP_OFFSET_S), or not after the previous sample;
- camera images of a camera the rig does not have, of another size than its calibration, or stamped more than
  MAX_STAMP_OFFSET_S from their frame (NaN included);
- a GNSS fix with a non-finite or impossible position (|lat| > 90, |lon| > 180, |alt| > 100 km), heading or
  std, or stamped more than MAX_STAMP_OFFSET_S from its frame;
- a scan whose arrays cannot be paired (not (N,3) points with one time and ring per point): counted as
  malformed; points that are not finite or stamped more than MAX_STAMP_OFFSET_S from their frame are removed
  and counted, and a scan left with no point is counted as empty;
- camera frames missing from a camera's stream (a gap over 1.5 of its periods), counted per missing frame.

An error (ValueError naming the source): a truth pose that is not a finite 4x4 rigid transform (the run could
not be scored), or, at the end of the stream, more than MAX_UNUSABLE_FRACTION of the frames skipped or without a usable
scan: the localizer would report a result on a recording that does not hold one.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import Counter
from collections.abc import Iterator

import numpy as np

from simimap.types import CameraImage, Frame, GnssFix, ImuSamples, LidarScan, SensorRig

log = logging.getLogger(__name__)

MAX_UNUSABLE_FRACTION = 0.5  # more frames than this skipped or scan-less: the recording holds no run
CAMERA_GAP_PERIODS = 1.5  # a camera interval over this many periods has lost a frame
# A stamp this far from its frame's is a corrupt field, not a clock offset (the IMU is stamped milliseconds late,
# a revolution lasts 0.025-1 s): integrating over it would propagate the pose across hours
MAX_STAMP_OFFSET_S = 2.0
MAX_FRAME_GAP_S = 3600.0  # a frame this long after the previous one is a corrupt stamp, not a pause
# Beyond what any vehicle IMU measures (tactical MEMS full scale: 2000 deg/s = 35 rad/s, 16 g = 157 m/s2), with a
# margin: such a sample is a corrupt field, and integrating it overflows the pose
MAX_GYRO_RAD_S = 100.0
MAX_ACCEL_M_S2 = 1000.0
MAX_COORD_M = 1.0e7  # a map-frame or UTM coordinate beyond this is not on Earth


class FrameAudit:
    """Wraps a frame stream: `check(frames)` yields the frames a driver would pass on, and counts what it drops."""

    def __init__(self, rig: SensorRig, source: str) -> None:
        self.rig = rig
        self.source = source
        self.counts: Counter[str] = Counter()
        self.frames_in = 0
        self.usable_scans = 0
        self._t_last: float | None = None
        self._imu_t_last = -np.inf
        self._camera_t_last: dict[str, float] = {}

    def check(self, frames: Iterator[Frame]) -> Iterator[Frame]:
        for frame in frames:
            self.frames_in += 1
            checked = self._frame(frame)
            if checked is not None:
                yield checked
        self._finish()

    def skipped(self) -> dict[str, int]:
        """What was dropped or found damaged, per kind (metrics.json `input_skipped`; empty: clean input)."""
        return {k: int(v) for k, v in sorted(self.counts.items()) if v}

    def _count(self, kind: str, n: int = 1, frame: Frame | None = None) -> None:
        if n <= 0:
            return
        if not self.counts[kind]:  # one warning per kind; the totals go to metrics.json
            log.warning("%s: %s (first at frame %s); skipped, counted in metrics.json input_skipped", self.source,
                        kind.replace("_", " "), frame.index if frame is not None else "?")
        self.counts[kind] += n

    def _frame(self, frame: Frame) -> Frame | None:
        t = float(frame.t_s)
        if not np.isfinite(t):
            self._count("frames_nonfinite_time", frame=frame)
            return None
        if self._t_last is not None and t <= self._t_last:
            self._count("frames_repeated_time" if t == self._t_last else "frames_out_of_order", frame=frame)
            return None
        if self._t_last is not None and t - self._t_last > MAX_FRAME_GAP_S:
            self._count("frames_time_jump", frame=frame)
            return None
        t_prev, self._t_last = self._t_last, t
        self._check_truth(frame)
        scan = self._scan(frame)
        self.usable_scans += int(scan is not None)
        return dataclasses.replace(frame, scan=scan, imu=self._imu(frame, t_prev), images=self._images(frame),
                                   gnss=self._gnss(frame))

    def _gnss(self, frame: Frame) -> GnssFix | None:
        g = frame.gnss
        if g is None:
            return None
        values = [g.t_s, g.lat_deg, g.lon_deg, g.alt_m, g.yaw_enu_rad, g.horizontal_std_m]
        if (not np.all(np.isfinite(values)) or abs(g.lat_deg) > 90 or abs(g.lon_deg) > 180 or abs(g.alt_m) > 1e5
                or not 0 <= g.horizontal_std_m <= 1e4 or abs(g.t_s - float(frame.t_s)) > MAX_STAMP_OFFSET_S):
            self._count("gnss_fixes_invalid", frame=frame)
            return None
        return g

    def _check_truth(self, frame: Frame) -> None:
        if frame.truth is None:
            return
        T = np.asarray(frame.truth.T_map_base)
        ok = T.shape == (4, 4) and _real(T) and bool(np.all(np.abs(T) <= MAX_COORD_M))  # NaN fails too
        if ok:
            R = T[:3, :3].astype(np.float64)
            ok = bool(np.abs(R.T @ R - np.eye(3)).max() < 1e-3)
        if not ok:
            raise ValueError(f"{self.source}: frame {frame.index}: the truth pose is not a finite 4x4 rigid "
                             f"transform (shape {T.shape}); the recording is damaged, record or convert it again")

    def _scan(self, frame: Frame) -> LidarScan | None:
        """The scan without its damaged points (non-finite, or stamped outside its frame); None if nothing is left
        or its arrays cannot be paired (kept as None: the odometry predicts with the IMU)."""
        scan = frame.scan
        if scan is None:
            self._count("scans_missing", frame=frame)
            return None
        p, t, ring = np.asarray(scan.points_lidar_m), np.asarray(scan.t_point_s), np.asarray(scan.ring)
        if (p.ndim != 2 or p.shape[1:] != (3,) or t.shape != (len(p),) or ring.shape != (len(p),)
                or not _real(p, t, ring)):
            self._count("scans_malformed", frame=frame)
            return None
        t_s = float(frame.t_s)
        with np.errstate(all="ignore"):
            if len(t) and np.isfinite(p.sum()) and t_s - MAX_STAMP_OFFSET_S <= t.min() <= t.max() <= t_s + \
                    MAX_STAMP_OFFSET_S:
                return scan  # the usual case, in a few reductions (the per-point masks cost ~10 ms a 131k scan)
        finite = np.isfinite(p).all(axis=1) & np.isfinite(t)
        in_frame = np.abs(t - t_s) <= MAX_STAMP_OFFSET_S
        self._count("scan_points_nonfinite", int(len(p) - finite.sum()), frame)
        self._count("scan_points_bad_time", int((finite & ~in_frame).sum()), frame)
        keep = finite & in_frame
        if not keep.any():
            self._count("scans_empty", frame=frame)
            return None
        if keep.all():
            return scan
        return LidarScan(scan.t_s, np.ascontiguousarray(p[keep], dtype=np.float64), t[keep].astype(np.float64),
                         ring[keep])

    def _imu(self, frame: Frame, t_prev: float | None) -> ImuSamples:
        imu = frame.imu
        t, g, a = np.asarray(imu.t_s), np.asarray(imu.gyro_rad_s), np.asarray(imu.accel_m_s2)
        if t.ndim != 1 or g.shape != (len(t), 3) or a.shape != (len(t), 3) or not _real(t, g, a):
            self._count("imu_samples_malformed", max(int(t.size), 1), frame)
            return ImuSamples.empty()
        with np.errstate(invalid="ignore"):
            ok = (np.isfinite(t) & (np.abs(g) <= MAX_GYRO_RAD_S).all(axis=1)
                  & (np.abs(a) <= MAX_ACCEL_M_S2).all(axis=1))
        self._count("imu_samples_invalid", int((~ok).sum()), frame)
        lo = (float(frame.t_s) if t_prev is None else t_prev) - MAX_STAMP_OFFSET_S
        in_frame = (t >= lo) & (t <= float(frame.t_s) + MAX_STAMP_OFFSET_S)
        self._count("imu_samples_bad_time", int((ok & ~in_frame).sum()), frame)
        ok &= in_frame
        # strictly after the previous kept sample (a repeated or reordered sample would integrate dt <= 0)
        keep = np.zeros(len(t), dtype=bool)
        last = self._imu_t_last
        for i in np.flatnonzero(ok):
            if t[i] > last:
                keep[i], last = True, t[i]
        self._count("imu_samples_out_of_order", int(ok.sum() - keep.sum()), frame)
        self._imu_t_last = last
        if keep.all():
            return imu
        return ImuSamples(t_s=t[keep].astype(np.float64), gyro_rad_s=g[keep].astype(np.float64),
                          accel_m_s2=a[keep].astype(np.float64))

    def _images(self, frame: Frame) -> tuple[CameraImage, ...]:
        cams = {c.name: c for c in self.rig.cameras}
        kept = []
        for im in frame.images:
            cam = cams.get(im.camera)
            px = np.asarray(im.pixels)
            if cam is None:
                self._count("images_unknown_camera", frame=frame)
            elif px.shape != (cam.height_px, cam.width_px, 3) or px.dtype != np.uint8:
                self._count("images_wrong_size", frame=frame)
            elif not abs(float(im.t_s) - float(frame.t_s)) <= MAX_STAMP_OFFSET_S:  # NaN fails it too
                self._count("images_bad_time", frame=frame)
            else:
                kept.append(im)
                self._camera_gap(cam.name, cam.rate_hz, float(im.t_s), frame)
        return tuple(kept)

    def _camera_gap(self, name: str, rate_hz: float, t_s: float, frame: Frame) -> None:
        last = self._camera_t_last.get(name)
        self._camera_t_last[name] = t_s
        if last is None or rate_hz <= 0:
            return
        periods = (t_s - last) * rate_hz
        if periods > CAMERA_GAP_PERIODS:
            self._count("camera_frames_missing", int(round(periods)) - 1, frame)

    def _finish(self) -> None:
        if self.counts:
            log.warning("%s: input skipped: %s", self.source, ", ".join(f"{k} {v}" for k, v in self.skipped().items()))
        if self.frames_in == 0:
            return  # an empty stream is the Experiment's error
        unusable = self.frames_in - self.usable_scans
        if unusable > MAX_UNUSABLE_FRACTION * self.frames_in:
            details = ", ".join(f"{k} {v}" for k, v in self.skipped().items()) or "no scans"
            raise ValueError(f"{self.source}: {unusable} of {self.frames_in} frames are unusable ({details}); the "
                             "recording holds no run to localize: check the LiDAR stream, record or convert it again")


def _real(*arrays: np.ndarray) -> bool:
    """Integer or floating arrays (not strings, objects, booleans or complex numbers)."""
    return all(np.issubdtype(x.dtype, np.integer) or np.issubdtype(x.dtype, np.floating) for x in arrays)
