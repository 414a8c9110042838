"""Configuration of the LiDAR-inertial odometry (`simimap.odometry`), with the measurements behind its values."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from simimap.config import Config


class OdometryConfig(Config):
    """Configuration of `LidarInertialOdometry`. Units in the names."""

    mode: Literal["lio", "kiss"] = "lio"  # "kiss": kiss-icp alone (no IMU), the benchmark's baseline
    deskew: bool = True  # False: treat each scan as instantaneous at its stamp (for the ablation)
    voxel_size_m: float | None = Field(None, gt=0.05, le=5.0)  # kiss-icp map voxel; None: max_range / 100
    max_range_m: float | None = Field(None, gt=1.0)  # None: the LiDAR's max range
    min_range_m: float | None = Field(None, ge=0.0)  # None: the LiDAR's min range (at least 2 m: own vehicle)
    # Cost: kiss-icp's registration costs ~1-2 us per source point per iteration (27 voxel lookups, up to
    # max_points_per_voxel points each) and converges slowly along weakly constrained directions (15-20
    # iterations on the default route), so it dominates the frame. 3 points per voxel, 4x source voxels (~2k
    # points) and 8 iterations (kiss-icp: 20, 1.5, 500) cut the registration work ~8x: over the first 588 m of
    # the default route the frame takes 58 ms (2 idle cores; 5 points/voxel and 30 iterations took 457 ms with
    # the other core busy, 4x sources and 8 iterations 82 ms), the drift grows from 0.09 to 0.13 % and the ATE
    # from 0.50 to 0.68 m. An ICP cut short leaves part of its correction to the next frame, against the same
    # map: a lag, not an accumulating error. "kiss" mode registers with the same budget.
    max_points_per_voxel: int = Field(3, ge=1, le=200)
    # kiss-icp's adaptive correspondence threshold starts here until the vehicle has moved (kiss: 2 m); the
    # IMU prediction is good to centimetres, so the LIO can start tighter ("kiss" mode keeps kiss-icp's 2 m)
    initial_threshold_m: float = Field(2.0, gt=0.0)
    max_iterations: int = Field(8, ge=1)  # ICP iterations (kiss-icp's default 500; it stops on convergence)
    source_voxel_factor: float = Field(4.0, ge=0.5, le=8.0)  # registration points: voxel x this (kiss: 1.5)
    min_points: int = Field(300, ge=10)  # fewer finite points than this: the scan is unusable
    # Field of view check: an azimuth sector holding fewer than azimuth_min_points of the scan's map voxels is
    # blind (mud on the window, a failed laser block); with under min_azimuth_coverage of the sectors seeing, the
    # frame is DEGRADED (ICP on part of the view drifts where the rest held it, unseen in the fit). On the default
    # route the emptiest 10 deg sector of a scan held 16 voxels at least, 113 on the median (18k voxels a scan)
    azimuth_bins: int = Field(36, ge=4, le=720)
    azimuth_min_points: int = Field(8, ge=1)
    min_azimuth_coverage: float = Field(0.75, ge=0.0, le=1.0)
    # IMU shock check: a gyro sample this far from the odometry's own rate (the last pose increment; not the last
    # raw sample, which a shock starting at a frame's end corrupts) is a shock, not motion: set aside with its
    # accelerometer sample, the frame DEGRADED. On the default route (field profile, vibration from the rough
    # heightfield) samples depart from the previous frame's mean rate by 0.30 rad/s at most (2035 frames)
    max_gyro_jump_rad_s: float = Field(1.5, gt=0.0)
    # re-deskew a scan with the velocity ICP measured only if that moves its points by more than this (the
    # velocity change times the scan's span); below it the map would not see the difference
    redeskew_tolerance_m: float = Field(0.02, ge=0.0)
    max_gap_factor: float = Field(2.5, gt=1.0)  # a frame period above this times the nominal one is a gap
    # ICP acceptance gate: the departure from the IMU prediction must stay below these (per frame)
    max_deviation_m: float = Field(0.75, gt=0.0)
    max_deviation_deg: float = Field(2.0, gt=0.0)
    # Complementary rotation filter: weight of ICP's rotation against the gyro prediction (0: gyro only)
    icp_rotation_weight: float = Field(0.3, ge=0.0, le=1.0)
    gyro_bias_time_constant_s: float = Field(20.0, gt=0.0)  # bias estimate from gyro-vs-ICP disagreement
    tilt_time_constant_s: float = Field(10.0, gt=0.0)  # roll/pitch correction towards gravity
    # Geometry check: information (sum of n n^T over points, per point) below this along a direction makes the
    # translation along it fall back towards the prediction. 1/3 is isotropic; a flat plane gives 0 in-plane.
    degeneracy_information: float = Field(0.02, ge=0.0, le=1.0 / 3.0)
    normal_samples: int = Field(1500, ge=50)  # source points whose normals give the information
    # Planar increment standard deviations for a healthy frame: base + per metre travelled
    sigma_xy_m: float = Field(0.02, ge=0.0)
    sigma_xy_per_m: float = Field(0.01, ge=0.0)
    sigma_yaw_rad: float = Field(5e-4, ge=0.0)
    sigma_yaw_per_m: float = Field(2e-4, ge=0.0)
    degraded_sigma_factor: float = Field(5.0, ge=1.0)  # std inflation on a DEGRADED frame
    # Translation filter (alpha-beta, the steady-state Kalman filter of a constant-acceleration model): the IMU
    # accelerometer (gravity removed) predicts position and velocity, the ICP position corrects them with these
    # gains. 1.0 / (1.0 / dt): ICP alone. Smaller alpha smooths the ICP's frame-to-frame jitter on weak geometry.
    accel_prediction: bool = False  # experimental: not yet better on the benchmark (see the report)
    icp_position_gain: float = Field(0.5, gt=0.0, le=1.0)
    icp_velocity_gain: float = Field(0.15, gt=0.0, le=1.0)
