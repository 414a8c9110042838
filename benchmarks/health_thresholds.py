"""Choose the health thresholds offline: replay the health rules (simimap.health.classify) over the evidence that
finished runs recorded (each method's estimate_health.csv) with candidate HealthConfigs, and score each against the
truth (estimate.tum vs groundtruth.tum): precision / recall of "lost" for error > 5 m and of "not ok" for error
> 3 m, pooled over the runs, per method. Only the rules' thresholds and the hysteresis can change here; the
evidence's windows and probe offset are those the runs used.

    python benchmarks/health_thresholds.py results/reliability            # every run folder under it
    python benchmarks/health_thresholds.py results/reliability --set odom_spread_k=2 --set recover_s=5
    python benchmarks/health_thresholds.py results/reliability --temperature simimappose=0.02 --map-ce90-m 2.40

`--temperature METHOD=T` replays that method's runs as if it had stated its covariance at match temperature T
(simimap.uncertainty): the odometry-disagreement rule's allowance scales the stated spread, the only rule it
enters (benchmarks/covariance_calibration.py rebuilds the stated covariance from the evidence).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

# name -> HealthConfig changes tried (on top of the defaults, or of --set)
CANDIDATES: dict[str, dict[str, Any]] = {
    "default": {},
    "no_ncc_rules": {"degraded_min_contrast": None, "degraded_min_uniqueness": None, "degraded_max_ncc_deficit": None},
    "contrast_0.03": {"degraded_min_contrast": 0.03},
    "uniqueness_0": {"degraded_min_uniqueness": 0.0},
    "odom_lost_3": {"lost_odom_disagree_m": 3.0},
    "odom_lost_6": {"lost_odom_disagree_m": 6.0},
    "odom_k1": {"odom_spread_k": 1.0},
    "odom_k5": {"odom_spread_k": 5.0},
    "odom_k2": {"odom_spread_k": 2.0},
    "odom_k2_lost_2.5": {"odom_spread_k": 2.0, "lost_odom_disagree_m": 2.5, "degraded_odom_disagree_m": 1.5},
    "odom_k2_lost_2.5_recover_20": {"odom_spread_k": 2.0, "lost_odom_disagree_m": 2.5, "degraded_odom_disagree_m": 1.5,
                                    "recover_s": 20.0},
    "path_lost_3": {"lost_path_corr_m": 3.0},
    "path_off": {"lost_path_corr_m": None, "degraded_path_corr_m": None},
    "no_odom_fault": {"degraded_after_odom_fault_s": None},
    "no_frame_gap": {"lost_frame_gap_s": None},
    "recover_5": {"recover_s": 5.0},
    "recover_20": {"recover_s": 20.0},
    "degraded_lost_100m": {"lost_after_degraded_m": 100.0},
    "degraded_lost_600m": {"lost_after_degraded_m": 600.0},
    "no_start": {"lost_start_excess_m": None},
    "start_1m": {"lost_start_excess_m": 1.0},
    "start_2m": {"lost_start_excess_m": 2.0},
    "start_3m": {"lost_start_excess_m": 3.0},
    "wide_0.15": {"lost_wide_gain": 0.15},
    "wide_0.2": {"lost_wide_gain": 0.2},
    "wide_off": {"lost_wide_gain": None},
}


# an older run without the start check's columns gets them rebuilt from its trajectories with this allowance: the
# default start radius (ParticleFilterConfig.init_radius_m, 5 m) plus the field map's stated CE90 (2.40 m)
START_ALLOWANCE_M = 5.0 + 2.3993


def _start_columns(d: Path, t_s: np.ndarray, drift_m: np.ndarray, start_allowance_m: float) -> dict[str, np.ndarray]:
    """The start check's evidence (simimap.start_check, the same code the methods run) rebuilt from a finished
    run's estimate.tum and the odometry's path (the check is unchanged by a rigid move of the odometry frame): the
    odometry method's estimate.tum beside it when the run has one (the composed increments), else odometry.tum
    (written before session 14 it carried the start's tilt: simimap.results.odometry_in_map). The composed
    increments are not the odometry's own poses to the bit (its tilt estimate turns them as it settles): on
    session 14's runs the rebuilt excess is within 0.3 m of the recorded one."""
    from simimap.health import HealthConfig
    from simimap.start_check import StartCheck
    from simimap.trajectory import read_tum
    from simimap.types import Pose2

    cfg = HealthConfig()
    composed = d.parent / "odometry" / "estimate.tum"
    est = read_tum(d / "estimate.tum").xy_yaw()
    odo = read_tum(composed if composed.exists() else d / "odometry.tum").xy_yaw()
    n = min(len(t_s), len(est), len(odo))
    check = StartCheck(cfg.start_heading_window_s, start_allowance_m, cfg.odometry_drift_fraction)
    disagree = np.full(len(t_s), np.nan)
    for i in range(n):
        disagree[i] = check.disagreement_m(float(t_s[i]), Pose2(*est[i]), Pose2(*odo[i]))
    return {"start_disagree_m": disagree, "start_excess_m": check.excess_m(disagree, np.asarray(drift_m))}


def load_runs(root: Path, start_allowance_m: float = START_ALLOWANCE_M) -> list[dict[str, Any]]:
    """Every method folder under `root` with a health file: its evidence rows, the limits it ran with and errors
    (`start_allowance_m`: for runs older than the start check, see _start_columns)."""
    from simimap.health import EVIDENCE_FIELDS, HealthEvidence
    from simimap.metrics import position_errors
    from simimap.results import HEALTH_FILE, read_health_csv
    from simimap.trajectory import read_tum

    runs = []
    for f in sorted(root.rglob(HEALTH_FILE)):
        d = f.parent
        t, health, cols = read_health_csv(f)
        if "std_m" not in cols or not np.isfinite(cols["std_m"]).any():
            continue  # a method without evidence (odometry)
        err = position_errors(read_tum(d / "estimate.tum").xyz_m, read_tum(d / "groundtruth.tum").xyz_m)
        # a column the run did not record (an older run) is left at the field's default; before the drift
        # distance existed it equalled the odometry's path length (no metre was weighted)
        if "drift_distance_m" not in cols and "odom_distance_m" in cols:
            cols["drift_distance_m"] = cols["odom_distance_m"]
        if "start_excess_m" not in cols and (d / "odometry.tum").exists():
            cols.update(_start_columns(d, t, cols["drift_distance_m"], start_allowance_m))
        ev = [HealthEvidence(t_s=float(t[i]), **{k: float(cols[k][i]) for k in EVIDENCE_FIELDS if k in cols})
              for i in range(len(t))]
        runs.append({"run": d.parent.name, "method": d.name, "dir": d, "evidence": ev, "errors": err,
                     "health": health})
    return runs


def score(runs: list[dict[str, Any]], changes: dict[str, Any], limits: Any) -> dict[str, dict[str, Any]]:
    """Per method: the pooled health_quality of the runs replayed with HealthConfig(**changes)."""
    from simimap.health import HealthConfig, classify
    from simimap.metrics import health_quality

    cfg = HealthConfig(**changes)
    out: dict[str, dict[str, Any]] = {}
    for method in dict.fromkeys(r["method"] for r in runs):
        mine = [r for r in runs if r["method"] == method]
        health = [h.value for r in mine for h in classify(r["evidence"], cfg, limits)]
        out[method] = health_quality(np.concatenate([r["errors"] for r in mine]), health)
    return out


def restate(runs: list[dict[str, Any]], method: str, temperature: float, map_ce90_m: float | None,
            changes: dict[str, Any]) -> None:
    """In place: `method`'s runs get the odometry-disagreement excess they would have recorded at this match
    temperature (covariance_calibration.restated_odom_excess)."""
    import dataclasses

    from covariance_calibration import restated_odom_excess

    from simimap.geo import ce90_variance_m2
    from simimap.health import HealthConfig
    from simimap.trajectory import read_tum

    cfg = HealthConfig(**changes)
    for r in runs:
        if r["method"] != method:
            continue
        r["yaw_rad"] = read_tum(r["dir"] / "estimate.tum").yaw_rad()
        excess = restated_odom_excess(r, temperature, ce90_variance_m2(map_ce90_m), cfg.probe_offset_m,
                                      cfg.odom_spread_k, cfg.motion_window_s)
        r["evidence"] = [dataclasses.replace(ev, odom_excess_m=float(x)) for ev, x in zip(r["evidence"], excess,
                                                                                           strict=True)]


def _f(v: Any) -> str:
    return "-" if v is None else f"{v:.2f}"


def main(argv: list[str] | None = None) -> int:
    from simimap.health import SpreadLimits
    from simimap.methods import MethodConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("root", type=Path, help="folder holding finished runs (searched for estimate_health.csv)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="a HealthConfig change for all")
    ap.add_argument("--temperature", action="append", default=[], metavar="METHOD=T",
                    help="replay METHOD's runs with its covariance stated at match temperature T")
    ap.add_argument("--map-ce90-m", type=float, default=None, help="the maps' stated CE90 (m), with --temperature")
    args = ap.parse_args(argv)
    base = {k: json.loads(v) for k, v in (s.split("=", 1) for s in args.set)}
    runs = load_runs(args.root)
    if not runs:
        raise SystemExit(f"no estimate_health.csv with evidence under {args.root}")
    for item in args.temperature:
        method, t = item.split("=", 1)
        restate(runs, method, float(t), args.map_ce90_m, base)
    pf = MethodConfig().particle_filter()
    limits = SpreadLimits(pf.degraded_std_m, pf.lost_std_m, MethodConfig().lost_after_s)
    print(f"{len(runs)} runs ({sorted({r['run'] for r in runs})}); lost P/R for > 5 m, not ok P/R for > 3 m")
    print("| candidate | method | lost P | lost R | not-ok P | not-ok R | frames > 5 m | frames lost |")
    print("|---|---|---|---|---|---|---|---|")
    for name, changes in CANDIDATES.items():
        for method, q in score(runs, {**base, **changes}, limits).items():
            print(f"| {name} | {method} | {_f(q['lost_precision'])} | {_f(q['lost_recall'])} | "
                  f"{_f(q['not_ok_precision'])} | {_f(q['not_ok_recall'])} | {q['frames_over_lost_error']} | "
                  f"{q['frames_lost']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
