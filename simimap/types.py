"""Sensor and estimate types shared by the simulator (`sim`) and the localization stack (`simimap`).

This is the bottom layer: numpy only. The simulator produces these types, the stack consumes them, and a
sensor log on disk stores exactly them, so a real vehicle's log can be converted into them too.

Frames (see DESIGN.md): map frame = UTM easting/northing minus the scene origin (x east, y north, z up, metres);
vehicle base frame x forward, y left, z up; camera frame is OpenCV's (x right, y down, z forward).
Yaw is counter-clockwise from the map +x (east) axis. Times are seconds of simulation/log time (`t_s`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class Health(enum.Enum):
    """Health of an estimator's output for one frame."""

    OK = "ok"
    DEGRADED = "degraded"  # still producing poses, but from a weaker source (e.g. IMU-only, no image update)
    LOST = "lost"  # the estimate is not trusted


class Modality(enum.Enum):
    RGB = "rgb"
    IR = "ir"


@dataclass(frozen=True)
class Pose2:
    """Planar pose: position in metres and yaw in radians (counter-clockwise from +x)."""

    x_m: float
    y_m: float
    yaw_rad: float

    def as_array(self) -> np.ndarray:
        """(3,) float64 [x_m, y_m, yaw_rad]."""
        return np.array([self.x_m, self.y_m, self.yaw_rad], dtype=np.float64)

    @staticmethod
    def from_array(a: np.ndarray) -> Pose2:
        return Pose2(float(a[0]), float(a[1]), float(a[2]))

    def compose(self, delta: Pose2) -> Pose2:
        """self ⊕ delta, where delta is expressed in self's frame."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        return Pose2(
            self.x_m + c * delta.x_m - s * delta.y_m,
            self.y_m + s * delta.x_m + c * delta.y_m,
            wrap_angle(self.yaw_rad + delta.yaw_rad),
        )

    def between(self, other: Pose2) -> Pose2:
        """The delta d with self ⊕ d = other (d expressed in self's frame)."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        dx, dy = other.x_m - self.x_m, other.y_m - self.y_m
        return Pose2(c * dx + s * dy, -s * dx + c * dy, wrap_angle(other.yaw_rad - self.yaw_rad))

    def inverse(self) -> Pose2:
        """self^-1: the d with self ⊕ d = identity."""
        return self.between(Pose2(0.0, 0.0, 0.0))


def compose_poses(poses: np.ndarray, rel: Pose2) -> np.ndarray:
    """(N,3) [x_m, y_m, yaw_rad] poses ⊕ rel (rel in each pose's frame); the same array when rel is the identity."""
    if rel.x_m == 0.0 and rel.y_m == 0.0 and rel.yaw_rad == 0.0:
        return poses
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    out = np.empty_like(poses)
    out[:, 0] = poses[:, 0] + c * rel.x_m - s * rel.y_m
    out[:, 1] = poses[:, 1] + s * rel.x_m + c * rel.y_m
    out[:, 2] = wrap_angle(poses[:, 2] + rel.yaw_rad)
    return out


def wrap_angle(a):
    """Wrap radians to [-pi, pi). Floats give floats, arrays give arrays."""
    w = (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi
    return float(w) if w.ndim == 0 else w


def pose2_from_matrix(T: np.ndarray) -> Pose2:
    """Planar part of a (4,4) homogeneous transform (yaw from the rotated x axis)."""
    return Pose2(float(T[0, 3]), float(T[1, 3]), float(np.arctan2(T[1, 0], T[0, 0])))


def matrix_from_pose2(p: Pose2, z_m: float = 0.0) -> np.ndarray:
    """(4,4) transform with only yaw rotation."""
    c, s = np.cos(p.yaw_rad), np.sin(p.yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [p.x_m, p.y_m, z_m]
    return T


@dataclass(frozen=True)
class LidarModel:
    """Calibration and geometry of a spinning LiDAR."""

    T_base_lidar: np.ndarray  # (4,4) pose of the LiDAR frame in the base frame
    beams: int
    azimuth_steps: int
    rate_hz: float
    max_range_m: float
    min_range_m: float


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera calibration. Pixel (u, v) = K @ (x/z, y/z, 1) in the OpenCV camera frame."""

    name: str
    modality: Modality
    width_px: int
    height_px: int
    K: np.ndarray  # (3,3) intrinsics
    T_base_cam: np.ndarray  # (4,4) pose of the camera (OpenCV axes) in the base frame
    rate_hz: float


@dataclass(frozen=True)
class SensorRig:
    """Everything a log needs to interpret its streams."""

    lidar: LidarModel
    cameras: tuple[CameraModel, ...]
    T_base_imu: np.ndarray  # (4,4)
    imu_rate_hz: float

    def camera(self, name: str) -> CameraModel:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(f"no camera named {name!r}; the rig has {[c.name for c in self.cameras]}")


@dataclass(frozen=True)
class LidarScan:
    """One revolution of a rolling LiDAR.

    Each point is expressed in the LiDAR frame *at its own timestamp* (the scan is motion-distorted, as a real
    one is); deskewing is the odometry's job. Misses are absent, never zero points.
    """

    t_s: float  # stamp of the scan (end of the revolution)
    points_lidar_m: np.ndarray  # (N,3) float64
    t_point_s: np.ndarray  # (N,) float64 absolute time of each point
    ring: np.ndarray  # (N,) uint16 beam index (0 = lowest)


@dataclass(frozen=True)
class CameraImage:
    t_s: float
    camera: str  # CameraModel.name
    pixels: np.ndarray  # (H,W,3) uint8; IR cameras give a grey thermal image replicated in 3 channels


@dataclass(frozen=True)
class ImuSamples:
    """IMU samples in the IMU frame: specific force (gravity included, +9.81 up at rest) and angular rate."""

    t_s: np.ndarray  # (M,) float64
    gyro_rad_s: np.ndarray  # (M,3)
    accel_m_s2: np.ndarray  # (M,3)

    @staticmethod
    def empty() -> ImuSamples:
        return ImuSamples(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))

    def subset(self, keep: np.ndarray) -> ImuSamples:
        """The samples where the (M,) bool `keep` is True."""
        return ImuSamples(np.asarray(self.t_s)[keep], np.asarray(self.gyro_rad_s)[keep],
                          np.asarray(self.accel_m_s2)[keep])

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class GnssFix:
    """A GNSS/INS solution. Heading is given as ENU yaw (counter-clockwise from east)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    yaw_enu_rad: float
    horizontal_std_m: float


@dataclass(frozen=True)
class TruthState:
    """The simulator's exact pose (only for scoring and oracles; never given to a localization method)."""

    t_s: float
    T_map_base: np.ndarray  # (4,4)
    v_map_m_s: np.ndarray  # (3,)


@dataclass(frozen=True)
class Frame:
    """Everything the vehicle sensed in one LiDAR period, stamped at the scan's end.

    `imu` holds the samples since the previous frame; `gnss` is None during an outage; `images` may miss a
    camera that dropped a frame.
    """

    index: int
    t_s: float
    scan: LidarScan | None
    images: tuple[CameraImage, ...]
    imu: ImuSamples
    gnss: GnssFix | None
    truth: TruthState | None = field(default=None, compare=False)  # present in simulation/logs; methods ignore it

    def image(self, camera: str) -> CameraImage | None:
        for im in self.images:
            if im.camera == camera:
                return im
        return None


@dataclass(frozen=True)
class Estimate:
    """A localization method's output for one frame, in the map frame."""

    t_s: float
    pose: Pose2
    cov_xy_yaw: np.ndarray  # (3,3) covariance of (x_m, y_m, yaw_rad)
    health: Health
    # what the health was decided on (simimap.health.HealthEvidence fields and the deciding rule), or None
    evidence: dict[str, float | str] | None = field(default=None, compare=False)


@dataclass(frozen=True)
class OdometryOutput:
    """LIO output at the LiDAR rate (simimap.odometry).

    `T_odom_base` is the 3D pose in the odometry frame (its origin and heading are the first frame's; z up from
    the IMU's gravity estimate). `delta` is the planar increment since the previous frame, expressed in the
    previous base frame (dx forward, dy left, dyaw), with its covariance: this is what the particle filter's
    motion update (paper eq. 4) consumes.
    """

    t_s: float
    T_odom_base: np.ndarray  # (4,4)
    delta: Pose2
    delta_cov: np.ndarray  # (3,3) covariance of (dx_m, dy_m, dyaw_rad)
    health: Health


@dataclass(frozen=True)
class BevImage:
    """A local BEV perception image (paper §III-B), vehicle-aligned.

    The image is centred on `center_odom` (the base pose in the odometry frame at `t_s`); image "up" (row
    decreasing) is the vehicle's +x (forward) and image "left" (col decreasing) is its +y. Pixel (col, row)
    with centres at integers; centre of the image at ((W-1)/2, (H-1)/2).
    """

    t_s: float
    pixels: np.ndarray  # (H,W,3) uint8 colour (RGB by day, IR grey at night)
    observed: np.ndarray  # (H,W) bool; False = never observed (the paper's black holes, ignored by NCC)
    center_odom: Pose2
    m_per_px: float

    def odom_to_px(self, xy_odom_m: np.ndarray) -> np.ndarray:
        """(...,2) odometry-frame points -> (...,2) float [col, row] in this image."""
        return bev_odom_to_px(xy_odom_m, self.center_odom, self.m_per_px, self.observed.shape)

    def px_to_odom(self, colrow_px: np.ndarray) -> np.ndarray:
        """(...,2) float [col, row] in this image -> (...,2) odometry-frame points (inverse of odom_to_px)."""
        return bev_px_to_odom(colrow_px, self.center_odom, self.m_per_px, self.observed.shape)


def bev_odom_to_px(
    xy_odom_m: np.ndarray, center_odom: Pose2, m_per_px: float, shape_hw: tuple[int, int]
) -> np.ndarray:
    """(...,2) odometry-frame points -> (...,2) float [col, row] of a BEV image of `shape_hw` centred on
    `center_odom` (the BevImage convention)."""
    h, w = shape_hw
    d = np.asarray(xy_odom_m, dtype=np.float64) - np.array([center_odom.x_m, center_odom.y_m])
    c, s = np.cos(center_odom.yaw_rad), np.sin(center_odom.yaw_rad)
    fwd = c * d[..., 0] + s * d[..., 1]
    left = -s * d[..., 0] + c * d[..., 1]
    return np.stack([(w - 1) / 2 - left / m_per_px, (h - 1) / 2 - fwd / m_per_px], axis=-1)


def bev_px_to_odom(
    colrow_px: np.ndarray, center_odom: Pose2, m_per_px: float, shape_hw: tuple[int, int]
) -> np.ndarray:
    """Inverse of `bev_odom_to_px`: (...,2) [col, row] -> (...,2) odometry-frame metres."""
    h, w = shape_hw
    cr = np.asarray(colrow_px, dtype=np.float64)
    left = ((w - 1) / 2 - cr[..., 0]) * m_per_px
    fwd = ((h - 1) / 2 - cr[..., 1]) * m_per_px
    c, s = np.cos(center_odom.yaw_rad), np.sin(center_odom.yaw_rad)
    return np.stack([center_odom.x_m + c * fwd - s * left, center_odom.y_m + s * fwd + c * left], axis=-1)
