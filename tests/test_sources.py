"""The app layer's frame sources: where a replay's initial error comes from (typed, explicit), and the initial
pose it gives."""

from __future__ import annotations

import numpy as np
import pytest

from simimap.geo import GeoFrame, gnss_pose_map
from simimap.logio import LogError, write_log
from simimap.types import Frame, GnssFix, ImuSamples, LidarModel, Pose2, SensorRig
from testbed.initial import InitialError, start_pose
from testbed.sources import LogSource

GEO = GeoFrame(32648, 500000.0, 4270000.0)


def _rig() -> SensorRig:
    return SensorRig(LidarModel(np.eye(4), 16, 64, 10.0, 100.0, 1.0), (), np.eye(4), 200.0)


def _scenario_meta(**init) -> dict:
    """A simulated log's metadata, as sim/log.py writes it (a scenario has many more keys; they are ignored)."""
    return {"scenario": {"name": "trail_7", "seed": 7, "drive": {"time_of_day": "night", "season": "winter"},
                         "init": init}, "seed": 7}


def _fix_frame() -> tuple[Frame, Pose2]:
    """A frame with a GNSS fix at map (12.5, -3.25), and the fix's map pose."""
    xy = np.array([[12.5, -3.25]])
    lon, lat = GEO.map_to_lonlat(xy)[0]
    fix = GnssFix(0.1, float(lat), float(lon), 100.0, 0.3, 0.02)
    return Frame(0, 0.1, None, (), ImuSamples.empty(), fix), gnss_pose_map(fix, GEO)


def test_a_real_log_starts_at_its_first_fix(tmp_path):
    path = write_log(tmp_path / "field_drive", _rig(), [], {"vehicle": "husky"})
    src = LogSource(path)
    assert src.initial_error == InitialError.none()
    assert src.scene == "field_drive" and src.night is False and src.describe() == {"log": str(path)}
    frame, fix_pose = _fix_frame()
    start = start_pose(frame, GEO, src.initial_error)
    assert start.prior_map == fix_pose and start.fix_map == fix_pose and start.fix_z_m == 100.0
    assert fix_pose.as_array()[:2] == pytest.approx([12.5, -3.25], abs=1e-6)


def test_a_simulated_log_replays_with_its_scenarios_initial_error(tmp_path):
    path = write_log(tmp_path / "sim_log", _rig(), [], _scenario_meta(position_error_m=4.0, yaw_error_deg=2.0))
    src = LogSource(path)
    assert src.initial_error == InitialError(position_error_m=4.0, yaw_error_deg=2.0, seed=7)
    assert src.scene == "trail_7" and src.night is True
    frame, fix_pose = _fix_frame()
    start = start_pose(frame, GEO, src.initial_error)
    prior = start.prior_map
    assert np.hypot(prior.x_m - fix_pose.x_m, prior.y_m - fix_pose.y_m) == pytest.approx(4.0, abs=1e-6)
    assert abs(prior.yaw_rad - fix_pose.yaw_rad) == pytest.approx(np.deg2rad(2.0))
    assert start.fix_map == fix_pose  # dead reckoning starts at the fix itself, the error is the prior's only
    assert start_pose(frame, GEO, src.initial_error) == start  # the same seed, the same start


def test_a_simulated_log_without_its_initial_error_is_an_error(tmp_path):
    """No silent default: a scenario without [init] would otherwise replay from a different start."""
    path = write_log(tmp_path / "broken", _rig(), [], _scenario_meta(position_error_m=4.0))
    with pytest.raises(LogError, match="yaw_error_deg"):
        LogSource(path)


def test_start_pose_needs_a_fix_or_truth():
    with pytest.raises(ValueError, match="neither a GNSS fix nor truth"):
        start_pose(Frame(0, 0.0, None, (), ImuSamples.empty(), None), GEO, InitialError.none())


def test_realism_override_switches_the_whole_profile():
    from testbed.cli import build_parser
    from testbed.sources import ScenarioOverrides, load_scenario

    ideal = load_scenario("smoke", ScenarioOverrides(realism="ideal"))
    assert ideal.realism.is_ideal and ideal.ground_vegetation is False
    field = load_scenario("smoke")
    assert not field.realism.is_ideal and field.ground_vegetation is True
    args = build_parser().parse_args(["run", "smoke", "--realism", "ideal", "--out", "x"])
    assert args.realism == "ideal"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "smoke", "--realism", "exact", "--out", "x"])


def test_a_recorded_map_states_its_accuracy_and_the_user_can_restate_it(tiny_log):
    from sim.realism.config import RealismConfig
    from sim.realism.georegistration import stated_ce90_m

    satellite, _ = LogSource(tiny_log).map_prior()  # smoke, field profile: a misregistered map
    expected = stated_ce90_m(RealismConfig().map_realism.georegistration, satellite.canvas)
    assert expected is not None and satellite.ce90_m == pytest.approx(expected)
    restated, _ = LogSource(tiny_log, map_ce90_m=4.0).map_prior()  # --map-ce90-m
    assert restated.ce90_m == 4.0 and np.array_equal(restated.pixels, satellite.pixels)
