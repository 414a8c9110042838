"""Choose the stated covariance's one constant offline: the match temperature T of simimap.uncertainty.

The stated covariance does not change the belief, so one run per log and method is enough: from each finished
run's estimate_health.csv (the cloud's spread std_m and the NCC peak's curvature) and estimate.tum (its heading) the
covariance the method would have stated at each temperature is rebuilt, and scored against the truth
(groundtruth.tum) as metrics.json's covariance_quality scores it: the fraction of frames whose true position lies
in the 95 % ellipse, the mean NEES (2 when consistent) and the mean ellipse area. The cloud enters as std_m^2 in
every direction (its largest spread: a slight over-statement; the run itself states the full cloud covariance).

Choose T on TUNING worlds (benchmarks/worlds.py), then check it on the others:

    python benchmarks/covariance_calibration.py RUNS_ROOT [RUNS_ROOT ...] --map-ce90-m 2.40     # a table per T
    python benchmarks/covariance_calibration.py RUNS_ROOT --choose --skip-diverged              # T for 95 %
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

TEMPERATURES = (0.0, 0.002, 0.005, 0.01, 0.015, 0.02, 0.03, 0.05, 0.08, 0.12)


def load(roots: list[Path], skip_diverged: bool = False) -> list[dict[str, Any]]:
    """Each method folder with evidence under the roots: its evidence, heading and error vectors per frame
    (skip_diverged: not the runs whose metrics.json says diverged)."""
    from health_thresholds import load_runs

    from simimap.trajectory import read_tum

    runs = []
    for root in roots:
        for r in load_runs(root):
            if r["run"].startswith("."):  # a run still in progress (bench_variants' partial folder)
                continue
            if skip_diverged and json.loads((r["dir"] / "metrics.json").read_text()).get("diverged"):
                print(f"skipped (diverged): {r['run']}/{r['method']}")
                continue
            est, gt = read_tum(r["dir"] / "estimate.tum"), read_tum(r["dir"] / "groundtruth.tum")
            runs.append(r | {"yaw_rad": est.yaw_rad(), "errors_xy_m": est.xyz_m[:, :2] - gt.xyz_m[:, :2]})
    return runs


def stated(run: dict[str, Any], temperature: float, map_var_m2: float, probe_offset_m: float) -> np.ndarray:
    """(N,2,2) the covariance the run's method states at this temperature (the cloud as std_m^2 I)."""
    from simimap.types import Pose2
    from simimap.uncertainty import stated_covariance

    out = []
    for ev, yaw in zip(run["evidence"], run["yaw_rad"], strict=True):
        cloud = np.diag([ev.std_m**2, ev.std_m**2, 0.0])
        pose = Pose2(0.0, 0.0, float(yaw))
        out.append(stated_covariance(cloud, ev, pose, temperature, probe_offset_m, map_var_m2)[:2, :2])
    return np.array(out)


def restated_odom_excess(run: dict[str, Any], temperature: float, map_var_m2: float, probe_offset_m: float,
                         spread_k: float, window_s: float) -> np.ndarray:
    """(N,) the odometry-disagreement excess (evidence odom_excess_m) the run would have recorded had its method
    stated its covariance at this temperature: the recorded disagreement less spread_k times the stated spread at
    the motion window's first frame (the spread the method stated the frame before it; the first frame: the
    cloud's). Frames without odometry are not told apart from the others (a window may start a frame early)."""
    from simimap.health import largest_std_m

    t_s = np.array([ev.t_s for ev in run["evidence"]])
    disagree_m = np.array([ev.odom_disagree_m for ev in run["evidence"]])
    stated_std_m = np.array([largest_std_m(c) for c in stated(run, temperature, map_var_m2, probe_offset_m)])
    allow_m = np.concatenate([[run["evidence"][0].std_m], stated_std_m[:-1]])
    first = np.searchsorted(t_s, t_s - window_s, side="left")
    return disagree_m - spread_k * allow_m[first]


def quality(runs: list[dict[str, Any]], temperature: float, map_var_m2: float, probe_offset_m: float) -> dict:
    """covariance_quality pooled over the runs."""
    from simimap.metrics import covariance_quality

    errors = np.concatenate([r["errors_xy_m"] for r in runs])
    covs = np.concatenate([stated(r, temperature, map_var_m2, probe_offset_m) for r in runs])
    return covariance_quality(errors, covs)


def main(argv: list[str] | None = None) -> int:
    from simimap.geo import ce90_variance_m2
    from simimap.health import HealthConfig

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("roots", nargs="+", type=Path, help="folders holding finished runs (searched recursively)")
    ap.add_argument("--map-ce90-m", type=float, default=None, help="the maps' stated accuracy (CE90, m; default: none)")
    ap.add_argument("--temperatures", default=",".join(map(str, TEMPERATURES)), help="comma-separated T to score")
    ap.add_argument("--choose", action="store_true", help="print the T whose pooled 95 %% coverage is nearest 0.95")
    ap.add_argument("--skip-diverged", action="store_true",
                    help="leave out diverged runs (a filter locked 15 m off is the health's to flag: no calibrated "
                         "covariance of a converged filter holds it)")
    args = ap.parse_args(argv)
    runs = load(args.roots, args.skip_diverged)
    if not runs:
        sys.exit(f"no runs with evidence under {[str(r) for r in args.roots]}")
    var = ce90_variance_m2(args.map_ce90_m)
    offset = HealthConfig().probe_offset_m
    temps = [float(t) for t in args.temperatures.split(",")]
    print(f"stated covariance vs truth: {len(runs)} runs, {sum(len(r['errors_xy_m']) for r in runs)} frames; map CE90 "
          f"{args.map_ce90_m} m; {os.cpu_count()} cores")
    print("T | " + " | ".join(f"{r['run']}/{r['method']}" for r in runs) + " | pooled per method: within 95 % / NEES"
          " / area m^2")
    best: dict[str, tuple[float, float]] = {}
    for t in temps:
        cells = [f"{t:g}"]
        for r in runs:
            q = quality([r], t, var, offset)
            cells.append(f"{q['within_95_ellipse']:.2f} / {q['nees_mean']:.1f} / {q['ellipse_95_area_mean_m2']:.1f}")
        for method in dict.fromkeys(r["method"] for r in runs):
            q = quality([r for r in runs if r["method"] == method], t, var, offset)
            cells.append(f"{method} {q['within_95_ellipse']:.3f} / {q['nees_mean']:.1f} / "
                         f"{q['ellipse_95_area_mean_m2']:.1f}")
            if method not in best or abs(q["within_95_ellipse"] - 0.95) < abs(best[method][1] - 0.95):
                best[method] = (t, q["within_95_ellipse"])
        print(" | ".join(cells))
    if args.choose:
        for method, (t, within) in best.items():
            print(f"{method}: T = {t:g} (pooled 95 % ellipse coverage {within:.3f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
