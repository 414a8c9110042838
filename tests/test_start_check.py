"""The start check (simimap.start_check) and its health rule: an estimate where the start and the odometry cannot
have put the vehicle is LOST, whatever frame the odometry runs in."""

import math

import numpy as np
import pytest

from simimap.health import EvidenceTracker, HealthConfig, SpreadLimits, classify
from simimap.path_matching import PathCorrection
from simimap.start_check import StartCheck
from simimap.types import Health, Pose2

LIMITS = SpreadLimits(degraded_std_m=3.0, lost_std_m=8.0, lost_after_s=60.0)
COV = np.diag([0.04, 0.04, 0.0])


def _drive(n: int, speed_m_s: float = 5.0, dt_s: float = 0.1) -> list[Pose2]:
    """A gentle left curve from the origin, heading east: the truth in the map frame."""
    out, p = [], Pose2(0.0, 0.0, 0.0)
    for _ in range(n):
        out.append(p)
        p = p.compose(Pose2(speed_m_s * dt_s, 0.0, 0.002))
    return out


def _in_odometry_frame(truth: list[Pose2]) -> list[Pose2]:
    """The same path in an odometry frame turned 30 deg and moved 100 m from the map frame."""
    frame = Pose2(100.0, -40.0, math.radians(30.0))
    return [frame.compose(p) for p in truth]


def test_an_estimate_on_the_odometry_path_agrees_in_any_odometry_frame():
    truth = _drive(600)
    check = StartCheck(window_s=30.0)
    odom = _in_odometry_frame(truth)
    d = [check.disagreement_m(0.1 * i, p, o) for i, (p, o) in enumerate(zip(truth, odom, strict=True))]
    assert max(d) == pytest.approx(0.0, abs=1e-6)


def test_the_disagreement_is_the_estimate_shift_and_heading_jitter_averages_out():
    """The estimate 6 m north of the truth after 20 s, its heading jittering by +-1 deg frame to frame: the
    disagreement is the 6 m; with a window of one frame the jitter's rotation of 500 m of path adds metres."""
    truth = _drive(1000)
    odom = _in_odometry_frame(truth)
    shifted = [Pose2(p.x_m, p.y_m + min(0.03 * i, 6.0), p.yaw_rad + math.radians(1.0) * (-1) ** i)
               for i, p in enumerate(truth)]
    averaged, single = StartCheck(window_s=30.0), StartCheck(window_s=0.01)
    d30 = [averaged.disagreement_m(0.1 * i, p, o) for i, (p, o) in enumerate(zip(shifted, odom, strict=True))]
    d1 = [single.disagreement_m(0.1 * i, p, o) for i, (p, o) in enumerate(zip(shifted, odom, strict=True))]
    assert d30[-1] == pytest.approx(6.0, abs=0.1)
    assert abs(d1[-1] - 6.0) > 3.0


def test_a_map_offset_beyond_the_allowance_is_lost_and_only_with_the_rule_on():
    """The filter slides onto a map 10 m off (the fault suite's map-offset); allowance 5 m start radius + 2.4 m
    CE90 + 1 % of the distance, margin 1 m: LOST once the slide passes 8.4 m plus the drift's share, until the
    drift's share has grown past the offset."""
    truth = _drive(600)
    odom = _in_odometry_frame(truth)
    est = [Pose2(p.x_m + min(0.05 * i, 10.0), p.y_m, p.yaw_rad) for i, p in enumerate(truth)]

    def run(cfg: HealthConfig) -> tuple[list, list[Health]]:
        tr = EvidenceTracker(cfg, start_allowance_m=5.0 + 2.4)
        ev = [tr.evidence(0.1 * i, p, COV, o, since_image_s=0.0)
              for i, (p, o) in enumerate(zip(est, odom, strict=True))]
        return ev, classify(ev, cfg, LIMITS)

    ev, states = run(HealthConfig(motion_window_s=1.0))  # the short walk-off window: only the start rule sees it
    first = states.index(Health.LOST)
    assert ev[first].start_excess_m > 1.0 >= ev[first - 1].start_excess_m
    assert ev[first].start_disagree_m == pytest.approx(7.4 + 1.0 + 0.01 * ev[first].drift_distance_m, abs=0.06)
    assert states[300] is Health.LOST
    # the allowance grows with the distance: past 160 m (1.6 m of drift) the odometry could have drifted that far,
    # and after recover_s of calm evidence the state is OK again
    assert ev[400].start_excess_m < 1.0 and states[-1] is Health.OK
    _, unchecked = run(HealthConfig(motion_window_s=1.0, lost_start_excess_m=None))
    assert Health.LOST not in unchecked


def test_a_reseeded_filter_starts_again_and_a_displaced_belief_keeps_its_start():
    truth = _drive(300)
    odom = _in_odometry_frame(truth)
    check = StartCheck(window_s=30.0)
    for i in range(100):
        check.disagreement_m(0.1 * i, truth[i], odom[i])
    kidnap = PathCorrection(0.0, np.zeros(2), np.array([20.0, 0.0]), 0.0, 0.0, False)
    check.displace(kidnap)  # the belief moved with its start: the odometry still agrees with it
    moved = kidnap.apply_to_pose(truth[150])
    assert check.disagreement_m(15.0, moved, odom[150]) == pytest.approx(0.0, abs=1e-6)
    assert check.disagreement_m(15.1, truth[151], odom[151]) == pytest.approx(20.0, abs=1e-6)
    check.reanchor()  # a global search re-seeded the filter at the truth
    assert check.disagreement_m(16.0, truth[160], odom[160]) == 0.0
    assert check.disagreement_m(20.0, truth[200], odom[200]) == pytest.approx(0.0, abs=1e-6)


def test_a_path_correction_counts_against_the_start_but_a_displaced_belief_does_not():
    """Both move the estimate 4 m north; a path correction is the method's own doing (evidence against the start),
    a kidnap test's displacement moves everything the method believes, the start too."""
    truth = _drive(200)
    odom = _in_odometry_frame(truth)
    move = PathCorrection(0.0, np.zeros(2), np.array([0.0, 4.0]), 0.0, 1.0, False)
    out = {}
    for how in ("correction", "displace"):
        tr = EvidenceTracker(HealthConfig(), start_allowance_m=7.4)
        for i, (p, o) in enumerate(zip(truth, odom, strict=True)):
            if i == 100:
                tr.add_correction(10.0, move) if how == "correction" else tr.displace(move)
            ev = tr.evidence(0.1 * i, move.apply_to_pose(p) if i >= 100 else p, COV, o, since_image_s=0.0)
        out[how] = ev.start_disagree_m
    assert out["correction"] == pytest.approx(4.0, abs=1e-6)
    assert out["displace"] == pytest.approx(0.0, abs=1e-6)
