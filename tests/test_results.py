"""metrics.json: the typed model reads the files the base commit wrote and writes them byte for byte; the stage
record gives each method the shared stages it uses."""

from __future__ import annotations

import json

import pytest
from pydantic import ValidationError

from simimap.results import SUMMARY_COLUMNS, MethodMetrics
from simimap.timing import StageRecord, StageTimer

# metrics.json of `simimap run smoke --method all` at 780f88c (the last commit before the typed model)
OLD_SIMULATED = """{
  "method": "odometry",
  "scene": "smoke",
  "distance_m": 148.63417376446162,
  "frames": 333,
  "ate_m": 4.6185145694539145,
  "lpe_m": 4.38350713012794,
  "cross_track_abs_mean_m": 4.373367878805387,
  "along_track_abs_mean_m": 1.2111007632203492,
  "yaw_abs_mean_deg": 1.1343660519671748,
  "p95_error_m": 5.959673641710755,
  "max_error_m": 6.134810391149979,
  "within_1m": 0.0,
  "within_3m": 0.009009009009009009,
  "within_5m": 0.6096096096096096,
  "diverged": false,
  "wall_s": 10.762769268998795,
  "realtime_factor": 3.0847079566807833,
  "stage_ms": {
    "odometry": 32.271398207202225,
    "odometry_compose": 0.044187075073947396,
    "odometry_total": 0.049230228229590924
  },
  "health_fraction": {
    "ok": 1.0,
    "degraded": 0.0,
    "lost": 0.0
  },
  "sim_wall_s": 17.826696385000332,
  "prior_wall_s": 5.246231434999913,
  "sim_realtime_factor": 1.8679849188444786,
  "drive_season": "summer",
  "time_of_day": "day",
  "capture_season": "summer",
  "sim_failure": null
}
"""


def _replayed() -> str:
    """The same metrics as a replay writes them: no simulation keys."""
    d = json.loads(OLD_SIMULATED)
    for k in ("sim_wall_s", "prior_wall_s", "sim_realtime_factor", "drive_season", "time_of_day", "capture_season",
              "sim_failure"):
        del d[k]
    return json.dumps(d, indent=2) + "\n"


def test_old_metrics_read_and_write_byte_for_byte(tmp_path):
    (tmp_path / "metrics.json").write_text(OLD_SIMULATED)
    m = MethodMetrics.read(tmp_path)
    assert m.frames == 333 and m.diverged is False and m.simulation.sim_failure is None
    assert m.stage_ms["odometry_compose"] == pytest.approx(0.044187075073947396)
    # every key but health_quality, covariance_quality and map_frame_ate_m, which came later (written for a run
    # scored against the truth, the last for a simulated one)
    later = ("health_quality", "covariance_quality", "map_frame_ate_m")
    assert list(json.loads(OLD_SIMULATED)) == [k for k in MethodMetrics.keys() if k not in later]
    out = tmp_path / "again"
    out.mkdir()
    m.write(out)
    assert (out / "metrics.json").read_text() == OLD_SIMULATED


def test_replayed_metrics_have_no_simulation_keys():
    m = MethodMetrics.model_validate(json.loads(_replayed()))
    assert m.simulation is None
    assert m.to_json() == _replayed()


@pytest.mark.parametrize("edit", ["drop ate_m", "add ate", "drop sim_failure"])
def test_a_file_off_the_contract_is_rejected(edit):
    d = json.loads(OLD_SIMULATED)
    if edit == "drop ate_m":
        del d["ate_m"]
    elif edit == "add ate":
        d["ate"] = 1.0
    else:  # a simulated run's keys come all together
        del d["sim_failure"]
    with pytest.raises(ValidationError):
        MethodMetrics.model_validate(d)


def test_the_model_holds_every_localization_metric_in_order():
    from simimap.metrics import METRIC_KEYS

    assert MethodMetrics.keys()[2:2 + len(METRIC_KEYS)] == list(METRIC_KEYS)


def test_table_columns_are_contract_keys():
    assert all(c in MethodMetrics.keys() for c, _ in SUMMARY_COLUMNS)
    assert MethodMetrics.column("ate_m") == "ate_m"
    with pytest.raises(ValueError, match="not a metrics.json key"):
        MethodMetrics.column("ate")
    with pytest.raises(ValueError, match="not a metrics.json key"):
        MethodMetrics.column("simulation")


