"""GnssModel: outages, lat/lon round trip through the georeference, noise statistics, ENU heading."""

from __future__ import annotations

import numpy as np
import pytest

from sim.scenario import GnssConfig, Outage
from sim.sensors.gnss import GnssModel
from simimap.geo import GeoFrame
from simimap.types import Pose2, matrix_from_pose2, wrap_angle

GEO = GeoFrame.from_lonlat(105.9, 38.6, 32648)  # 0.9 deg east of the zone's central meridian


def test_outage_gives_none_inside_start_inclusive_end_exclusive():
    g = GnssModel(GnssConfig(), (Outage(start_s=10.0, end_s=20.0), Outage(start_s=30.0, end_s=31.0)), GEO)
    T = np.eye(4)
    rng = np.random.default_rng(0)
    assert g.measure(9.99, T, rng) is not None
    assert g.measure(10.0, T, rng) is None
    assert g.measure(15.0, T, rng) is None
    assert g.measure(20.0, T, rng) is not None
    assert g.measure(30.5, T, rng) is None


def test_noise_free_fix_round_trips_to_the_true_pose():
    cfg = GnssConfig(horizontal_std_m=0.0, heading_std_deg=0.0)
    g = GnssModel(cfg, (), GEO)
    T = matrix_from_pose2(Pose2(812.3, -455.1, 0.7), z_m=12.5)
    fix = g.measure(3.0, T, np.random.default_rng(0))
    xy = GEO.lonlat_to_map(np.array([fix.lon_deg, fix.lat_deg]))[0]
    np.testing.assert_allclose(xy, [812.3, -455.1], atol=1e-6)
    assert fix.alt_m == 12.5 and fix.t_s == 3.0
    # Heading is true-ENU: it differs from the map yaw by the meridian convergence (~0.56 deg here).
    conv = GEO.grid_convergence_rad(np.array([812.3, -455.1]))[0]
    assert 0.5 < np.rad2deg(conv) < 0.65
    assert abs(wrap_angle(fix.yaw_enu_rad + conv - 0.7)) < 1e-9


def test_noise_statistics_match_config():
    cfg = GnssConfig(horizontal_std_m=0.5, heading_std_deg=2.0)
    g = GnssModel(cfg, (), GEO)
    rng = np.random.default_rng(1)
    T = matrix_from_pose2(Pose2(100.0, 200.0, np.pi - 0.01))  # near the +-pi wrap
    fixes = [g.measure(float(i), T, rng) for i in range(3000)]
    xy = GEO.lonlat_to_map(np.array([[f.lon_deg, f.lat_deg] for f in fixes]))
    err = xy - [100.0, 200.0]
    np.testing.assert_allclose(err.std(axis=0), 0.5, rtol=0.06)
    assert np.abs(err.mean(axis=0)).max() < 0.05
    conv = GEO.grid_convergence_rad(np.array([100.0, 200.0]))[0]
    dyaw = wrap_angle(np.array([f.yaw_enu_rad for f in fixes]) + conv - (np.pi - 0.01))
    assert abs(np.rad2deg(dyaw.std()) - 2.0) < 0.12
    assert all(-np.pi <= f.yaw_enu_rad < np.pi for f in fixes)
    assert all(f.horizontal_std_m == 0.5 for f in fixes)


def test_same_seed_same_fix_and_bad_pose():
    g = GnssModel(GnssConfig(), (), GEO)
    a = g.measure(1.0, np.eye(4), np.random.default_rng(5))
    b = g.measure(1.0, np.eye(4), np.random.default_rng(5))
    assert a == b
    with pytest.raises(ValueError, match="4,4"):
        g.measure(1.0, np.eye(3), np.random.default_rng(0))


def test_a_geo_frame_pickles_without_its_cached_transformers():
    """Sent to a worker process (sim.worker, the camera worker), a GeoFrame leaves its cached pyproj transformers
    behind and converts the same on the other side."""
    import pickle

    g = GeoFrame(32648, 500000.0, 4200000.0)
    xy = np.array([[12.5, -3.0]])
    lonlat = g.map_to_lonlat(xy)
    h = pickle.loads(pickle.dumps(g))
    assert h == g and "_to_lonlat" not in h.__dict__
    np.testing.assert_array_equal(h.map_to_lonlat(xy), lonlat)
