"""The stated covariance (simimap.uncertainty): the Laplace approximation of the NCC surface around the estimate,
the map's stated error, and nothing else."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simimap.geo import CE90_PER_SIGMA
from simimap.health import probe_poses
from simimap.types import Pose2
from simimap.uncertainty import StatedCovariance, UncertaintyConfig, laplace_covariance

OFFSET_M = 3.0


def _probes_of(surface, pose: Pose2) -> tuple[float, np.ndarray]:
    """NCC at the pose and its 8 probes (map frame) of a surface f(xy_map) -> float."""
    probes = probe_poses(pose, OFFSET_M)
    return surface(np.array([pose.x_m, pose.y_m])), np.array([surface(p[:2]) for p in probes])


def test_a_quadratic_surface_gives_temperature_times_its_inverse_curvature():
    H = np.array([[0.004, 0.001], [0.001, 0.02]])  # vehicle frame: flat along the track, steep across
    g = np.array([0.002, -0.001])
    centre, probes = _probes_of(lambda d: 0.6 + g @ d - 0.5 * d @ H @ d, Pose2(0.0, 0.0, 0.0))
    T = 0.01
    np.testing.assert_allclose(laplace_covariance(centre, probes, OFFSET_M, T), T * np.linalg.inv(H), rtol=1e-9)


def test_a_flat_or_falling_direction_is_known_to_the_probe_spacing_only():
    # rises along x (no peak there), falls across: x gets offset^2, y T / h
    centre, probes = _probes_of(lambda d: 0.5 + 0.001 * d[0] ** 2 - 0.01 * d[1] ** 2, Pose2(0.0, 0.0, 0.0))
    cov = laplace_covariance(centre, probes, OFFSET_M, 0.01)
    np.testing.assert_allclose(np.diag(cov), [OFFSET_M**2, 0.01 / 0.02], rtol=1e-9)
    assert abs(cov[0, 1]) < 1e-12


def test_the_match_covariance_turns_with_the_vehicle():
    yaw = math.radians(30.0)
    pose = Pose2(10.0, -4.0, yaw)
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    H_body = np.diag([0.004, 0.02])
    H_map = rot @ H_body @ rot.T
    c = np.array([pose.x_m, pose.y_m])
    centre, probes = _probes_of(lambda p: 0.6 - 0.5 * (p - c) @ H_map @ (p - c), pose)
    stated = StatedCovariance(UncertaintyConfig(match_temperature=0.01), OFFSET_M, None)
    stated.add_match(1.0, centre, probes)
    np.testing.assert_allclose(stated.match_covariance(1.0, yaw), 0.01 * np.linalg.inv(H_map), rtol=1e-9)


def test_stated_is_cloud_plus_map_plus_match_and_the_window_forgets():
    cloud = np.diag([0.04, 0.09, 1e-4])
    ce90_m = 2.5
    off = StatedCovariance(UncertaintyConfig(), OFFSET_M, ce90_m)
    var = (ce90_m / CE90_PER_SIGMA) ** 2
    np.testing.assert_allclose(off(0.0, Pose2(0, 0, 0), cloud), cloud + np.diag([var, var, 0.0]))
    on = StatedCovariance(UncertaintyConfig(match_temperature=0.01, window_s=5.0), OFFSET_M, None)
    centre, probes = _probes_of(lambda d: 0.6 - 0.5 * d @ np.diag([0.01, 0.02]) @ d, Pose2(0, 0, 0))
    on.add_match(0.0, centre, probes)
    np.testing.assert_allclose(on(1.0, Pose2(0, 0, 0), cloud)[:2, :2], cloud[:2, :2] + np.diag([1.0, 0.5]), atol=1e-12)
    # no image update for longer than the window: the probes' spacing in every direction
    np.testing.assert_allclose(on(6.0, Pose2(0, 0, 0), cloud)[:2, :2], cloud[:2, :2] + OFFSET_M**2 * np.eye(2),
                               atol=1e-12)
    assert on(6.0, Pose2(0, 0, 0), cloud)[2, 2] == cloud[2, 2]


def test_bad_temperature_is_a_validation_error():
    with pytest.raises(ValueError, match="match_temperature"):
        UncertaintyConfig(match_temperature=-1.0)
