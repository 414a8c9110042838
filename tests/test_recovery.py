"""Recovery when lost (simimap.recovery, issue 16 item 4): the dense search finds the pose, the re-seeding splits the
particles among its peaks, and on a synthetic drive a kidnapped or badly started SimiMapPose finds the map again by
its own evidence, where the same method without recovery stays lost."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_drive import ColourSimilarity, synthetic_drive

from simimap.health import HealthConfig
from simimap.methods import MethodConfig, OdometryOnly, SimiMapPose
from simimap.particle_filter import PF_CONFIGS, ParticleSet
from simimap.path_matching import PathCorrection, PathMatchingConfig
from simimap.recovery import DeadReckoning, RecoveryConfig, dense_peaks, seed_particles
from simimap.types import Health, Pose2


@pytest.fixture(scope="module")
def drive():
    return synthetic_drive(seed=11, frames=260)


def _errors_m(out, seq) -> np.ndarray:
    return np.array([np.hypot(e.pose.x_m - p.x_m, e.pose.y_m - p.y_m) for e, (*_, p) in zip(out, seq, strict=True)])


def test_dense_peaks_finds_the_pose_and_keeps_peaks_apart(drive):
    prior, _, seq = drive
    _, _, bev, truth = seq[40]
    image = ColourSimilarity().update(bev, np.zeros((1, 2)))
    centre = Pose2(truth.x_m + 12.0, truth.y_m - 9.0, truth.yaw_rad + np.deg2rad(4.0))
    peaks, ncc = dense_peaks(prior.satellite_similarity, image, bev.observed, centre, 20.0, 6.0, 1.0, bev.m_per_px,
                             True, 5, 4.0)
    assert len(peaks) == 5 and np.all(np.diff(ncc) <= 0)  # best first
    assert np.hypot(peaks[0, 0] - truth.x_m, peaks[0, 1] - truth.y_m) < 0.5
    assert abs(np.rad2deg(peaks[0, 2] - truth.yaw_rad)) <= 1.0
    d = np.hypot(*(peaks[:, None, :2] - peaks[None, :, :2]).transpose(2, 0, 1))
    assert d[np.triu_indices(5, 1)].min() >= 4.0
    assert np.all(np.hypot(peaks[:, 0] - centre.x_m, peaks[:, 1] - centre.y_m) <= 20.0)


def test_dense_peaks_keeps_only_the_allowed_positions(drive):
    """A corridor (here: the half-plane east of the truth) removes every candidate outside it, the truth's too."""
    prior, _, seq = drive
    _, _, bev, truth = seq[40]
    image = ColourSimilarity().update(bev, np.zeros((1, 2)))
    centre = Pose2(truth.x_m, truth.y_m, truth.yaw_rad)
    args = (prior.satellite_similarity, image, bev.observed, centre, 20.0, 3.0, 1.0, bev.m_per_px, True, 5, 4.0)
    peaks, _ = dense_peaks(*args, allowed=lambda xy: xy[:, 0] > truth.x_m + 2.0)
    assert len(peaks) > 0 and np.all(peaks[:, 0] > truth.x_m + 2.0)
    none, ncc = dense_peaks(*args, allowed=lambda xy: np.zeros(len(xy), bool))
    assert none.shape == (0, 3) and ncc.shape == (0,)


def test_seed_particles_splits_evenly_within_the_seed_disc():
    peaks = np.array([[0.0, 0.0, 0.0], [30.0, 0.0, 1.0], [0.0, 30.0, -1.0]])
    cfg = RecoveryConfig(seed_radius_m=1.0, seed_yaw_deg=2.0)
    p = seed_particles(peaks, 100, cfg, PF_CONFIGS["sharp"], np.random.default_rng(0))
    assert p.shape == (100, 3)
    nearest = np.argmin(np.hypot(*(p[:, None, :2] - peaks[None, :, :2]).transpose(2, 0, 1)), axis=1)
    assert np.bincount(nearest).tolist() == [34, 33, 33]
    assert np.all(np.hypot(*(p[:, :2] - peaks[nearest, :2]).T) <= 1.0)
    assert np.all(np.abs(np.rad2deg(p[:, 2] - peaks[nearest, 2])) <= 2.0 + 1e-9)


def test_seed_particles_keeps_a_share_of_the_current_cloud():
    """keep_fraction of the particles are drawn from the current cloud by weight (here all weight on one)."""
    peaks = np.array([[0.0, 0.0, 0.0], [30.0, 0.0, 1.0]])
    cloud = np.array([[100.0, 100.0, 0.5], [200.0, 200.0, 0.0]])
    current = ParticleSet(cloud, np.array([1.0, 0.0]))
    p = seed_particles(peaks, 100, RecoveryConfig(keep_fraction=0.4), PF_CONFIGS["sharp"], np.random.default_rng(0),
                       current)
    assert p.shape == (100, 3)
    assert np.sum(np.all(p == cloud[0], axis=1)) == 40 and not np.any(np.all(p == cloud[1], axis=1))
    assert np.sum(np.hypot(p[:, 0], p[:, 1]) <= 1.0) == 30


