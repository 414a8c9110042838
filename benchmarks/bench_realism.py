"""Realism ablation: what each field-grade effect (sim/realism/, scenes/README.md) does, one row per effect.

Two stages (--stage):
- `odometry` (default): the sensor effects on the odometry. Rows: the ideal profile; each group of effects alone
  (calibration, clocks, IMU, LiDAR return physics, wind) on the ideal profile; all of them together (the field
  profile); and each single key at its field default on the ideal profile. Per row and odometry (kiss-icp alone, and
  the LIO with the IMU; cameras off): KITTI drift (% of distance), ATE and final position error, measured by
  benchmarks/bench_odometry.py's code.
  The camera group is left out (with the cameras off it changes nothing the odometry sees), and so are the map
  sections (pinned off in every row, so every row drives the same world).
- `localization`: the prior map's and route's effects (issue 13) on SimiMapPose and ColorMapPose (and the odometry
  they share). Rows: ideal; each map effect alone on the ideal profile (satellite, georegistration, route, wander,
  world_change); all map effects on ideal sensors (map); the camera group alone on the ideal map (camera), and its
  drive-time sun and shadows (camera.shadow_direct_share_pct) and IR noise (camera.ir_netd_mk) alone; the field
  sensors with the ideal map (sensors); the field profile (field). Per row and method: ATE, LPE, p95, fraction
  within 5 m, diverged.

Resumable: each row is one JSON file in --out; rows already there are skipped, so a stopped run goes on where it
stopped. The table is printed from every row file in --out.

    python benchmarks/bench_realism.py --out results/realism                     # paper_5km, hours
    python benchmarks/bench_realism.py --out /tmp/r --max-duration 20            # a short check
    python benchmarks/bench_realism.py --out /tmp/r --rows ideal,field            # some rows only
    python benchmarks/bench_realism.py --stage localization --scene default --max-duration 60 --out results/map_realism
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_odometry import run_scenario  # noqa: E402

from sim.realism.config import (  # noqa: E402
    CalibrationEffects,
    CameraEffects,
    ClockEffects,
    ImuEffects,
    LidarReturnEffects,
    WindEffects,
)

GROUPS = {"calibration": CalibrationEffects, "clocks": ClockEffects, "imu": ImuEffects,
          "lidar_returns": LidarReturnEffects, "wind": WindEffects}
# keys that do nothing alone: the warm-up's rise and time constant act through the bias coefficients, whose rows
# bring them along; the noise floor bounds the SNR noise from below, and its row is the noise's
# (range_noise_at_threshold_m, which brings it along); the sway's fraction of height acts through the wind speed,
# whose row brings it along (and is then the wind group's row); the exposure acts only on the cameras (off here)
_WARM_UP = ("temperature_rise_k", "temperature_time_constant_s")
_COUPLED = {*_WARM_UP, "range_noise_floor_m", "sway_pct_of_height_per_m_s"}
_CAMERA_ONLY = {"camera_exposure_s", "lidar_camera_rotation_deg", "lidar_camera_translation_m"}


def ablation_rows() -> dict[str, dict]:
    """Row name -> dotted scenario overrides, in table order."""
    rows: dict[str, dict] = {"ideal": {"realism.profile": "ideal"}}
    for g, cls in GROUPS.items():
        rows[g] = {"realism.profile": "ideal"} | {f"realism.{g}.{k}": v for k, v in cls.FIELD.items()}
    rows["field"] = {"realism.profile": "field"}
    for g, cls in GROUPS.items():
        for k, v in cls.FIELD.items():
            if k in _COUPLED or k in _CAMERA_ONLY:
                continue
            over = {"realism.profile": "ideal", f"realism.{g}.{k}": v}
            if k.endswith("_temp_coeff_deg_s_per_k") or k.endswith("_temp_coeff_mg_per_k"):
                over |= {f"realism.imu.{c}": cls.FIELD[c] for c in _WARM_UP}
            if k == "range_noise_at_threshold_m":
                over[f"realism.{g}.range_noise_floor_m"] = cls.FIELD["range_noise_floor_m"]
            if k == "wind_speed_m_s":
                over["realism.wind.sway_pct_of_height_per_m_s"] = cls.FIELD["sway_pct_of_height_per_m_s"]
            if over == rows[g]:
                continue  # the group row already (wind: both keys act together)
            rows[f"{g}.{k}"] = over
    return rows


MAP_SECTIONS = ("satellite", "georegistration", "route", "world_change")
MAP_OFF = {f"realism.{m}.enabled": False for m in MAP_SECTIONS} | {"realism.route.wander_enabled": False}
MAP_EFFECTS = {"satellite": "realism.satellite.enabled", "georegistration": "realism.georegistration.enabled",
               "route": "realism.route.enabled", "wander": "realism.route.wander_enabled",
               "world_change": "realism.world_change.enabled"}
LOCALIZATION_METHODS = ("simimappose", "colormappose")
CAMERA_LOCALIZATION_KEYS = ("shadow_direct_share_pct", "ir_netd_mk")


def localization_rows() -> dict[str, dict]:
    """Row name -> dotted scenario overrides of the localization stage, in table order."""
    ideal = {"realism.profile": "ideal"}
    rows: dict[str, dict] = {"ideal": ideal}
    rows |= {name: ideal | {key: True} for name, key in MAP_EFFECTS.items()}
    rows["map"] = ideal | {key: True for key in MAP_EFFECTS.values()}
    # the cameras' effects on the ideal map: the whole group, then the drive's sun and shadows, the IR noise alone
    rows["camera"] = ideal | {f"realism.camera.{k}": v for k, v in CameraEffects.FIELD.items()}
    for k in CAMERA_LOCALIZATION_KEYS:
        rows[f"camera.{k}"] = ideal | {f"realism.camera.{k}": CameraEffects.FIELD[k]}
    rows["sensors"] = {"realism.profile": "field"} | MAP_OFF
    rows["field"] = {"realism.profile": "field"}
    return rows


def localization_row(scenario, seed: int | None, out: Path) -> list[dict]:
    """Simulate and localize one row's scenario; returns one dict of metrics per method (odometry included)."""
    from testbed.experiment import Experiment
    from testbed.sources import SimulatedSource

    if seed is not None:
        scenario = scenario.with_overrides(seed=seed)
    source = SimulatedSource(scenario, worker=True)  # the simulation on the other core: the same frames, faster
    result = Experiment(source, [*LOCALIZATION_METHODS, "odometry"], out).run()
    keys = ("distance_m", "frames", "ate_m", "lpe_m", "p95_error_m", "max_error_m", "within_3m", "within_5m",
            "diverged")
    rows = [{"mode": r.method, "scene": scenario.name} | {k: getattr(r.metrics, k) for k in keys}
            for r in result.results]
    rows[0]["prior_errors"] = source.describe()["prior_errors"]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="folder of the row files (created; resumed)")
    ap.add_argument("--scene", default="paper_5km")
    ap.add_argument("--max-duration", type=float, default=None, help="drive.max_duration_s (s) of every row")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--stage", choices=("odometry", "localization"), default="odometry")
    ap.add_argument("--modes", default="kiss,lio", help="odometry stage: the odometries to run")
    ap.add_argument("--rows", default=None, help="comma-separated row names (default: all; see --list)")
    ap.add_argument("--list", action="store_true", help="print the row names and their overrides, and stop")
    args = ap.parse_args()
    rows = ablation_rows() if args.stage == "odometry" else localization_rows()
    if args.list:
        for name, over in rows.items():
            print(name, over)
        return
    wanted = list(rows) if args.rows is None else args.rows.split(",")
    unknown = [r for r in wanted if r not in rows]
    if unknown:
        sys.exit(f"unknown rows {unknown}; --list shows them")
    args.out.mkdir(parents=True, exist_ok=True)
    from sim.scenario import load_scenario
    from sim.world.generate import generate_world

    base = load_scenario(args.scene)
    if args.stage == "odometry":  # one world for every row: the map effects off (they would change the drive)
        base = base.with_overrides(**{"sensors.cameras_enabled": False}, **MAP_OFF)
    if args.max_duration is not None:
        base = base.with_overrides(**{"drive.max_duration_s": args.max_duration})
    world = None
    for name in wanted:
        path = args.out / f"{name}.json"
        if path.exists():
            done = json.loads(path.read_text())
            setting = (done["results"][0]["scene"], done["max_duration_s"], done["seed"])
            if setting != (args.scene, args.max_duration, args.seed):
                sys.exit(f"{path} was measured with (scene, max_duration_s, seed) = {setting}, not "
                         f"{(args.scene, args.max_duration, args.seed)}: use another --out")
            continue
        sc = base.with_overrides(**rows[name])
        t0 = time.perf_counter()
        if args.stage == "localization":
            result = localization_row(sc, args.seed, args.out / name)
        else:
            if world is None:  # with the map effects off the world does not depend on the profile: build it once
                world = generate_world(base)
            result = run_scenario(sc, args.modes.split(","), None, args.seed, scene=args.scene, world=world)
        record = {"row": name, "overrides": rows[name], "max_duration_s": args.max_duration, "seed": args.seed,
                  "wall_s": round(time.perf_counter() - t0, 1), "results": result}
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(record, indent=2))
        tmp.replace(path)  # a row file is whole or absent
        print(f"{name}: done in {record['wall_s']} s", file=sys.stderr)
    (print_table if args.stage == "odometry" else print_localization_table)(args.out, list(rows))


