"""Reliability under injected faults (issue 16 item 6): the fault suite run, then the table fault x method.

Runs (or reads) every run of a suite (default benchmarks/suites/faults.toml) through the sweep machinery
(testbed.sweep: the same validation and result folders), one after another; a run whose folder already holds
a finished result with the same resolved config is read, not run again (one folder per run, so a stopped
benchmark goes on where it stopped). Then, per run and method, from its result files and the truth (scoring,
never seen by the localizer): ATE, the fraction of frames the health says "lost", the time to reconverge after
the fault's window (the first time after the window's end that the error is under 3 m and from which it stays
under 5 m, issue 16's "reconverged" when within 60 s; "-" when it never does, "n/a" without a timed fault), the
health's precision / recall of "lost" for error > 5 m and of "not ok" for error > 3 m, and whether the run crashed
(its exception's type). Pooled rows per method follow.

    python benchmarks/bench_reliability.py --out results/reliability --max-duration 60 --labels frame-drop,clean
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RECONVERGED_M = 3.0  # reconverged: under this within 60 s of the event ...
HOLD_M = 5.0  # ... and under this from then on (issue 16)


def _plan(suite: Path, labels: list[str] | None, max_duration_s: float | None):  # noqa: ANN202
    """The suite's runs (only `labels` when given), each cut at max_duration_s when given."""
    from testbed.sweep import load_suite

    s = load_suite(suite)
    runs = [r for r in s.runs if labels is None or r.label in labels]
    missing = set(labels or ()) - {r.label for r in runs}
    if missing:
        raise SystemExit(f"no run labelled {sorted(missing)} in {suite}; choose from {[r.label for r in s.runs]}")
    if max_duration_s is not None:
        runs = [r.model_copy(update={"max_duration_s": max_duration_s}) for r in runs]
    return s, runs


def run_all(suite_path: Path, out: Path, labels: list[str] | None, max_duration_s: float | None) -> None:
    """Run every selected run not finished in out/<label> yet; a crash is written to out/<label>.crash.json."""
    from simimap.atomic import read_marker
    from simimap.methods import select_methods
    from testbed.experiment import Experiment
    from testbed.sources import SimulatedSource, load_scenario
    from testbed.sweep import sweep_one

    suite, runs = _plan(suite_path, labels, max_duration_s)
    out.mkdir(parents=True, exist_ok=True)
    for run in runs:
        d = out / run.label
        scenario = load_scenario(run.scene or suite.scene, run)
        key = Experiment(SimulatedSource(scenario), select_methods(run.method), d,
                         pipeline_overrides=run.pipeline_overrides()).config_key()
        marker = read_marker(d) if d.exists() else None
        if marker is not None and marker.get("config_key") == key:
            continue
        crash = out / f"{run.label}.crash.json"
        try:
            sweep_one(suite.scene, run, str(d), command="benchmarks/bench_reliability.py")
            crash.unlink(missing_ok=True)
        except Exception as err:  # noqa: BLE001 (a crash is an outcome of the table)
            crash.write_text(json.dumps({"label": run.label, "error": type(err).__name__, "message": str(err)}))


def _fault_end_s(run: Any) -> float | None:
    """The end of the run's last timed fault, a kidnap's moment, or 0 for a run started with an explicit initial
    error (a bad start); None: no timed fault (a map fault, the clean run)."""
    ends = [float(f["start_s"]) + float(f.get("duration_s", 0.0)) for f in (run.faults or ())
            if "duration_s" in f or f.get("kind") == "kidnap"]
    if not ends and run.init_position_error_m is not None:
        return 0.0
    return max(ends) if ends else None


def reconverge_s(t_s: np.ndarray, errors_m: np.ndarray, after_s: float, limit_m: float = RECONVERGED_M,
                 hold_m: float = HOLD_M) -> float:
    """Seconds from after_s to the first frame whose error is under limit_m and from which it stays under hold_m
    to the run's end (issue 16: "reconverged" is under 3 m within 60 s and under 5 m from then on); 0 when that
    holds from after_s on; NaN when no frame qualifies."""
    idx = np.flatnonzero(t_s >= after_s)
    if len(idx) == 0:
        return math.nan
    e = errors_m[idx]
    over = np.flatnonzero(e >= hold_m)
    first = over[-1] + 1 if len(over) else 0  # from here on the error stays under hold_m
    under = np.flatnonzero(e[first:] < limit_m)
    if len(under) == 0:
        return math.nan
    return float(t_s[idx[first + under[0]]] - after_s)


