"""Path matching (§III-D-2): recovers a known rotation + translation of a curved path; on a straight segment
it corrects only the cross-track offset; the matcher's schedule and its effect on particles."""

from __future__ import annotations

import numpy as np
import pytest

from simimap.geo import MapCanvas
from simimap.path_matching import (
    PathCorrection,
    PathMatcher,
    PathMatchingConfig,
    align_trajectory,
    observable_motion,
    render_polyline,
)
from simimap.types import Pose2, wrap_angle


def _curvy_route() -> np.ndarray:
    s = np.arange(0.0, 400.0, 1.0)
    return np.column_stack([s, 30.0 * np.sin(s / 40.0) + 10.0 * np.cos(s / 23.0)])


def _rigid(xy: np.ndarray, dyaw: float, center: np.ndarray, t: np.ndarray) -> np.ndarray:
    return PathCorrection(dyaw, center, t, 0, 0, False).apply_xy(xy)


def test_render_uniform_width_white_on_black():
    canvas = MapCanvas.around(np.zeros(2), 100, 0.5)
    img = render_polyline(np.array([[-20.0, 0.25], [20.0, 0.25]]), canvas, 5)  # along a row of pixel centres
    diag = render_polyline(np.array([[-20.0, -20.0], [20.0, 20.0]]), canvas, 5)
    assert diag.sum() / (40 * np.sqrt(2) / 0.5) == pytest.approx(5.0, rel=0.1)  # same width on a diagonal
    assert img.max() == 1.0 and set(np.unique(img)) <= {0.0, 1.0}
    widths = img[:, 20:80].sum(axis=0)
    assert np.all(widths == 5)  # uniform width


def test_recovers_known_rotation_and_translation_of_a_curved_path():
    route = _curvy_route()
    truth = route[100:260]  # 160 m of driving on the route
    rng = np.random.default_rng(0)
    err_yaw, err_t = np.deg2rad(1.2), np.array([3.0, -2.2])
    est = _rigid(truth, err_yaw, truth.mean(0), err_t) + rng.normal(0, 0.1, truth.shape)
    cfg = PathMatchingConfig(window_m=200.0)
    corr = align_trajectory(est, route, cfg)
    assert corr.score_after > corr.score_before
    assert not corr.degenerate
    fixed = corr.apply_xy(est)
    before = np.linalg.norm(est - truth, axis=1).mean()
    after = np.linalg.norm(fixed - truth, axis=1).mean()
    assert before > 3.0 and after < 0.5, (before, after)
    assert corr.dyaw_rad == pytest.approx(-err_yaw, abs=np.deg2rad(0.3))


def test_straight_segment_only_cross_track():
    route = np.column_stack([np.arange(0.0, 300.0, 1.0), np.zeros(300)])  # straight east
    truth = route[100:220]
    est = truth + [6.0, 2.0]  # 6 m along-track (unobservable) and 2 m cross-track
    corr = align_trajectory(est, route, PathMatchingConfig(max_rotation_deg=1.0))
    assert corr.degenerate
    assert corr.t_xy_m[1] == pytest.approx(-2.0, abs=0.3)  # cross-track removed
    assert abs(corr.t_xy_m[0]) < 0.3  # along-track left alone, not guessed


def test_identity_when_already_aligned():
    route = _curvy_route()
    corr = align_trajectory(route[50:200], route, PathMatchingConfig())
    assert abs(corr.dyaw_rad) < np.deg2rad(0.3) and np.linalg.norm(corr.t_xy_m) < 0.3


def test_matcher_interval_and_particle_correction():
    route = _curvy_route()
    cfg = PathMatchingConfig(interval_s=2.0, window_m=120.0, min_window_m=30.0, trajectory_source="estimate")
    pm = PathMatcher(route, cfg)
    got = []
    for i in range(0, 200):  # 0.5 m per 0.1 s step along the route, estimate 2 m north of it
        s = 60.0 + 0.5 * i
        x = s
        y = np.interp(s, route[:, 0], route[:, 1]) + 2.0
        c = pm.update(i * 0.1, Pose2(x, y, 0.0))
        if c is not None:
            got.append((i, c))
            pm.apply_to_history(c)
    assert got, "path matching never corrected a 2 m offset"
    first_i, first = got[0]
    assert first_i % 20 == 0 and first_i * 0.5 >= 30.0  # on the 2 s schedule, after 30 m of trajectory
    assert first.t_xy_m[1] == pytest.approx(-2.0, abs=0.5)
    particles = np.array([[100.0, 5.0, 0.1], [101.0, 6.0, 0.2]])
    moved = first.apply_to_particles(particles)
    np.testing.assert_allclose(moved[:, 2] - particles[:, 2], first.dyaw_rad, atol=1e-12)
    np.testing.assert_allclose(np.diff(moved[:, :2], axis=0), np.diff(particles[:, :2], axis=0), atol=0.05)


