"""Methods behind one interface, on a synthetic drive along a planned route: they run without touching truth,
OdometryOnly reproduces dead reckoning exactly, and the matching methods beat it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from synthetic_drive import ColourSimilarity, NoTruthFrame, synthetic_drive

from simimap.geo import GeoRaster
from simimap.health import HealthConfig
from simimap.methods import (
    METHOD_PRESETS,
    METHODS,
    ColorMapPose,
    MethodConfig,
    OdometryOnly,
    SimiMapPose,
    make_method,
)
from simimap.metrics import localization_metrics
from simimap.particle_filter import PF_CONFIGS
from simimap.path_matching import PathMatchingConfig
from simimap.types import (
    Health,
    ImuSamples,
    Pose2,
    TruthState,
)


@pytest.fixture(scope="module")
def drive():
    return synthetic_drive(seed=11, frames=70)


def _run(method, start: Pose2, seq, t0: float = 0.0):
    method.reset(start, t0)
    out = [method.step(f, o, b) for f, o, b, _ in seq]
    est = np.array([e.pose.as_array() for e in out])
    gt = np.array([p.as_array() for *_, p in seq])
    return out, localization_metrics(np.array([e.t_s for e in out]), est, gt)


def test_factory_names_and_errors(drive):
    prior, *_ = drive
    assert set(METHODS) == {"simimappose", "colormappose", "odometry"}
    assert isinstance(make_method("odometry", prior), OdometryOnly)
    assert isinstance(make_method("colormappose", prior), ColorMapPose)
    with pytest.raises(ValueError, match="unknown localization method"):
        make_method("fastlio", prior)
    with pytest.raises(RuntimeError, match="reset"):
        OdometryOnly().step(*drive[2][0][:3])


def test_odometry_only_is_dead_reckoning(drive):
    prior, start, seq = drive
    off = Pose2(start.x_m + 2.0, start.y_m - 1.0, start.yaw_rad + 0.01)
    out, m = _run(OdometryOnly(prior), off, seq)
    p = off
    for (_, odom, _, _), e in zip(seq, out, strict=True):
        p = p.compose(odom.delta)
        assert e.pose.as_array() == pytest.approx(p.as_array())
    assert out[-1].cov_xy_yaw[0, 0] > out[0].cov_xy_yaw[0, 0] > 0
    assert m["ate_m"] > 1.5


def test_step_at_reset_time_does_not_apply_the_increment(drive):
    prior, start, seq = drive
    f, o, b, _ = seq[0]
    m = OdometryOnly(prior)
    m.reset(start, o.t_s)
    assert m.step(f, o, b).pose == start


def test_paper_preset_is_the_paper():
    paper = METHOD_PRESETS["paper"]
    assert paper.pf_preset == "paper" and paper.particle_filter() == PF_CONFIGS["paper"]
    assert paper.ncc.zero_mean is False and paper.ncc.method == "fast"


@pytest.mark.parametrize("preset", ["paper", "tuned"])
def test_simimappose_beats_odometry_without_truth(drive, preset):
    prior, start, seq = drive
    off = Pose2(start.x_m + 3.0, start.y_m - 2.0, start.yaw_rad + np.deg2rad(0.7))
    _, m_odo = _run(OdometryOnly(prior), off, seq)
    sim = ColourSimilarity()
    method = SimiMapPose(prior, METHOD_PRESETS[preset].model_copy(update={"seed": 1}), bev_similarity=sim)
    out, m = _run(method, off, seq)
    assert sim.calls == len(seq)
    assert all(e.health in (Health.OK, Health.DEGRADED) for e in out)
    def tail(estimates) -> float:  # mean position error over the last 20 frames (10 m)
        return float(np.mean([np.hypot(e.pose.x_m - p.x_m, e.pose.y_m - p.y_m)
                              for e, (*_, p) in zip(estimates[-20:], seq[-20:], strict=True)]))

    # The tuned filter trusts the odometry's stated covariance (1 cm a step here, less than this odometry's 3 %
    # scale error): it converges within a frame but then lags (1.45 m at the end against the paper's 0.76 m);
    # the bound asks for half the odometry's error at the end, and an ATE well below the odometry's.
    odo_out, _ = _run(OdometryOnly(prior), off, seq)
    assert tail(out) < 0.5 * tail(odo_out) and m["ate_m"] < 0.6 * m_odo["ate_m"], (m, m_odo)
    stages = method.pop_stage_seconds()
    assert {"predict", "similarity", "ncc_pf"} <= set(stages)
    assert method.pop_stage_seconds() == {}


def test_colormappose_runs_and_localizes(drive):
    prior, start, seq = drive
    off = Pose2(start.x_m + 3.0, start.y_m - 2.0, start.yaw_rad)
    _, m_odo = _run(OdometryOnly(prior), off, seq)
    out, m = _run(ColorMapPose(prior, MethodConfig(pf_preset="sharp")), off, seq)
    assert m["ate_m"] < m_odo["ate_m"]


def test_deterministic_given_seed(drive):
    prior, start, seq = drive
    a = _run(SimiMapPose(prior, MethodConfig(seed=3), bev_similarity=ColourSimilarity()), start, seq[:15])[0]
    b = _run(SimiMapPose(prior, MethodConfig(seed=3), bev_similarity=ColourSimilarity()), start, seq[:15])[0]
    assert [e.pose for e in a] == [e.pose for e in b]


def test_stated_covariance_adds_the_maps_stated_accuracy_and_nothing_else(drive):
    prior, start, seq = drive
    ce90_m = 2.5
    declared = dataclasses.replace(prior, satellite=dataclasses.replace(prior.satellite, ce90_m=ce90_m))
    a = _run(ColorMapPose(prior, MethodConfig(seed=3)), start, seq[:15])[0]
    b = _run(ColorMapPose(declared, MethodConfig(seed=3)), start, seq[:15])[0]
    var_m2 = (ce90_m / np.sqrt(2.0 * np.log(10.0))) ** 2  # CE90 = 2.146 sigma per axis
    assert [e.pose for e in a] == [e.pose for e in b]  # the belief is untouched: only what it states grows
    for ea, eb in zip(a, b, strict=True):
        np.testing.assert_allclose(eb.cov_xy_yaw - ea.cov_xy_yaw, np.diag([var_m2, var_m2, 0.0]), atol=1e-12)
    assert [e.health for e in a] == [e.health for e in b]


def test_coarse_scan_initialization(drive):
    """Without GNSS, a dense scan around a poor prior (12 m off) finds the pose before the filter starts."""
    prior, start, seq = drive
    off = Pose2(start.x_m - 9.0, start.y_m + 8.0, start.yaw_rad + np.deg2rad(1.0))
    cfg = MethodConfig(pf_preset="sharp", init_scan_radius_m=15.0, init_scan_yaw_deg=2.0)
    out, _ = _run(SimiMapPose(prior, cfg, bev_similarity=ColourSimilarity()), off, seq[:10])
    p = seq[9][3]
    assert np.hypot(out[-1].pose.x_m - p.x_m, out[-1].pose.y_m - p.y_m) < 1.0


def test_no_bev_means_prediction_only_and_degraded_then_lost(drive):
    prior, start, seq = drive
    cfg = MethodConfig(health=HealthConfig(lost_after_degraded_m=20.0))
    method = SimiMapPose(prior, cfg, bev_similarity=ColourSimilarity())
    method.reset(start, 0.0)
    out = [method.step(f, o, None) for f, o, _, _ in seq]
    hs = [e.health for e in out]
    # no image for 1 s (10 frames) is DEGRADED; 20 m of the odometry's path more on no evidence is LOST
    first, lost = hs.index(Health.DEGRADED), hs.index(Health.LOST)
    assert hs[5] is Health.OK and 9 <= first <= 12 and set(hs[first:lost]) == {Health.DEGRADED}
    assert set(hs[lost:]) == {Health.LOST}
    driven = [e.evidence["odom_distance_m"] for e in out]
    assert driven[lost] - driven[first] >= 20.0 > driven[lost - 1] - driven[first]


def test_map_prior_similarity_is_used(drive):
    prior, start, seq = drive
    blank = GeoRaster(
        np.zeros_like(prior.satellite_similarity.pixels), prior.satellite.canvas, prior.satellite.geo
    )
    method = SimiMapPose(
        dataclasses.replace(prior, satellite_similarity=blank),
        MethodConfig(),
        bev_similarity=ColourSimilarity(),
    )
    method.reset(start, 0.0)
    f, o, b, _ = seq[0]
    method.step(f, o, b)
    assert not method.pf.last_informative  # a blank map gives NCC 0 everywhere: no update


def test_init_from_gnss_when_available(drive):
    """With init_from_gnss, the first fix replaces a bad prior (the paper's initialization with GNSS)."""
    from simimap.types import GnssFix

    prior, start, seq = drive
    f, o, b, p = seq[0]
    lon, lat = prior.satellite.geo.map_to_lonlat(np.array([[p.x_m, p.y_m]]))[0]
    fix = GnssFix(f.t_s, float(lat), float(lon), 0.0, p.yaw_rad, 0.02)
    f = NoTruthFrame(
        f.index, f.t_s, None, (), ImuSamples.empty(), fix, TruthState(f.t_s, np.eye(4), np.zeros(3))
    )
    cfg = MethodConfig(init_from_gnss=True, path_matching=PathMatchingConfig(enabled=False))
    method = OdometryOnly(prior)  # ignores GNSS by design: it is the dead-reckoning baseline
    method.reset(Pose2(p.x_m + 20, p.y_m, p.yaw_rad), 0.0)
    assert method.step(f, o, b).pose.x_m > p.x_m + 10
    method = SimiMapPose(prior, cfg, bev_similarity=ColourSimilarity())
    method.reset(Pose2(p.x_m + 20, p.y_m, p.yaw_rad), 0.0)
    est = method.step(f, o, b)
    assert np.hypot(est.pose.x_m - p.x_m, est.pose.y_m - p.y_m) < 3.0


def test_registry_names_each_method_once_with_its_needs(drive):
    from simimap.methods import ALL_METHODS, METHOD_NAMES, method_spec, select_methods

    assert METHOD_NAMES == ("simimappose", "colormappose", "odometry")
    assert select_methods(ALL_METHODS) == METHOD_NAMES and select_methods("colormappose") == ("colormappose",)
    with pytest.raises(ValueError, match="unknown localization method 'fastlio'"):
        select_methods("fastlio")
    needs = {n: (method_spec(n).needs_bev, method_spec(n).needs_satellite_similarity) for n in METHOD_NAMES}
    assert needs == {"simimappose": (True, True), "colormappose": (True, False), "odometry": (False, False)}
    for name in METHOD_NAMES:
        assert METHODS[name].make is type(make_method(name, drive[0])) and METHODS[name].name == name