def _records(out: Path, order: list[str]) -> tuple[dict[str, dict], list[str]]:
    records = {p.stem: json.loads(p.read_text()) for p in out.glob("*.json")}
    return records, [n for n in order if n in records] + sorted(set(records) - set(order))


def print_localization_table(out: Path, order: list[str]) -> None:
    records, names = _records(out, order)
    if not names:
        print("no rows yet")
        return
    r0 = records[names[0]]["results"][0]
    print(f"map-realism ablation: {r0['scene']}, {r0['frames']} frames, {r0['distance_m']:.0f} m; "
          f"{os.cpu_count()} cores")
    methods = [*LOCALIZATION_METHODS, "odometry"]
    print(" | ".join(["row"] + [f"{m} ATE / LPE / p95 m, within 5 m" for m in methods] + ["prior errors m"]))
    for n in names:
        by = {r["mode"]: r for r in records[n]["results"]}
        cells = [n]
        for m in methods:
            r = by.get(m)
            cells.append("-" if r is None else f"{r['ate_m']:.2f} / {r['lpe_m']:.2f} / {r['p95_error_m']:.2f}, "
                         f"{r['within_5m']:.2f}{' diverged' if r['diverged'] else ''}")
        pe = records[n]["results"][0].get("prior_errors", {})
        cells.append(", ".join(f"{k.removesuffix('_m')} {v:.2f}" for k, v in pe.items()))
        print(" | ".join(cells))


def print_table(out: Path, order: list[str]) -> None:
    records, names = _records(out, order)
    if not names:
        print("no rows yet")
        return
    r0 = records[names[0]]["results"][0]
    print(f"realism ablation: {r0['scene']}, {r0['frames']} frames, {r0['distance_m']} m, cameras off; "
          f"{os.cpu_count()} cores; LIO = kiss-icp + IMU")
    modes = [r["mode"] for r in records[names[0]]["results"]]
    head = ["row"] + [f"{m} {c}" for m in modes for c in ("drift %", "ATE m", "final m")]
    print(" | ".join(head))
    ideal = {r["mode"]: r for r in records["ideal"]["results"]} if "ideal" in records else {}
    for n in names:
        by_mode = {r["mode"]: r for r in records[n]["results"]}
        cells = [n]
        for m in modes:
            r = by_mode.get(m)
            if r is None:
                cells += ["-"] * 3
                continue
            cells += [f"{r['drift_pct']:.3f}", f"{r['ate_m']:.3f}", f"{r['final_error_m']:.3f}"]
        print(" | ".join(cells))
    if ideal:
        print("(ideal row = the testbed before realism; every other row differs from it only in its overrides)")


if __name__ == "__main__":
    main()