def test_bad_inputs():
    with pytest.raises(ValueError, match="planned route"):
        PathMatcher(np.zeros((1, 2)), PathMatchingConfig())
    with pytest.raises(ValueError, match="at least 2"):
        align_trajectory(np.zeros((1, 2)), _curvy_route(), PathMatchingConfig())


def test_odometry_shaped_window():
    """trajectory_source="odometry": the window is the odometry path placed at the current estimate, so a
    jittery estimate history does not matter; only the current estimate's offset is corrected."""
    route = _curvy_route()
    cfg = PathMatchingConfig(interval_s=2.0, window_m=120.0, min_window_m=30.0, trajectory_source="odometry")
    pm = PathMatcher(route, cfg)
    rng = np.random.default_rng(0)
    odom_frame = Pose2(7.0, -3.0, 0.4)  # the odometry frame's origin and heading are arbitrary
    got = None
    for i in range(0, 200):
        s = 60.0 + 0.5 * i
        y = np.interp(s, route[:, 0], route[:, 1])
        y2 = np.interp(s + 0.5, route[:, 0], route[:, 1])
        truth = Pose2(s, y, float(np.arctan2(y2 - y, 0.5)))
        odom = odom_frame.compose(Pose2(0, 0, 0).between(truth))  # truth in the odometry frame (no drift)
        est = Pose2(s + rng.normal(0, 0.5), y + 2.0 + rng.normal(0, 0.5), truth.yaw_rad)  # jittery, 2 m north
        c = pm.update(i * 0.1, est, odom_pose=odom)
        if c is not None:
            got = (est, truth, c)
            break
    assert got is not None
    est, truth, c = got
    fixed = c.apply_to_pose(est)
    before = np.hypot(est.x_m - truth.x_m, est.y_m - truth.y_m)
    assert np.hypot(fixed.x_m - truth.x_m, fixed.y_m - truth.y_m) < min(0.5, 0.5 * before)
    with pytest.raises(ValueError, match="odom_pose"):
        PathMatcher(route, cfg).update(0.0, est)


def test_an_estimate_off_its_route_is_refitted_wider_when_reanchoring():
    """An estimate 12 m off the route and 4 deg off in yaw, beyond the +-8 m / +-2 deg search: every fit is refused
    on the search's edge; with reanchor_route_distance_m the fits search +-25 m / +-5 deg and bring it back, at the
    first fit; with reanchor_min_window_m = 100 once the window is that long (a shorter one searches the wide
    translation with the usual +-2 deg, which the 4 deg lie beyond)."""
    route = _curvy_route()
    dx_m, dy_m, dyaw = 1.0, -12.0, np.deg2rad(4.0)  # the filter's belief: the truth moved by this, in the map frame

    def first_fix(cfg: PathMatchingConfig) -> tuple[Pose2, Pose2, PathCorrection, float] | None:
        pm = PathMatcher(route, cfg)
        for i in range(300):
            s = 60.0 + 0.5 * i
            y, y2 = np.interp([s, s + 0.5], route[:, 0], route[:, 1])
            truth = Pose2(s, y, float(np.arctan2(y2 - y, 0.5)))
            est = Pose2(truth.x_m + dx_m, truth.y_m + dy_m, truth.yaw_rad + dyaw)
            dist = float(np.min(np.hypot(*(route - [est.x_m, est.y_m]).T)))
            c = pm.update(i * 0.1, est, odom_pose=truth, route_distance_m=dist)
            if c is not None:
                return est, truth, c, 0.5 * i  # the window's length (m)
        return None

    base = dict(interval_s=2.0, window_m=120.0, min_window_m=30.0)
    assert PathMatchingConfig().reanchor_route_distance_m == 5.0  # the default
    assert first_fix(PathMatchingConfig(**base, reanchor_route_distance_m=0.0)) is None  # refused on the edge
    assert first_fix(PathMatchingConfig(**base, reanchor_route_distance_m=50.0)) is None  # not that far off
    early = first_fix(PathMatchingConfig(**base, reanchor_route_distance_m=5.0))  # the default: no window guard
    assert early is not None and early[3] < 40.0  # at the first fit, 30 m of window
    got = first_fix(PathMatchingConfig(**base, reanchor_route_distance_m=5.0, reanchor_min_window_m=100.0))
    assert got is not None and 100.0 <= got[3] < 110.0
    est, truth, c, _ = got
    fixed = c.apply_to_pose(est)
    assert np.hypot(est.x_m - truth.x_m, est.y_m - truth.y_m) > 11.0
    # the cross-track error and the yaw go; along these bends the along-track part is only partly observable
    err = np.array([fixed.x_m - truth.x_m, fixed.y_m - truth.y_m])
    heading = np.array([np.cos(truth.yaw_rad), np.sin(truth.yaw_rad)])
    assert np.hypot(*err) < 5.0 and abs(heading[0] * err[1] - heading[1] * err[0]) < 2.0
    assert abs(np.rad2deg(wrap_angle(fixed.yaw_rad - truth.yaw_rad))) < 0.5