def test_stage_timer_sums_in_first_seen_order():
    t = StageTimer()
    t.add("b", 1.0)
    t.add("a", 0.5)
    t.add("b", 2.0)
    with t.stage("c"):
        pass
    s = t.pop()
    assert list(s) == ["b", "a", "c"] and s["b"] == 3.0 and s["a"] == 0.5 and s["c"] >= 0.0
    assert t.pop() == {}
    with pytest.raises(RuntimeError), t.stage("d"):
        raise RuntimeError("a failing stage is still timed")
    assert list(t.seconds()) == ["d"]


def test_stage_record_gives_each_method_the_shared_stages_it_uses():
    rec = StageRecord()
    rec.shared.add_all({"odometry": 3.0, "bev": 1.0})
    rec.method_total.add_all({"simimappose": 5.0, "odometry": 0.25})
    rec.add_method_stages("simimappose", {"predict": 0.5, "similarity": 2.0})
    rec.add_method_stages("simimappose", {"predict": 0.5, "ncc_pf": 2.0})
    rec.add_method_stages("odometry", {"odometry_compose": 0.125})
    stages, wall = rec.of_method("simimappose", uses_bev=True)
    assert stages == {"odometry": 3.0, "bev": 1.0, "predict": 1.0, "similarity": 2.0, "ncc_pf": 2.0,
                      "simimappose_total": 5.0}
    assert list(stages) == ["odometry", "bev", "predict", "similarity", "ncc_pf", "simimappose_total"]
    assert wall == 9.0
    stages, wall = rec.of_method("odometry", uses_bev=False)
    assert list(stages) == ["odometry", "odometry_compose", "odometry_total"] and wall == 3.25


def test_reference_gnss_is_written_and_truth_is_the_absent_default(tmp_path):
    """metrics.json says what the errors are measured against where it is not the truth (a bag or real log scored
    against its GNSS); a file scored against the truth keeps the contract's keys (the byte-for-byte test above)."""
    m = MethodMetrics.model_validate(json.loads(_replayed()))
    assert m.reference == "truth" and "reference" not in json.loads(m.to_json())
    g = m.model_copy(update={"reference": "gnss"})
    d = json.loads(g.to_json())
    assert d["reference"] == "gnss" and list(d)[-1] == "reference"
    g.write(tmp_path)
    assert MethodMetrics.read(tmp_path).reference == "gnss"
    with pytest.raises(ValidationError):
        MethodMetrics.model_validate(json.loads(_replayed()) | {"reference": "odometry"})


def test_ground_truth_interpolates_the_gnss_between_fixes_slower_than_the_lidar():
    """No truth: a frame with a fix is scored against it, one without against the fixes interpolated to its time;
    a frame after the last fix cannot be scored."""
    import numpy as np

    from simimap.geo import GeoFrame
    from simimap.pipeline import RunRecord
    from simimap.results import ground_truth
    from simimap.types import GnssFix

    geo = GeoFrame.from_lonlat(105.9, 38.6, 32648)
    ll = geo.map_to_lonlat(np.array([[0.0, 0.0], [8.0, 4.0]]))
    fixes = [GnssFix(0.0, ll[0, 1], ll[0, 0], 0.0, 0.1, 0.02), GnssFix(0.4, ll[1, 1], ll[1, 0], 0.0, 0.3, 0.02)]
    rec = RunRecord(t_s=[0.0, 0.1, 0.2, 0.3, 0.4], gnss=[fixes[0], None, None, None, fixes[1]], frames=5)
    gt = ground_truth(rec, geo)
    assert gt.reference == "gnss" and gt.z_m is None
    assert np.allclose(gt.xy_yaw[:, :2], [[0, 0], [2, 1], [4, 2], [6, 3], [8, 4]], atol=1e-6)
    conv = float(geo.grid_convergence_rad(np.zeros((1, 2)))[0])  # ENU -> map yaw
    assert gt.xy_yaw[2, 2] == pytest.approx(0.2 + conv, abs=1e-3)
    late = RunRecord(t_s=[0.0, 0.4, 0.5], gnss=[fixes[0], fixes[1], None], frames=3)
    with pytest.raises(ValueError, match="outside the GNSS fixes"):
        ground_truth(late, geo)
    with pytest.raises(ValueError, match="neither truth"):
        ground_truth(RunRecord(t_s=[0.0], gnss=[None], frames=1), geo)
