"""The fast NCC against the reference NCC on the same particles, frame by frame (issue 15's accuracy question).

Closed-loop ATE over a few seeds cannot tell whether the fast NCC (simimap.matching.ncc_fast: each particle scored
at its pose snapped to a lattice of one BEV pixel and `yaw_bin_deg`) loses accuracy: one run's ATE moves by ~25 %
from a 0.3 %-of-pixels change of its input, so the filter's chaos swamps the difference. Here each matching method
runs on the reference NCC (its filter follows the reference), and every time it scores its particles the same poses
are also scored by the fast NCC. Per frame, from those two score vectors and the filter's prior weights:
- |NCC fast - NCC reference| over the particles (median, max) and their correlation;
- the measurement update's shift: the posterior mean position (prior weights x likelihood, eq. 5) under the fast
  scores less that under the reference scores, in cm, and the same for yaw (deg).
The shift is the error the fast path adds to one update, before the filter amplifies it.

    python benchmarks/ncc_agreement.py --scene default --max-duration 60 --out DIR

DIR/ncc_agreement.json (per method: per-frame rows and the summary) and DIR/ncc_agreement.md (the table).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simimap.matching import NccMatcher, ncc_fast  # noqa: E402
from simimap.particle_filter import likelihood  # noqa: E402

METHODS = ("simimappose", "colormappose")


class ShadowMatcher(NccMatcher):
    """The reference NCC for the filter; the fast NCC of the same poses beside it, compared (see the docstring)."""

    def __init__(self, matcher: NccMatcher, pf) -> None:
        super().__init__(matcher.raster, "reference", matcher.yaw_bin_deg, matcher.zero_mean)
        self.pf = pf
        self.rows: list[dict] = []

    def score(self, bev: np.ndarray, observed: np.ndarray, poses: np.ndarray, bev_m_per_px: float) -> np.ndarray:
        ref = super().score(bev, observed, poses, bev_m_per_px)
        fast = ncc_fast(self.raster, bev, observed, poses, bev_m_per_px, self.yaw_bin_deg, self.zero_mean)
        state = self.pf.state
        n = 0 if state is None else len(state.weights)
        if n and len(poses) >= n:  # a particle update (not the coarse scan nor the wide check)
            self.rows.append(_compare(poses[:n], state.weights, ref[:n], fast[:n], self.pf.cfg))
        return ref


def _compare(poses: np.ndarray, prior_w: np.ndarray, ref: np.ndarray, fast: np.ndarray, cfg) -> dict:
    def posterior_mean(ncc: np.ndarray) -> tuple[np.ndarray, float]:
        w = prior_w * likelihood(ncc, cfg)
        w = w / w.sum() if w.sum() > 0 else prior_w / prior_w.sum()
        yaw = float(np.arctan2(np.sum(w * np.sin(poses[:, 2])), np.sum(w * np.cos(poses[:, 2]))))
        return w @ poses[:, :2], yaw

    (xy_r, yaw_r), (xy_f, yaw_f) = posterior_mean(ref), posterior_mean(fast)
    d = np.abs(fast - ref)
    corr = float(np.corrcoef(ref, fast)[0, 1]) if np.std(ref) > 0 and np.std(fast) > 0 else float("nan")
    return {"particles": int(len(ref)), "abs_diff_median": float(np.median(d)), "abs_diff_max": float(d.max()),
            "corr": corr, "shift_cm": float(np.hypot(*(xy_f - xy_r)) * 100),
            "yaw_shift_deg": float(np.rad2deg(abs(np.angle(np.exp(1j * (yaw_f - yaw_r))))))}


def _summary(rows: list[dict]) -> dict:
    if not rows:
        return {"updates": 0}
    a = {k: np.array([r[k] for r in rows], float) for k in rows[0]}
    return {"updates": len(rows), "abs_diff_median": float(np.median(a["abs_diff_median"])),
            "abs_diff_max": float(a["abs_diff_max"].max()), "corr_median": float(np.nanmedian(a["corr"])),
            "shift_cm_median": float(np.median(a["shift_cm"])), "shift_cm_p95": float(np.percentile(a["shift_cm"], 95)),
            "shift_cm_max": float(a["shift_cm"].max()),
            "yaw_shift_deg_median": float(np.median(a["yaw_shift_deg"])),
            "yaw_shift_deg_p95": float(np.percentile(a["yaw_shift_deg"], 95))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="default")
    ap.add_argument("--max-duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    from testbed.cli import _set_threads

    _set_threads(None)
    from testbed.experiment import Experiment
    from testbed.sources import ScenarioOverrides, SimulatedSource, load_scenario

    scenario = load_scenario(args.scene, ScenarioOverrides(max_duration_s=args.max_duration, seed=args.seed))
    shadows: dict[str, ShadowMatcher] = {}

    def attach(frame, loc, estimates) -> None:  # after the first frame: the methods and their matchers exist
        for name in METHODS:
            method = loc.methods[name]
            if name not in shadows and method.pf.state is not None:
                # the method's matcher (a private attribute: this measurement swaps it, nothing else does)
                method._matcher = shadows[name] = ShadowMatcher(method.matcher, method.pf)

    out = Path(args.out)
    Experiment(SimulatedSource(scenario), (*METHODS, "odometry"), out / "run", cache_dir=ROOT / ".cache/simimap",
               pipeline_overrides={"method": {"ncc": {"method": "reference"}}}, on_frame=[attach]).run()
    report = {name: {"summary": _summary(s.rows), "rows": s.rows} for name, s in shadows.items()}
    (out / "ncc_agreement.json").write_text(json.dumps(report, indent=1))
    lines = [f"scene {args.scene}, first {args.max_duration:.0f} s, seed {scenario.seed}, {os.cpu_count()} cores", "",
             "| method | updates | NCC abs(fast - ref) median / max | corr median | update shift cm median / p95 / max "
             "| yaw shift deg median / p95 |", "|---|---|---|---|---|---|"]
    for name, r in report.items():
        s = r["summary"]
        if s["updates"]:
            lines.append(f"| {name} | {s['updates']} | {s['abs_diff_median']:.4f} / {s['abs_diff_max']:.4f} | "
                         f"{s['corr_median']:.4f} | {s['shift_cm_median']:.2f} / {s['shift_cm_p95']:.2f} / "
                         f"{s['shift_cm_max']:.2f} | {s['yaw_shift_deg_median']:.3f} / {s['yaw_shift_deg_p95']:.3f} |")
    (out / "ncc_agreement.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