def test_the_route_says_nothing_along_a_straight_and_its_error_once_per_correlation_length():
    from simimap.path_matching import route_covariance

    straight = np.column_stack([np.arange(0.0, 150.5, 0.5), np.zeros(301)])  # 150 m east
    cov = route_covariance(straight, straight.mean(axis=0), 0.8, 30.0)
    # across: 0.8 m of error, alike over 2 sqrt(pi) 30 = 106 m, so 150 m of window count 1.41 times
    assert cov[1, 1] == pytest.approx(0.8**2 * 2 * np.sqrt(np.pi) * 30.0 / 150.0, rel=1e-3)
    assert cov[0, 0] > 1e6  # along: nothing
    # the rotation about the window's middle: the lever arm of every metre of it
    assert cov[2, 2] == pytest.approx(0.8**2 * 2 * np.sqrt(np.pi) * 30.0 / (2 * 75.0**3 / 3), rel=1e-2)
    bend = np.vstack([straight, np.column_stack([np.full(150, 150.0), np.arange(1.0, 151.0)])])  # then 150 m north
    both = route_covariance(bend, bend.mean(axis=0), 0.8, 30.0)
    assert both[0, 0] < 1.0 and both[1, 1] < 1.0  # a corner pins both directions


def test_a_route_correction_is_fused_with_the_filter_as_a_kalman_update():
    from simimap.path_matching import fused_with_filter, route_covariance

    straight = np.column_stack([np.arange(0.0, 150.5, 0.5), np.zeros(301)])
    center = straight.mean(axis=0)
    pose = Pose2(75.0, 0.0, 0.0)  # at the window's centre: the rotation does not move it
    exact = PathCorrection(0.0, center, np.array([3.0, 1.0]), 0.5, 0.9, False)
    assert fused_with_filter(exact, pose, np.eye(3)) is exact  # an exact route: the whole correction
    corr = PathCorrection(0.0, center, np.array([3.0, 1.0]), 0.5, 0.9, False,
                          route_covariance(straight, center, 0.8, 30.0))
    r_yy = corr.route_cov[1, 1]
    for p_m2 in (0.04, 1.0, 100.0):
        fused = fused_with_filter(corr, pose, np.diag([p_m2, p_m2, 1e-6]))
        moved = fused.apply_to_pose(pose)
        assert abs(moved.x_m - pose.x_m) < 1e-3  # the straight window cannot move the pose along itself
        assert moved.y_m - pose.y_m == pytest.approx(p_m2 / (p_m2 + r_yy), rel=1e-3)  # across: the Kalman gain
        assert abs(fused.dyaw_rad) < 1e-6
    # at the window's end the rotation's uncertainty (its lever arm) adds to the lateral one: a smaller move
    end = fused_with_filter(corr, Pose2(150.0, 0.0, 0.0), np.diag([1.0, 1.0, 1e-2]))
    assert 0 < end.apply_to_pose(Pose2(150.0, 0.0, 0.0)).y_m < 1.0 / (1.0 + r_yy)


def test_each_metre_of_route_counts_once_over_overlapping_windows():
    """With a stated route error, a fit's information is that of the window's part driven since the previous fit
    (consecutive windows share most of their metres): its covariance grows by the window over the new part."""
    route = _curvy_route()
    cfg = PathMatchingConfig(interval_s=2.0, window_m=120.0, min_window_m=30.0, trajectory_source="odometry",
                             route_error_std_m=0.8)
    pm = PathMatcher(route, cfg)
    fits = []
    for i in range(0, 400):
        s = 60.0 + 0.5 * i
        y = np.interp(s, route[:, 0], route[:, 1])
        y2 = np.interp(s + 0.5, route[:, 0], route[:, 1])
        truth = Pose2(s, y, float(np.arctan2(y2 - y, 0.5)))
        c = pm.update(i * 0.1, Pose2(s, y + 2.0, truth.yaw_rad), odom_pose=truth)
        if c is not None:
            fits.append(c)
    assert len(fits) >= 3 and all(c.route_cov is not None for c in fits)
    from simimap.path_matching import route_covariance

    last = fits[-1]  # 2 s at 5 m/s: 10 m new of the 120 m window
    whole = route_covariance(np.array([[60.0 + 0.5 * k, np.interp(60.0 + 0.5 * k, route[:, 0], route[:, 1])]
                                       for k in range(0, 400)]), last.center_xy_m, 0.8, 30.0)
    assert np.trace(last.route_cov[:2, :2]) > 5 * np.trace(whole[:2, :2])


