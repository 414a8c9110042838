"""Health from the localizer's own evidence (simimap.health) and its scoring against the truth (simimap.metrics):
the state machine on synthetic evidence sequences, each rule firing, the precision / recall by hand, and a real
replay that writes the new files and keys."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from pydantic import ValidationError

from simimap.health import (
    EVIDENCE_FIELDS,
    EvidenceTracker,
    HealthConfig,
    HealthEvidence,
    HealthStateMachine,
    MatchEvidence,
    SpreadLimits,
    classify,
    probe_poses,
    raw_health,
    rule_levels,
)
from simimap.metrics import detection_scores, health_quality
from simimap.path_matching import PathCorrection
from simimap.types import Health, Pose2

CFG = HealthConfig()
LIMITS = SpreadLimits(degraded_std_m=3.0, lost_std_m=8.0, lost_after_s=5.0)


def _good(t_s: float = 0.0) -> HealthEvidence:
    """Evidence of a healthy, converged filter."""
    return HealthEvidence(t_s=t_s, std_m=0.5, since_image_s=0.0, n_eff_fraction=0.7, ncc_est=0.6, ncc_deficit=0.01,
                          contrast=0.1, uniqueness=0.05, observed_fraction=0.6, odom_disagree_m=0.3,
                          odom_excess_m=-1.2, path_corr_m=0.2)


def test_good_evidence_is_ok_and_unmeasured_evidence_fires_nothing():
    assert raw_health(_good(), CFG, LIMITS) == (Health.OK, "")
    nan = {f: math.nan for f in EVIDENCE_FIELDS if f not in ("t_s", "std_m", "since_image_s")}
    assert raw_health(dataclasses.replace(_good(), **nan), CFG, LIMITS) == (Health.OK, "")


@pytest.mark.parametrize(("change", "rule", "level"), [
    ({"std_m": 4.0}, "spread", Health.DEGRADED),
    ({"std_m": 9.0}, "spread", Health.LOST),
    ({"since_image_s": 2.0}, "no_image", Health.DEGRADED),
    ({"since_image_s": 6.0}, "no_image", Health.LOST),
    ({"contrast": 0.0}, "contrast", Health.DEGRADED),
    ({"uniqueness": -0.2}, "uniqueness", Health.DEGRADED),
    ({"ncc_deficit": 0.3}, "ncc_deficit", Health.DEGRADED),
    ({"observed_fraction": 0.01}, "observed", Health.DEGRADED),
    ({"odom_excess_m": 3.0}, "odom_disagree", Health.DEGRADED),
    ({"odom_excess_m": 9.0}, "odom_disagree", Health.LOST),
    ({"path_corr_m": 3.0}, "path_corr", Health.DEGRADED),
    ({"path_corr_m": 6.0}, "path_corr", Health.LOST),
    ({"since_odom_fault_s": 1.0}, "odom_fault", Health.DEGRADED),
    ({"frame_gap_s": 8.0}, "frame_gap", Health.LOST),
    ({"wide_gain": 0.15}, "wide", Health.LOST),
])
def test_each_rule_fires_alone(change, rule, level):
    ev = dataclasses.replace(_good(), **change)
    assert rule_levels(ev, CFG, LIMITS) == {rule: level}
    assert raw_health(ev, CFG, LIMITS) == (level, rule)


def test_n_eff_rule_fires_when_configured_and_a_rule_can_be_switched_off():
    cfg = HealthConfig(degraded_min_neff_fraction=0.2)
    assert rule_levels(dataclasses.replace(_good(), n_eff_fraction=0.1), cfg, LIMITS) == {"n_eff": Health.DEGRADED}
    off = HealthConfig(lost_path_corr_m=None, degraded_path_corr_m=None)
    assert rule_levels(dataclasses.replace(_good(), path_corr_m=50.0), off, LIMITS) == {}


def test_the_worst_rule_decides():
    ev = dataclasses.replace(_good(), contrast=0.0, path_corr_m=9.0)
    assert raw_health(ev, CFG, LIMITS) == (Health.LOST, "path_corr")


def test_hysteresis_lost_stays_lost_until_the_evidence_is_good_for_recover_s():
    cfg = HealthConfig(recover_s=3.0, clear_s=1.0)
    m = HealthStateMachine(cfg)
    assert m.step(0.0, Health.OK) is Health.OK
    assert m.step(0.1, Health.LOST) is Health.LOST
    assert m.step(0.2, Health.DEGRADED) is Health.LOST  # better evidence, but not good: still lost
    assert m.step(0.3, Health.OK) is Health.LOST
    assert m.step(2.0, Health.OK) is Health.LOST
    assert m.step(2.1, Health.DEGRADED) is Health.LOST  # a relapse restarts the calm period
    assert m.step(2.2, Health.OK) is Health.LOST
    assert m.step(5.1, Health.OK) is Health.LOST
    assert m.step(5.2, Health.OK) is Health.OK  # 3.0 s of good evidence since 2.2
    assert m.step(5.3, Health.DEGRADED) is Health.DEGRADED
    assert m.step(5.4, Health.OK) is Health.DEGRADED
    assert m.step(6.4, Health.OK) is Health.OK  # degraded clears after clear_s
    assert m.step(6.5, Health.LOST) is Health.LOST  # worse at once


def test_degraded_over_too_long_a_drive_is_lost():
    m = HealthStateMachine(HealthConfig(lost_after_degraded_m=20.0, recover_s=1.0))
    # 0.5 m a frame: LOST once 20 m were driven on DEGRADED evidence, however long that took
    states = [m.step(0.1 * i, Health.DEGRADED, 100.0 + 0.5 * i) for i in range(45)]
    assert states[:40] == [Health.DEGRADED] * 40 and states[40:] == [Health.LOST] * 5
    assert m.step(4.6, Health.OK, 123.0) is Health.LOST and m.step(5.6, Health.OK, 123.0) is Health.OK
    assert m.step(5.7, Health.DEGRADED, 123.5) is Health.DEGRADED  # the distance counts again from here
    # standing still on weak evidence drifts nothing: never LOST for it
    still = HealthStateMachine(HealthConfig(lost_after_degraded_m=20.0))
    assert {still.step(0.1 * i, Health.DEGRADED, 50.0) for i in range(1000)} == {Health.DEGRADED}


def test_classify_replays_the_rules_with_hysteresis():
    seq = [dataclasses.replace(_good(0.1 * i), path_corr_m=6.0 if 10 <= i < 12 else 0.0) for i in range(200)]
    out = classify(seq, HealthConfig(recover_s=5.0), LIMITS)
    assert out[:10] == [Health.OK] * 10 and out[10:12] == [Health.LOST] * 2
    assert set(out[12:62]) == {Health.LOST}  # 0.1 s steps: OK again at t >= 1.2 + 5.0
    assert out[63:] == [Health.OK] * (200 - 63)


def test_probe_poses_are_offset_m_around_the_pose_with_its_yaw():
    p = Pose2(10.0, -5.0, 0.3)
    probes = probe_poses(p, 3.0)
    assert probes.shape == (8, 3)
    assert np.hypot(probes[:, 0] - 10.0, probes[:, 1] + 5.0) == pytest.approx(np.full(8, 3.0))
    assert probes[:, 2] == pytest.approx(np.full(8, 0.3))
    assert probes[0, :2] == pytest.approx([10.0 + 3 * np.cos(0.3), -5.0 + 3 * np.sin(0.3)])  # ahead first


def test_tracker_measures_a_filter_walking_away_from_the_odometry():
    """Odometry drives straight east at 1 m/s; the estimate follows it, then starts sliding north at 1 m/s."""
    cfg = HealthConfig(motion_window_s=10.0, odom_spread_k=3.0)
    tr = EvidenceTracker(cfg)
    cov = np.diag([0.25, 0.25, 0.0])  # 0.5 m spread
    out = []
    for i in range(300):
        t = 0.1 * i
        slide = max(t - 15.0, 0.0)
        out.append(tr.evidence(t, Pose2(t, slide, 0.0), cov, Pose2(t, 0.0, 0.0), since_image_s=0.0))
    assert out[140].odom_disagree_m == pytest.approx(0.0, abs=1e-9)
    assert out[140].odom_excess_m == pytest.approx(-1.5)
    assert out[-1].odom_disagree_m == pytest.approx(10.0, rel=0.02)  # over the 10 s window
    assert [e.std_m for e in out[:3]] == pytest.approx([0.5] * 3)
    states = classify(out, cfg, LIMITS)
    assert states[140] is Health.OK and states[-1] is Health.LOST


@pytest.mark.parametrize(("source", "allowed_m"), [("stated", 6.0), ("cloud", 1.5)])
def test_the_walk_off_allowance_is_three_sigma_of_the_stated_or_the_cloud_spread(source, allowed_m):
    """The same 10 m slide; the method states 2 m (1 sigma) while its cloud is 0.5 m: "stated" allows 3 x 2 m."""
    cfg = HealthConfig(motion_window_s=10.0, odom_spread_k=3.0, odom_spread_source=source)
    tr = EvidenceTracker(cfg)
    cov = np.diag([0.25, 0.25, 0.0])
    out = [tr.evidence(0.1 * i, Pose2(0.1 * i, max(0.1 * i - 15.0, 0.0), 0.0), cov, Pose2(0.1 * i, 0.0, 0.0),
                       since_image_s=0.0, stated_std_m=2.0) for i in range(300)]
    assert out[-1].odom_excess_m == pytest.approx(out[-1].odom_disagree_m - allowed_m)
    assert out[-1].std_m == pytest.approx(0.5)  # the spread rule reads the cloud either way


def test_a_path_correction_is_no_walk_off_but_repeated_ones_count():
    """A correction moves the estimate away from the odometry's path: the tracker moves its window with it, so
    the disagreement stays the filter's own; the path rule reads the second-largest correction of the window."""
    tr = EvidenceTracker(HealthConfig(motion_window_s=10.0))
    cov = np.eye(3) * 0.01
    shift = 0.0
    out = []
    for i in range(100):
        t = 0.1 * i
        if i in (30, 60):
            corr = PathCorrection(0.0, np.zeros(2), np.array([0.0, 4.0 if i == 30 else 2.5]), 0.0, 1.0, False)
            tr.add_correction(t, corr)
            shift += corr.t_xy_m[1]
        out.append(tr.evidence(t, Pose2(t, shift, 0.0), cov, Pose2(t, 0.0, 0.0), since_image_s=0.0))
    assert max(e.odom_disagree_m for e in out) == pytest.approx(0.0, abs=1e-9)
    assert out[50].path_corr_m == 0.0  # one correction: a fix
    assert out[70].path_corr_m == pytest.approx(2.5)  # two: the smaller of them


