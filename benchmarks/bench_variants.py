"""Localizer variants on recorded logs: the tool for choosing a parameter on TUNING worlds (issue 14).

Each variant is a named set of PipelineConfig overrides (VARIANTS below, or --variant NAME=JSON), plus, under the
key "initial_error", changes to the log's testbed.initial.InitialError (a bad start, kidnaps); every variant
replays every log (`simimap record` output: the same sensor data for all of them, so the differences are the
localizer's alone) with the methods asked. One JSON file per (log, variant) in --out: rows already there are
skipped, so a stopped run goes on where it stopped. The table (per variant: each log's ATE / LPE / within 5 m and
the mean over the logs) is printed from every row file in --out.

Record tuning worlds first (never a test world: benchmarks/worlds.py):

    python benchmarks/worlds.py --set tuning --n 6 --out results/tuning
    simimap record results/tuning/scenes/world60001.toml --out results/tuning/log60001
    python benchmarks/bench_variants.py --logs results/tuning/log60001 results/tuning/log60005 \\
        --variants paper_path,route_fusion --out results/variants
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from simimap.methods import METHOD_PRESETS  # noqa: E402

# the default filter before the tuning of session 6 ("sharp": k = 30, +-1 deg, a fixed 5 cm / 0.1 deg noise a
# frame, 5 cm / 0.05 deg roughening): every variant below but "defaults" and "paper" changes it
_SHARP_K30 = {"init_yaw_deg": 1.0, "sigma_x_m": 0.05, "sigma_y_m": 0.05, "sigma_yaw_deg": 0.1,
              "odometry_cov_scale": 0.0, "likelihood_k": 30.0, "roughen_m": 0.05, "roughen_yaw_deg": 0.05}


def _pf(path: dict[str, Any] | None = None, **changes: Any) -> dict[str, Any]:
    """Method overrides: the filter before the tuning (_SHARP_K30) with `changes`, path matching with `path`."""
    from simimap.particle_filter import PF_CONFIGS

    method: dict[str, Any] = {"pf": {**PF_CONFIGS["sharp"].model_dump(mode="json"), **_SHARP_K30, **changes}}
    if path is not None:
        method["path_matching"] = path
    return {"method": method}


# name -> PipelineConfig overrides (top-level sections, as testbed.experiment.pipeline_config takes them)
VARIANTS: dict[str, dict[str, Any]] = {
    "defaults": {},  # the current defaults (METHOD_PRESETS["tuned"]: yaw3_odonoise_k10 below)
    "paper": {"method": METHOD_PRESETS["paper"].model_dump(mode="json")},  # the paper exactly (--preset paper)
    "no_recovery": {"method": {"recovery": {"enabled": False}}},  # the defaults without the search when lost
    "recovery": {"method": {"recovery": {"enabled": True}}},  # the defaults with the search when lost
    # the odometry-disagreement rule allowing 3 sigma of the stated spread (the default since session 8) or of the
    # cloud's (before); health only: the same poses
    "odom_stated": {"method": {"health": {"odom_spread_source": "stated"}}},
    "odom_cloud": {"method": {"health": {"odom_spread_source": "cloud"}}},
    "paper_path": _pf(),  # the filter before the tuning, with the paper's full path-matching correction
    "no_path": _pf(path={"enabled": False}),
    # the correction fused with a route of 1 m stated accuracy (hand-digitised: 0.5-1.5 m, issue 13)
    "route_fusion": _pf(path={"route_error_std_m": 1.0}),
    # the start's stated yaw uncertainty: the worlds draw up to 3 deg (benchmarks/worlds.py), the paper spreads 1
    "yaw3": _pf(init_yaw_deg=3.0),
    # yaw trusted to the odometry: LIO's heading drifts ~0.1 deg per 100 m, the filter's noise 1.4 deg per 100 m
    "yaw3_lowyaw": _pf(init_yaw_deg=3.0, sigma_yaw_deg=0.03, roughen_yaw_deg=0.02),
    # yaw nearly a constant offset of the odometry's heading: 0.01 deg a frame is 0.14 deg per 100 m
    "yaw3_yawfix": _pf(init_yaw_deg=3.0, sigma_yaw_deg=0.01, roughen_yaw_deg=0.005),
    "yaw3_yawfix_k10": _pf(init_yaw_deg=3.0, sigma_yaw_deg=0.01, roughen_yaw_deg=0.005, likelihood_k=10.0),
    "yaw3_k10": _pf(init_yaw_deg=3.0, likelihood_k=10.0),
    "yaw3_k3": _pf(init_yaw_deg=3.0, likelihood_k=3.0),
    # the motion noise the odometry states for itself (2.5 cm and 0.03 deg per 0.5 m step), a little roughening
    "yaw3_odonoise_k10": _pf(init_yaw_deg=3.0, sigma_x_m=0.0, sigma_y_m=0.0, sigma_yaw_deg=0.0, odometry_cov_scale=1.0,
                             roughen_m=0.02, roughen_yaw_deg=0.01, likelihood_k=10.0),
    "yaw3_odonoise_k10_fusion": _pf(path={"route_error_std_m": 1.0}, init_yaw_deg=3.0, sigma_x_m=0.0, sigma_y_m=0.0,
                                    sigma_yaw_deg=0.0, odometry_cov_scale=1.0, roughen_m=0.02, roughen_yaw_deg=0.01,
                                    likelihood_k=10.0),
    # the tuned filter with path matching's rotation limited: its +-2 deg turns are what still swings the heading
    "defaults_rot05": {"method": {"path_matching": {"max_rotation_deg": 0.5}}},
    "defaults_rot0": {"method": {"path_matching": {"max_rotation_deg": 0.0}}},
    "yaw3_odonoise_k3": _pf(init_yaw_deg=3.0, sigma_x_m=0.0, sigma_y_m=0.0, sigma_yaw_deg=0.0, odometry_cov_scale=1.0,
                            roughen_m=0.02, roughen_yaw_deg=0.01, likelihood_k=3.0),
    "yaw3_odonoise_k30": _pf(init_yaw_deg=3.0, sigma_x_m=0.0, sigma_y_m=0.0, sigma_yaw_deg=0.0, odometry_cov_scale=1.0,
                             roughen_m=0.02, roughen_yaw_deg=0.01),
    # path matching rotates every particle by up to 2 deg every 2 s: off, translation only, the odometry's path
    "yaw3_nopath": _pf(path={"enabled": False}, init_yaw_deg=3.0),
    "yaw3_path_norot": _pf(path={"max_rotation_deg": 0.0}, init_yaw_deg=3.0),
    "yaw3_path_odo": _pf(path={"trajectory_source": "odometry"}, init_yaw_deg=3.0),
    "yaw3_n300": _pf(init_yaw_deg=3.0, n_particles=300),
    # issue 16's recovery cases on any log, with the search when lost: every estimate displaced by 20 m at 40 s
    # (east, north), and a start 20 m and 20 deg off (benchmarks/suites/recovery.toml has them on default)
    "kidnap_east": {"initial_error": {"kidnaps": [(40.0, 20.0, 0.0, 0.0)]}, "method": {"recovery": {"enabled": True}}},
    "kidnap_north": {"initial_error": {"kidnaps": [(40.0, 0.0, 20.0, 0.0)]}, "method": {"recovery": {"enabled": True}}},
    "bad_start": {"initial_error": {"position_error_m": 20.0, "yaw_error_deg": 20.0},
                  "method": {"recovery": {"enabled": True}}},
}
KEYS = ("ate_m", "lpe_m", "p95_error_m", "within_3m", "within_5m", "diverged", "covariance_quality",
        "health_fraction", "health_quality")


def run_variant(log: Path, name: str, overrides: dict[str, Any], methods: list[str], out: Path,
                cache_root: Path | None, map_ce90_m: float | None = None) -> dict:
    """Replay `log` with the variant's overrides; returns its row record. With `cache_root`, the shared stages
    (odometry, BEV, similarity) come from the log's stage cache there, recorded on the first replay. map_ce90_m:
    the map's stated accuracy in place of the log's (`simimap replay --map-ce90-m`)."""
    from testbed.experiment import Experiment
    from testbed.sources import LogSource

    source = LogSource(log, map_ce90_m)
    pipeline = {k: v for k, v in overrides.items() if k != "initial_error"}
    if "initial_error" in overrides:
        source.initial_error = source.initial_error.model_copy(update=overrides["initial_error"])
    t0 = time.perf_counter()
    kind = Experiment if cache_root is None else _cached_experiment(cache_root / log.name)
    # the overrides are merged key by key into the drive's config (testbed.experiment.pipeline_config)
    result = kind(source, methods, out / f"{log.name}-{name}", pipeline_overrides=pipeline).run()
    return {"log": str(log), "variant": name, "overrides": overrides, "wall_s": round(time.perf_counter() - t0, 1),
            "results": {r.method: {k: v for k, v in r.metrics.model_dump(mode="json").items() if k in KEYS}
                        for r in result.results}}


def _cached_experiment(folder: Path) -> type:
    """An Experiment whose localizer reads its shared stages from (or records them into) a stage cache under
    `folder`, one per cache key."""
    from stage_cache import StageCache, cache_key

    from testbed.experiment import Experiment

    class CachedExperiment(Experiment):
        def _localize(self, rig, prior, cfg, start, t0_s, frames):  # noqa: ANN001, ANN202
            from simimap.pipeline import Localizer

            localizer = Localizer(rig, prior, self.methods, cfg, start, t0_s, self.source.initial_error.kidnaps)
            cache = StageCache(folder / cache_key(self.source.path, cfg))
            cache.attach(localizer)
            record = localizer.run(frames, self.on_frame)
            cache.finish()
            return record

    return CachedExperiment


def print_table(out: Path) -> None:
    rows = [json.loads(p.read_text()) for p in sorted(out.glob("*.json"))]
    if not rows:
        print("no rows yet")
        return
    logs = sorted({Path(r["log"]).name for r in rows})
    print(f"localizer variants on {len(logs)} logs; {os.cpu_count()} cores; ATE / LPE m, within 5 m")
    by = {(Path(r["log"]).name, r["variant"]): r for r in rows}
    for variant in dict.fromkeys(r["variant"] for r in rows):
        methods = next(r["results"] for r in rows if r["variant"] == variant)
        for m in methods:
            cells, ate = [f"{variant} {m}"], []
            for lg in logs:
                r = by.get((lg, variant))
                if r is None:
                    cells.append(f"{lg}: -")
                    continue
                v = r["results"][m]
                ate.append(v["ate_m"])
                cells.append(f"{lg}: {v['ate_m']:.2f} / {v['lpe_m']:.2f}, {v['within_5m']:.2f}"
                             + (" diverged" if v["diverged"] else ""))
            cells.append(f"mean ATE {sum(ate) / len(ate):.2f}" if ate else "")
            print(" | ".join(cells))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--logs", nargs="+", type=Path, required=True, help="sensor log folders (simimap record)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated names of {list(VARIANTS)}")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=JSON",
                    help="an extra variant: its PipelineConfig overrides as JSON")
    ap.add_argument("--methods", default="simimappose", help="comma-separated methods (default: simimappose)")
    ap.add_argument("--out", type=Path, required=True, help="folder of the row files (created; resumed)")
    ap.add_argument("--no-stage-cache", action="store_true",
                    help="recompute odometry, BEV and similarity on every replay (default: cache them per log in "
                    "OUT/stage_cache: benchmarks/stage_cache.py)")
    ap.add_argument("--map-ce90-m", type=float, default=None,
                    help="the map's stated accuracy (CE90, m) in place of the logs' own (default: theirs)")
    args = ap.parse_args(argv)
    variants = dict(VARIANTS)
    for spec in args.variant:
        name, _, js = spec.partition("=")
        variants[name] = json.loads(js)
    wanted = args.variants.split(",") + [s.partition("=")[0] for s in args.variant]
    unknown = [v for v in wanted if v not in variants]
    if unknown:
        sys.exit(f"unknown variants {unknown}; known: {list(variants)}")
    args.out.mkdir(parents=True, exist_ok=True)
    for log in args.logs:
        for name in dict.fromkeys(wanted):
            path = args.out / f"{log.name}-{name}.json"
            if path.exists():
                continue
            record = run_variant(log, name, variants[name], args.methods.split(","), args.out / "runs",
                                 None if args.no_stage_cache else args.out / "stage_cache", args.map_ce90_m)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(record, indent=2))
            tmp.replace(path)  # a row file is whole or absent
            print(f"{log.name} {name}: done in {record['wall_s']} s", file=sys.stderr)
    print_table(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