def test_route_bias_is_how_far_the_route_moves_a_vehicle_that_knows_where_it_is():
    """benchmarks/route_bias.py: path matching on the true path's own windows; an exact route leaves it in place,
    a route drawn 2 m north of the trail moves it 2 m north."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from route_bias import moves_m

    route = _curvy_route()
    s = np.arange(40.0, 360.0, 0.5)
    truth = np.column_stack([s, np.interp(s, route[:, 0], route[:, 1])])
    t = np.arange(len(s)) * 0.1
    cfg = PathMatchingConfig()
    exact = moves_m(truth, t, route, cfg)
    assert len(exact) > 10 and np.abs(exact[:, 1:]).max() < 0.3
    north = moves_m(truth, t, route + [0.0, 2.0], cfg)
    np.testing.assert_allclose(np.median(north[:, 1:], axis=0), [0.0, 2.0], atol=0.3)


def test_observable_motion_drops_what_the_window_cannot_see():
    """A window on one circular arc cannot tell a turn about the arc's centre (a slide along itself): that part of
    a correction is taken out, a radial shift is kept; a straight keeps its cross-track shift and rotation but not
    its along-track shift; a right-angle corner sees every rigid motion."""
    a = np.linspace(0.0, 1.5, 151)
    arc = np.stack([100.0 * np.cos(a), 100.0 * np.sin(a)], axis=1)  # 150 m of a 100 m radius about the origin
    c = arc.mean(axis=0)
    dyaw = np.deg2rad(2.0)
    slide = dyaw * np.array([-c[1], c[0]])  # the turn about the origin, written about c
    t, th, weak = observable_motion(arc, c, slide, dyaw, 0.15)
    assert weak and np.abs(t).max() < 1e-9 and abs(th) < 1e-12
    radial = c / np.linalg.norm(c)
    t, th, _ = observable_motion(arc, c, radial, 0.0, 0.15)
    np.testing.assert_allclose(t, radial, atol=1e-9)
    assert abs(th) < 1e-12

    straight = np.stack([np.linspace(0.0, 150.0, 151), np.zeros(151)], axis=1)
    t, th, weak = observable_motion(straight, straight.mean(axis=0), np.array([2.0, 0.5]), 0.01, 0.15)
    assert weak
    np.testing.assert_allclose([*t, th], [0.0, 0.5, 0.01], atol=1e-9)

    corner = np.concatenate([np.stack([np.zeros(75), np.arange(75.0)], axis=1),
                             np.stack([np.arange(1.0, 76.0), np.full(75, 74.0)], axis=1)])
    t, th, weak = observable_motion(corner, corner.mean(axis=0), np.array([1.0, 0.5]), 0.01, 0.15)
    assert not weak
    np.testing.assert_allclose([*t, th], [1.0, 0.5, 0.01], atol=1e-9)


def test_rigid_degeneracy_keeps_a_fit_from_sliding_along_an_arc():
    """A window on a 100 m radius arc, slid along it (a turn about the arc's centre) and shifted 2 m towards the
    centre: with rigid_degeneracy the fit takes the shift back and leaves the slide, which the arc cannot see
    (without it the fit picks a point of the ridge, 3-4 m along the arc here)."""
    a = np.deg2rad(np.arange(0.0, 150.0, 0.25))
    route = np.stack([100.0 * np.cos(a), 100.0 * np.sin(a)], axis=1)
    window = route[(a > np.deg2rad(40)) & (a < np.deg2rad(120))]
    inward = -window.mean(axis=0) / np.linalg.norm(window.mean(axis=0))
    for slide_deg in (1.5, -1.5):  # 2.6 m along the arc
        slid = _rigid(window, np.deg2rad(slide_deg), np.zeros(2), np.zeros(2))
        moved = slid + 2.0 * inward
        corr = align_trajectory(moved, route, PathMatchingConfig(rigid_degeneracy=True, max_rotation_deg=3.0))
        assert corr.degenerate
        np.testing.assert_allclose(corr.apply_xy(moved), slid, atol=0.3)