def test_tracker_measures_frame_gaps_and_odometry_faults():
    tr = EvidenceTracker(HealthConfig())
    cov = np.eye(3) * 0.01
    a = tr.evidence(1.0, Pose2(0, 0, 0), cov, None, 0.0)
    b = tr.evidence(9.0, Pose2(0, 0, 0), cov, None, 0.0, odom_health=Health.DEGRADED)
    c = tr.evidence(9.1, Pose2(0, 0, 0), cov, None, 0.0)
    assert (a.frame_gap_s, b.frame_gap_s, c.frame_gap_s) == (0.0, 8.0, pytest.approx(0.1))
    assert a.since_odom_fault_s == math.inf and b.since_odom_fault_s == 0.0
    assert c.since_odom_fault_s == pytest.approx(0.1)


def test_a_metre_on_a_faulty_odometry_counts_as_factor_metres_towards_lost():
    """The odometry drives east at 5 m/s; from 2 s on it calls every frame DEGRADED: its drift distance grows
    degraded_odom_distance_factor times as fast as its path, and the state machine reads the drift distance."""
    cfg = HealthConfig(lost_after_degraded_m=50.0, degraded_odom_distance_factor=5.0)
    tr = EvidenceTracker(cfg)
    cov = np.eye(3) * 0.01
    out = [tr.evidence(0.1 * i, Pose2(0.5 * i, 0.0, 0.0), cov, Pose2(0.5 * i, 0.0, 0.0), 0.0,
                       odom_health=Health.OK if i < 20 else Health.DEGRADED) for i in range(60)]
    assert out[20].odom_distance_m == pytest.approx(10.0) and out[20].drift_distance_m == pytest.approx(12.0)
    assert out[-1].odom_distance_m == pytest.approx(29.5)
    assert out[-1].drift_distance_m == pytest.approx(9.5 + 5.0 * 20.0)
    states = classify(out, cfg, LIMITS)  # odom_fault makes every frame from 2 s DEGRADED
    lost = states.index(Health.LOST)
    assert set(states[20:lost]) == {Health.DEGRADED}
    assert out[lost].drift_distance_m - out[20].drift_distance_m >= 50.0
    assert out[lost - 1].drift_distance_m - out[20].drift_distance_m < 50.0
    assert out[lost].odom_distance_m - out[20].odom_distance_m == pytest.approx(10.0)  # 50 m / 5