def test_dead_reckoning_follows_the_odometry_from_the_last_ok_estimate():
    dr = DeadReckoning(Pose2(5.0, 5.0, 0.0), 0.0)
    odo0 = Pose2(100.0, 0.0, np.pi / 2)
    dr.update(0.1, Pose2(6.0, 5.0, 0.0), odo0, ok=False)  # not OK: the start stays the anchor
    assert dr.pose(odo0) == Pose2(5.0, 5.0, 0.0)
    dr.update(1.0, Pose2(10.0, 0.0, 0.0), odo0, ok=True)
    ahead = odo0.compose(Pose2(3.0, 0.0, 0.2))  # the odometry moved 3 m forward and turned
    p = dr.pose(ahead)
    assert (p.x_m, p.y_m, p.yaw_rad) == pytest.approx((13.0, 0.0, 0.2))
    cfg = RecoveryConfig(radius_m=25.0, growth_m_per_s=0.5, max_radius_m=40.0)
    assert dr.radius_m(11.0, cfg) == pytest.approx(30.0) and dr.radius_m(1000.0, cfg) == 40.0
    dr.displace(PathCorrection(0.0, np.zeros(2), np.array([0.0, 20.0]), 0.0, 0.0, False))
    assert dr.pose(ahead).y_m == pytest.approx(20.0)
    dr.reanchor(12.0, Pose2(50.0, 50.0, 0.0), ahead)  # a re-seeded filter: the next search centres there
    assert dr.pose(ahead) == Pose2(50.0, 50.0, 0.0) and dr.radius_m(12.0, cfg) == 25.0


def _simimap(prior, recovery: bool, seed: int = 1, reanchor: bool = True, **health) -> SimiMapPose:
    path = PathMatchingConfig() if reanchor else PathMatchingConfig(reanchor_route_distance_m=0.0)
    cfg = MethodConfig(seed=seed, recovery=RecoveryConfig(enabled=recovery), health=HealthConfig(**health),
                       path_matching=path)
    return SimiMapPose(prior, cfg, bev_similarity=ColourSimilarity())


def _run_kidnapped(method, start: Pose2, seq, at_frame: int, offset: tuple[float, float, float] | None):
    method.reset(start, 0.0)
    out = []
    for i, (f, o, b, _) in enumerate(seq):
        if offset is not None and i == at_frame:
            method.displace(*offset)
        out.append(method.step(f, o, b))
    return out


def test_a_kidnapped_simimappose_finds_out_and_reconverges(drive):
    """Displaced by 20 m at 6 s: its health goes LOST from its own evidence, the search re-seeds it, and it is
    under 3 m for the last 5 s. Without the search, path matching's re-anchoring (the kidnap put it 12-16 m off
    the route) brings it back under 4 m; without either, and the odometry, it stays about 20 m off."""
    prior, start, seq = drive
    kidnap = (12.0, -16.0, 0.0)  # 20 m
    with_rec = _simimap(prior, recovery=True)
    out = _run_kidnapped(with_rec, start, seq, 60, kidnap)
    err = _errors_m(out, seq)
    assert err[:60].max() < 3.0  # converged before the kidnap
    assert any(e.health is Health.LOST for e in out[60:])
    reseeded = [t for t, _, moved in with_rec.recoveries if moved]
    assert reseeded and reseeded[0] > 6.0
    assert err[-50:].max() < 3.0, err[::10].round(1)
    reanchored = _simimap(prior, recovery=False)
    err_reanchored = _errors_m(_run_kidnapped(reanchored, start, seq, 60, kidnap), seq)
    assert err_reanchored[-50:].max() < 4.0 and reanchored.recoveries == []
    without = _simimap(prior, recovery=False, reanchor=False)
    err_without = _errors_m(_run_kidnapped(without, start, seq, 60, kidnap), seq)
    assert err_without[-50:].min() > 10.0 and without.recoveries == []
    odo = _errors_m(_run_kidnapped(OdometryOnly(prior), start, seq, 60, kidnap), seq)
    assert odo[-1] > 15.0


def test_a_bad_start_is_recovered(drive):
    """Started 20 m and 20 deg off (the filter's own start spread is 5 m, 3 deg): it finds the map by searching."""
    prior, start, seq = drive
    bad = Pose2(start.x_m - 16.0, start.y_m + 12.0, start.yaw_rad + np.deg2rad(20.0))
    method = _simimap(prior, recovery=True)
    err = _errors_m(_run_kidnapped(method, bad, seq, 0, None), seq)
    assert any(moved for *_, moved in method.recoveries)
    assert err[-50:].max() < 3.0, err[::10].round(1)


def test_a_search_on_a_false_alarm_keeps_a_good_estimate(drive):
    """This drive's odometry has a 3 % scale error, so over 15 s the filter moves 2.3 m unlike it: DEGRADED for a
    health that allows 3 sigma of the cloud only, and, calling 10 m of that LOST, lost while it is 1.5 m off. The
    search that follows must leave it there (its best peak gains nothing on the estimate) or find the same place
    again."""
    prior, start, seq = drive
    method = _simimap(prior, recovery=True, lost_after_degraded_m=10.0, odom_spread_source="cloud")
    err = _errors_m(_run_kidnapped(method, start, seq, 0, None), seq)
    assert method.recoveries and err.max() < 3.0, (method.recoveries, err[::10].round(1))
