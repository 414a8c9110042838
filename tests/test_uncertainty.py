"""The stated covariance (simimap.uncertainty): the Laplace approximation of the NCC peak (its curvature from the
health's probes, simimap.health.peak_curvature), the map's stated error, and nothing else."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simimap.geo import CE90_PER_SIGMA, ce90_variance_m2
from simimap.health import HealthConfig, HealthEvidence, peak_curvature, probe_poses
from simimap.types import Pose2
from simimap.uncertainty import UncertaintyConfig, match_covariance, stated_covariance

OFFSET_M = 3.0
NAN = math.nan


def _probes_of(surface, pose: Pose2) -> tuple[float, np.ndarray]:
    """NCC at the pose and its 8 probes (map frame) of a surface f(xy_map) -> float."""
    probes = probe_poses(pose, OFFSET_M)
    return surface(np.array([pose.x_m, pose.y_m])), np.array([surface(p[:2]) for p in probes])


def _evidence(hxx: float, hxy: float, hyy: float) -> HealthEvidence:
    return HealthEvidence(0.0, 0.1, 0.0, *([NAN] * 9), curvature_xx_per_m2=hxx, curvature_xy_per_m2=hxy,
                          curvature_yy_per_m2=hyy)


def test_peak_curvature_recovers_a_quadratic_in_the_vehicle_frame():
    yaw = math.radians(30.0)
    pose = Pose2(10.0, -4.0, yaw)
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    H_body = np.array([[0.004, 0.001], [0.001, 0.02]])  # flat along the track, steep across
    H_map = rot @ H_body @ rot.T
    c, g = np.array([pose.x_m, pose.y_m]), np.array([0.002, -0.001])
    centre, probes = _probes_of(lambda p: 0.6 + g @ (p - c) - 0.5 * (p - c) @ H_map @ (p - c), pose)
    np.testing.assert_allclose(peak_curvature(centre, probes, OFFSET_M), [0.004, 0.001, 0.02], atol=1e-12)


def test_the_match_covariance_is_temperature_over_curvature_turned_into_the_map_frame():
    T, yaw = 0.01, math.radians(30.0)
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    H_body = np.array([[0.004, 0.001], [0.001, 0.02]])
    cov = match_covariance(_evidence(0.004, 0.001, 0.02), yaw, T, OFFSET_M)
    np.testing.assert_allclose(cov, rot @ (T * np.linalg.inv(H_body)) @ rot.T, rtol=1e-9)


def test_a_flat_or_falling_direction_is_known_to_the_probe_spacing_only():
    cov = match_covariance(_evidence(-0.002, 0.0, 0.02), 0.0, 0.01, OFFSET_M)  # rises along x, falls across
    np.testing.assert_allclose(cov, np.diag([OFFSET_M**2, 0.01 / 0.02]), atol=1e-12)
    np.testing.assert_allclose(match_covariance(_evidence(NAN, NAN, NAN), 0.3, 0.01, OFFSET_M),
                               OFFSET_M**2 * np.eye(2))  # no probes in the window


def test_stated_is_cloud_plus_map_plus_match():
    cloud = np.diag([0.04, 0.09, 1e-4])
    ce90_m = 2.5
    var = ce90_variance_m2(ce90_m)
    assert var == pytest.approx((ce90_m / CE90_PER_SIGMA) ** 2) and ce90_variance_m2(None) == 0.0
    ev = _evidence(0.01, 0.0, 0.02)
    off = stated_covariance(cloud, ev, Pose2(0, 0, 0), 0.0, OFFSET_M, var)
    np.testing.assert_allclose(off, cloud + np.diag([var, var, 0.0]))
    on = stated_covariance(cloud, ev, Pose2(0, 0, 0), 0.01, OFFSET_M, 0.0)
    np.testing.assert_allclose(on, cloud + np.diag([1.0, 0.5, 0.0]), atol=1e-12)


def test_the_window_of_probes_gives_the_evidence_its_curvature():
    from simimap.health import EvidenceTracker, MatchEvidence

    tracker = EvidenceTracker(HealthConfig(probe_offset_m=OFFSET_M, match_window_s=5.0))
    pose = Pose2(0.0, 0.0, 0.0)
    centre, probes = _probes_of(lambda d: 0.6 - 0.5 * d @ np.diag([0.01, 0.03]) @ d, pose)
    tracker.add_match(0.0, MatchEvidence(np.array([centre]), 1.0, centre, probes, 0.5))
    ev = tracker.evidence(1.0, pose, np.eye(3) * 0.01, None, 1.0)
    np.testing.assert_allclose([ev.curvature_xx_per_m2, ev.curvature_xy_per_m2, ev.curvature_yy_per_m2],
                               [0.01, 0.0, 0.03], atol=1e-12)
    later = tracker.evidence(6.5, pose, np.eye(3) * 0.01, None, 6.5)  # the window has forgotten it
    assert math.isnan(later.curvature_xx_per_m2)


def test_bad_temperature_is_a_validation_error():
    with pytest.raises(ValueError, match="match_temperature"):
        UncertaintyConfig(match_temperature=-1.0)


def _peak(c: np.ndarray, h: np.ndarray):
    """An NCC surface with its peak at c and curvature h (map frame)."""
    return lambda p: 0.6 - 0.5 * (p - c) @ h @ (p - c)


def _tracked_run(temperature: float, n: int = 60) -> list[HealthEvidence]:
    """A tracker fed as a method feeds it (the spread it stated the frame before, at this temperature) over a
    drive whose estimate walks away from the odometry, with a probed NCC peak every frame."""
    from simimap.health import EvidenceTracker, MatchEvidence, largest_std_m

    cfg = HealthConfig(probe_offset_m=OFFSET_M, match_window_s=5.0, motion_window_s=3.0)
    tracker, stated_std_m, out = EvidenceTracker(cfg), math.nan, []
    map_var = ce90_variance_m2(2.4)
    for i in range(n):
        t = 0.5 * i
        odom = Pose2(2.0 * t, 0.0, 0.0)
        pose = Pose2(2.0 * t + 0.02 * i**1.5, 0.1 * i, 0.05)  # walks away, faster and faster
        centre, probes = _probes_of(_peak(np.array([pose.x_m, pose.y_m]), np.diag([0.01 + 0.001 * i, 0.03])), pose)
        tracker.add_match(t, MatchEvidence(np.array([centre]), 1.0, centre, probes, 0.5))
        cloud = np.eye(3) * (0.2 + 0.01 * i) ** 2  # isotropic: what the offline rebuild assumes
        ev = tracker.evidence(t, pose, cloud, odom, 0.0, stated_std_m=stated_std_m)
        out.append(ev)
        stated_std_m = largest_std_m(stated_covariance(cloud, ev, pose, temperature, OFFSET_M, map_var))
    return out


def test_the_offline_rebuild_of_the_odometry_rule_matches_a_run_at_each_temperature():
    """benchmarks/health_thresholds.py --temperature replays a method's health at another match temperature from
    its recorded evidence: the rebuilt disagreement excess is the one a run at that temperature records."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from covariance_calibration import restated_odom_excess

    recorded = _tracked_run(0.01)
    run = {"evidence": recorded, "yaw_rad": np.full(len(recorded), 0.05)}
    for t in (0.01, 0.03):
        rebuilt = restated_odom_excess(run, t, ce90_variance_m2(2.4), OFFSET_M, 3.0, 3.0)
        truth = [ev.odom_excess_m for ev in _tracked_run(t)]
        np.testing.assert_allclose(rebuilt, truth, rtol=1e-9, atol=1e-9)
    assert not np.allclose(restated_odom_excess(run, 0.03, ce90_variance_m2(2.4), OFFSET_M, 3.0, 3.0),
                           [ev.odom_excess_m for ev in recorded])  # the temperature matters here