def test_tracker_windows_the_match_evidence():
    tr = EvidenceTracker(HealthConfig(match_window_s=1.0))
    cov = np.eye(3) * 0.01
    for i in range(20):
        ncc_est = 0.8 if i < 10 else 0.4
        tr.add_match(0.1 * i, MatchEvidence(np.array([0.2, ncc_est + 0.05]), 0.6, ncc_est, np.full(8, 0.3), 0.5))
    ev = tr.evidence(1.95, Pose2(0, 0, 0), cov, None, 0.0)
    assert ev.ncc_est == pytest.approx(0.4)  # the window holds only the last second
    assert ev.contrast == pytest.approx(0.1) and ev.uniqueness == pytest.approx(0.1)
    assert ev.ncc_deficit == pytest.approx(0.05) and ev.n_eff_fraction == pytest.approx(0.6)
    assert math.isnan(ev.odom_disagree_m)


def test_config_rejects_unknown_keys():
    with pytest.raises(ValidationError, match="lost_thresh"):
        HealthConfig(lost_thresh=3.0)


def test_detection_scores_by_hand():
    flagged = np.array([1, 1, 0, 0, 1, 0], bool)
    truth = np.array([1, 0, 1, 0, 1, 1], bool)
    assert detection_scores(flagged, truth) == (pytest.approx(2 / 3), pytest.approx(2 / 4))
    assert detection_scores(np.zeros(3, bool), np.ones(3, bool)) == (None, 0.0)
    assert detection_scores(np.ones(3, bool), np.zeros(3, bool)) == (0.0, None)


