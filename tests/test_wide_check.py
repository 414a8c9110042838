"""The wide check (simimap.wide_check): over a window of BEVs, a place metres from the estimate that matches better
is found, with its map-frame offset, and an estimate at the right place has nothing far that beats it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_drive import ColourSimilarity, synthetic_drive

from simimap.health import RouteDistance
from simimap.types import Pose2
from simimap.wide_check import WideCheck, WideCheckConfig


@pytest.fixture(scope="module")
def drive():
    return synthetic_drive(seed=5, frames=150)


def _checked(drive, truth_minus_estimate: tuple[float, float], frames: range, cfg: WideCheckConfig | None = None):
    """A WideCheck fed the drive's BEVs with the estimate displaced from the truth by -truth_minus_estimate."""
    prior, _, seq = drive
    wide, similarity = WideCheck(cfg or WideCheckConfig()), ColourSimilarity()
    dx, dy = truth_minus_estimate
    for i in frames:
        _, _, bev, truth = seq[i]
        if wide.due(bev.t_s):
            estimate = Pose2(truth.x_m - dx, truth.y_m - dy, truth.yaw_rad)  # the BEV is centred on the vehicle
            wide.add(bev.t_s, prior.satellite_similarity, similarity.update(bev, np.zeros((1, 2))), bev.observed,
                     bev.m_per_px, estimate, Pose2(0.0, 0.0, 0.0), True)
    return wide, seq[frames[-1]][2].t_s


def test_a_displaced_estimate_sees_the_true_place_beat_it(drive):
    wide, t_s = _checked(drive, (12.0, -9.0), range(20, 150))
    gain, dx, dy = wide.gain(t_s)
    assert gain > 0.1
    assert math.hypot(dx - 12.0, dy + 9.0) <= 0.6  # the offset to the truth, on the 0.4 m grid


def test_the_right_estimate_has_nothing_far_that_beats_it(drive):
    wide, t_s = _checked(drive, (0.0, 0.0), range(20, 150))
    gain, dx, dy = wide.gain(t_s)
    assert gain < 0.0 and math.hypot(dx, dy) >= WideCheckConfig().min_offset_m


def test_no_gain_before_enough_surfaces_nor_after_the_window(drive):
    cfg = WideCheckConfig(min_surfaces=10, every_s=0.5)
    wide, t_s = _checked(drive, (12.0, -9.0), range(20, 60), cfg)  # 4 s: 8 surfaces
    assert math.isnan(wide.gain(t_s)[0])
    wide, t_s = _checked(drive, (12.0, -9.0), range(20, 150), cfg)
    assert math.isfinite(wide.gain(t_s)[0]) and math.isnan(wide.gain(t_s + cfg.window_s + 0.1)[0])
    assert not WideCheck(WideCheckConfig(radius_m=0.0)).due(0.0)


def test_only_places_near_the_route_are_candidates(drive):
    """The vehicle drives its route: with a route that runs along the displaced estimates (20 m north of the
    truth, at least 12 m across this route's slopes: beyond the 8 m corridor), the true place is no candidate, and
    what is found instead matches worse."""
    prior, _, seq = drive
    route = np.array([[p.x_m, p.y_m + 20.0] for *_, p in seq])
    assert RouteDistance(route).of_xy(np.array([[p.x_m, p.y_m] for *_, p in seq[20:150]])).min() > 8.0
    wide, similarity = WideCheck(WideCheckConfig(), RouteDistance(route)), ColourSimilarity()
    for i in range(20, 150):
        _, _, bev, truth = seq[i]
        if wide.due(bev.t_s):
            estimate = Pose2(truth.x_m, truth.y_m + 20.0, truth.yaw_rad)
            wide.add(bev.t_s, prior.satellite_similarity, similarity.update(bev, np.zeros((1, 2))), bev.observed,
                     bev.m_per_px, estimate, Pose2(0.0, 0.0, 0.0), True)
    gain, dx, dy = wide.gain(seq[149][2].t_s)
    unrestricted, *_ = _checked(drive, (0.0, -20.0), range(20, 150))[0].gain(seq[149][2].t_s)
    assert math.hypot(dx, dy + 20.0) > 5.0 and gain < unrestricted - 0.2