def _row(label: str, method_dir: Path, fault_end_s: float | None) -> dict[str, Any]:
    from simimap.metrics import health_quality, position_errors
    from simimap.results import HEALTH_FILE, MethodMetrics, read_health_csv
    from simimap.trajectory import read_tum

    m = MethodMetrics.read(method_dir)
    est, gt = read_tum(method_dir / "estimate.tum"), read_tum(method_dir / "groundtruth.tum")
    err = position_errors(est.xyz_m[:, :2], gt.xyz_m[:, :2])
    t, health, _ = read_health_csv(method_dir / HEALTH_FILE)
    q = health_quality(err, health)
    rec = math.nan if fault_end_s is None else reconverge_s(t, err, fault_end_s)
    return {"label": label, "method": m.method, "frames": m.frames, "ate_m": m.ate_m, "lost": m.health_fraction.lost,
            "reconverge_s": rec, "timed_fault": fault_end_s is not None, **q, "errors": err, "health": health,
            "crashed": ""}


def collect(suite_path: Path, out: Path, labels: list[str] | None, max_duration_s: float | None) -> list[dict]:
    """One row per finished run and method, a crash row per crashed run."""
    _, runs = _plan(suite_path, labels, max_duration_s)
    rows = []
    for run in runs:
        crash = out / f"{run.label}.crash.json"
        if crash.exists():
            c = json.loads(crash.read_text())
            rows.append({"label": run.label, "method": run.method, "crashed": c["error"]})
            continue
        d = out / run.label
        dirs = [p.parent for p in sorted(d.glob("*/metrics.json"))] or ([d] if (d / "metrics.json").exists() else [])
        rows += [_row(run.label, md, _fault_end_s(run)) for md in dirs]
    return rows


def _fmt(v: Any, spec: str = "{:.2f}") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return spec.format(v) if isinstance(v, float) else str(v)


def table(rows: list[dict]) -> str:
    from simimap.metrics import health_quality

    cols = ["label", "method", "ate_m", "lost", "reconverge_s", "lost_precision", "lost_recall", "not_ok_precision",
            "not_ok_recall", "frames_over_lost_error", "crashed"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [_fmt(r.get(c)) if c != "reconverge_s" or r.get("timed_fault") else "n/a" for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    for method in dict.fromkeys(r["method"] for r in rows if "errors" in r):
        mine = [r for r in rows if r["method"] == method and "errors" in r]
        q = health_quality(np.concatenate([r["errors"] for r in mine]), sum((r["health"] for r in mine), []))
        ate = float(np.mean(np.concatenate([r["errors"] for r in mine])))
        pooled = {"label": "ALL", "method": method, "ate_m": ate, **q, "crashed": ""}
        lines.append("| " + " | ".join(_fmt(pooled.get(c)) if c != "reconverge_s" else "" for c in cols) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--suite", type=Path, default=ROOT / "benchmarks/suites/faults.toml")
    ap.add_argument("--out", type=Path, required=True, help="one result folder per run (resumable)")
    ap.add_argument("--labels", default=None, help="comma-separated run labels (default: every run)")
    ap.add_argument("--max-duration", type=float, default=None, help="cut every run at this many simulated s")
    ap.add_argument("--table-only", action="store_true", help="read the finished runs, run nothing")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    labels = args.labels.split(",") if args.labels else None
    if not args.table_only:
        run_all(args.suite, args.out, labels, args.max_duration)
    rows = collect(args.suite, args.out, labels, args.max_duration)
    text = f"reliability: {args.suite.name}, max duration {args.max_duration or 'as in the suite'} s\n\n" + table(rows)
    (args.out / "reliability.md").write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