def test_health_quality_by_hand():
    err = np.array([0.5, 4.0, 6.0, 7.0, 2.0, 8.0])
    health = ["ok", "degraded", "lost", "ok", "lost", "degraded"]
    q = health_quality(err, health)
    # lost: frames 2, 4; error > 5 m: frames 2, 3, 5 -> precision 1/2, recall 1/3
    assert q["lost_precision"] == pytest.approx(0.5) and q["lost_recall"] == pytest.approx(1 / 3)
    # not ok: frames 1, 2, 4, 5; error > 3 m: 1, 2, 3, 5 -> precision 3/4, recall 3/4
    assert q["not_ok_precision"] == pytest.approx(0.75) and q["not_ok_recall"] == pytest.approx(0.75)
    assert (q["frames_over_lost_error"], q["frames_lost"], q["frames_not_ok"]) == (3, 2, 4)
    with pytest.raises(ValueError, match="unknown health"):
        health_quality(err, ["ok"] * 5 + ["fine"])


def test_a_replay_writes_the_health_file_and_its_quality(tiny_log, tmp_path):
    """A real (short) run of every method: estimate_health.csv per frame and metrics.json's health_quality,
    consistent with each other and with the errors."""
    from simimap.metrics import position_errors
    from simimap.results import HEALTH_FILE, MethodMetrics, read_health_csv
    from simimap.trajectory import read_tum
    from testbed.cli import main

    out = tmp_path / "o"
    assert main(["replay", str(tiny_log), "--method", "all", "--out", str(out), "--cache-dir",
                 str(tmp_path / "cache")]) == 0
    for method in ("simimappose", "colormappose", "odometry"):
        d = out / method
        m = MethodMetrics.read(d)
        doc = json.loads((d / "metrics.json").read_text())
        assert m.health_quality is not None and "health_quality" in doc
        t, health, cols = read_health_csv(d / HEALTH_FILE)
        assert len(t) == len(health) == m.frames
        err = position_errors(read_tum(d / "estimate.tum").xyz_m, read_tum(d / "groundtruth.tum").xyz_m)
        assert m.health_quality.model_dump() == health_quality(err, health)
        assert m.health_fraction.lost == pytest.approx(np.mean([h == "lost" for h in health]))
        if method != "odometry":
            assert np.isfinite(cols["std_m"]).all() and np.isfinite(cols["odom_disagree_m"]).all()
            assert "health" in m.stage_ms  # (6 frames: too few for an image update, so no probes yet)


def test_route_within_agrees_with_the_distance():
    from simimap.health import RouteDistance

    route = RouteDistance(np.array([[0.0, 0.0], [50.0, 0.0], [50.0, 40.0]]))
    xy = np.random.default_rng(3).uniform(-20.0, 70.0, (2000, 2))
    assert np.array_equal(route.within(xy, 8.0), route.of_xy(xy) <= 8.0)
    assert not RouteDistance(np.zeros((0, 2))).within(xy, 8.0).any()
