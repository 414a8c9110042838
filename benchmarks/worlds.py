"""Seeded benchmark worlds (issue 14): scenarios drawn over the schema's ranges, a tuning set and a test set.

One command generates the worlds and their sweep suite, runs them (in parallel on the sweep's workers) and writes
the per-method table and the error-against-distance plot:

    python benchmarks/worlds.py --set tuning --n 20 --out results/worlds_tuning
    simimap sweep results/worlds_tuning/suite.toml --out results/worlds_tuning/runs --workers 2
    python benchmarks/worlds_report.py results/worlds_tuning/runs

(`--max-duration S` stops every drive after S simulated seconds, written into each scenario's
`drive.max_duration_s`, for a quick check. `--preset paper` writes the paper's filter, `METHOD_PRESETS["paper"]`,
into every run: the same worlds, reported beside the tuned default.)

Every parameter choice of the localizer (particle filter, NCC, path matching, similarity) is made on the TUNING
worlds only; the README reports the TEST worlds, and the tests and CI never generate or run a TEST world (they may
only read the seed constants; `draw_world` refuses a test seed under pytest or when $CI is set). Both sets lie far
from the packaged scenes' seeds (3, 7, 52, 100), the tests' literal seeds (< 20) and the U-Net's training worlds
(`sim.datasets.training_seeds`: 1000 on; the shipped weights used 1000-1007).

A world is a scenario TOML (schema: scenes/README.md) of about 600 m of route. What is drawn, per world:

| key | drawn from |
|---|---|
| terrain.relief_m | uniform 10-120 m |
| terrain.hill_wavelength_m | uniform 250-800 m |
| trails.curvature | uniform 0-1 |
| trails.straight_fraction | uniform 0-0.6 |
| trails.straight_length_m | uniform 40-250 m |
| trails.junctions | integer 0-8 |
| trails.parallel_trails | integer 0-4 (distractor trails beside the route) |
| vegetation.forest_fraction | uniform 0-0.7 |
| vegetation.water_fraction | uniform 0-0.08 |
| satellite.capture_season, drive.season | summer, autumn, winter, each on its own |
| drive.time_of_day | night with probability 0.3, else day |
| init.position_error_m, init.yaw_error_deg | uniform 0-5 m, uniform 0-3 deg |

Everything else keeps the schema's defaults (full-size sensors, 5 m/s, the default geo origin), so the realism
profile is the schema's default one.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from sim.scenario import Scenario, validate_scenario  # noqa: E402

# The two disjoint seed sets, declared here once. Each world's scenario seed is its set's seed.
TUNING_SEEDS: tuple[int, ...] = tuple(range(60_000, 60_050))
TEST_SEEDS: tuple[int, ...] = tuple(range(90_000, 90_050))
SEED_SETS: dict[str, tuple[int, ...]] = {"tuning": TUNING_SEEDS, "test": TEST_SEEDS}

# about 2 minutes of drive at the default 5 m/s (about 1200 frames). Measured: world60003 (the steepest of the first
# four) took 33 min wall for every method on the shared 2-core machine at load 11 (simulation 523 s, localization
# 720 s), so one world costs minutes only on a core of its own; --max-duration cuts it for a check
ROUTE_LENGTH_M = 600.0
NIGHT_PROBABILITY = 0.3
SEASONS = ("summer", "autumn", "winter")

# (low, high) of every drawn quantity; draw_world stays inside these (tests check it over many seeds)
RANGES: dict[str, tuple[float, float]] = {
    "terrain.relief_m": (10.0, 120.0),
    "terrain.hill_wavelength_m": (250.0, 800.0),
    "trails.curvature": (0.0, 1.0),
    "trails.straight_fraction": (0.0, 0.6),
    "trails.straight_length_m": (40.0, 250.0),
    "trails.junctions": (0, 8),
    "trails.parallel_trails": (0, 4),
    "vegetation.forest_fraction": (0.0, 0.7),
    "vegetation.water_fraction": (0.0, 0.08),
    "init.position_error_m": (0.0, 5.0),
    "init.yaw_error_deg": (0.0, 3.0),
}

_DRAW_STREAM = 0x57041D  # the parameter draws' own stream, apart from the world generator's use of the seed


def _refuse_test_world_in_tests(seed: int) -> None:
    """The test worlds are for the README's report only: pytest and CI must never draw one."""
    if seed in TEST_SEEDS and ("PYTEST_CURRENT_TEST" in os.environ or os.environ.get("CI")):
        raise ValueError(
            f"seed {seed} is a TEST world: tests and CI never draw, generate or run the test set (use TUNING_SEEDS)"
        )


def world_name(seed: int) -> str:
    """The scenario name (and sweep label) of the world with this seed."""
    return f"world{seed}"


def draw_world(seed: int, max_duration_s: float | None = None) -> dict[str, Any]:
    """The scenario (TOML data, validated against `sim.scenario`) of the world with this seed.

    Same seed -> the same dict. `max_duration_s` (s) stops the drive early (drive.max_duration_s); None drives
    the whole route. Raises sim.scenario.ScenarioError if a drawn value leaves the schema (a bug in RANGES), and
    ValueError for a TEST_SEEDS world under pytest or CI."""
    if not 0 <= seed <= 2**32 - 1:
        raise ValueError(f"seed {seed} is outside 0 .. 2^32-1 (the scenario schema's range)")
    _refuse_test_world_in_tests(seed)
    rng = np.random.default_rng([seed, _DRAW_STREAM])

    def uniform(key: str, digits: int) -> float:
        lo, hi = RANGES[key]
        return round(float(rng.uniform(lo, hi)), digits)

    def integer(key: str) -> int:
        lo, hi = RANGES[key]
        return int(rng.integers(int(lo), int(hi) + 1))

    # the draw order is fixed: adding a key must append its draw at the end, or every world changes
    terrain = {"relief_m": uniform("terrain.relief_m", 1),
               "hill_wavelength_m": uniform("terrain.hill_wavelength_m", 0)}
    trails = {"route_length_m": ROUTE_LENGTH_M,
              "curvature": uniform("trails.curvature", 3),
              "straight_fraction": uniform("trails.straight_fraction", 3),
              "straight_length_m": uniform("trails.straight_length_m", 0),
              "junctions": integer("trails.junctions"),
              "parallel_trails": integer("trails.parallel_trails")}
    vegetation = {"forest_fraction": uniform("vegetation.forest_fraction", 3),
                  "water_fraction": uniform("vegetation.water_fraction", 3)}
    capture_season = SEASONS[int(rng.integers(len(SEASONS)))]
    drive_season = SEASONS[int(rng.integers(len(SEASONS)))]
    time_of_day = "night" if rng.uniform() < NIGHT_PROBABILITY else "day"
    init = {"position_error_m": uniform("init.position_error_m", 2),
            "yaw_error_deg": uniform("init.yaw_error_deg", 2)}
    drive: dict[str, Any] = {"season": drive_season, "time_of_day": time_of_day}
    if max_duration_s is not None:
        drive["max_duration_s"] = float(max_duration_s)
    data: dict[str, Any] = {
        "name": world_name(seed),
        "seed": int(seed),
        "description": (
            f"benchmark world {seed} (benchmarks/worlds.py): relief {terrain['relief_m']} m, curvature "
            f"{trails['curvature']}, forest {vegetation['forest_fraction']}, {capture_season} map, "
            f"{drive_season} {time_of_day} drive, start {init['position_error_m']} m / {init['yaw_error_deg']} deg off"
        ),
        "terrain": terrain,
        "trails": trails,
        "vegetation": vegetation,
        "satellite": {"capture_season": capture_season},
        "drive": drive,
        "init": init,
    }
    validate_scenario(data, source=f"benchmarks/worlds.py draw_world({seed})")
    return data


def world_scenario(seed: int, max_duration_s: float | None = None) -> Scenario:
    """draw_world(seed) as a validated Scenario."""
    return validate_scenario(draw_world(seed, max_duration_s), source=f"benchmarks/worlds.py draw_world({seed})")


def suite_data(name: str, scene_paths: dict[str, Path], preset: str = "tuned") -> dict[str, Any]:
    """A sweep suite (benchmarks/suites/ format) with one run per world: label -> its scenario TOML path.

    The paths are written absolute, so the sweep finds them from any working directory. `preset` names the matching
    methods' configuration in every run (simimap.methods.METHOD_PRESETS, as `simimap run --preset`)."""
    from simimap.methods import METHOD_PRESETS

    if preset not in METHOD_PRESETS:
        raise ValueError(f"unknown preset {preset!r}: use one of {sorted(METHOD_PRESETS)}")
    return {
        "name": name,
        "runs": [{"label": label, "scene": str(Path(path).resolve()), "method": "all", "preset": preset}
                 for label, path in scene_paths.items()],
    }


def write_worlds(set_name: str, n: int, out_dir: Path, max_duration_s: float | None = None,
                 force: bool = False, preset: str = "tuned") -> tuple[Path, list[Path]]:
    """Write out_dir/scenes/<label>.toml for the first n seeds of a set and out_dir/suite.toml naming them (every
    run with the methods' `preset`, see suite_data).

    Returns (suite path, scenario paths). A non-empty out_dir needs force=True (results are never mixed)."""
    if set_name not in SEED_SETS:
        raise ValueError(f"unknown seed set {set_name!r}: use one of {sorted(SEED_SETS)}")
    seeds = SEED_SETS[set_name]
    if not 1 <= n <= len(seeds):
        raise ValueError(f"--n {n}: the {set_name} set has {len(seeds)} worlds; ask for 1 .. {len(seeds)}")
    _refuse_test_world_in_tests(seeds[0])
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--out {out_dir} exists and is not a directory; choose another path")
    if out_dir.exists() and any(out_dir.iterdir()) and not force:
        raise ValueError(f"--out {out_dir} is not empty; choose a new directory or pass --force to overwrite it")
    scenes_dir = out_dir / "scenes"
    scenes_dir.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for seed in seeds[:n]:
        data = draw_world(seed, max_duration_s)
        path = scenes_dir / f"{data['name']}.toml"
        header = f"# {set_name} world, seed {seed}: written by benchmarks/worlds.py (do not tune on test worlds)\n"
        path.write_text(header + tomli_w.dumps(data), encoding="utf-8")
        paths[data["name"]] = path
    short = f", drives cut at {max_duration_s:g} s" if max_duration_s is not None else ""
    suite = suite_data(f"benchmark worlds: {set_name} set, {n} of {len(seeds)}{short}, preset {preset}", paths,
                       preset)
    suite_path = out_dir / "suite.toml"
    suite_path.write_text(
        "# written by benchmarks/worlds.py; run it with\n"
        f"#   simimap sweep {suite_path} --out {out_dir / 'runs'} --workers 2\n" + tomli_w.dumps(suite),
        encoding="utf-8",
    )
    return suite_path, list(paths.values())


def check_written(paths: list[Path]) -> None:
    """Load every written scenario back through sim.scenario (the same loader the sweep uses)."""
    from sim.scenario import load_scenario

    for p in paths:
        load_scenario(p)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", dest="set_name", choices=sorted(SEED_SETS), required=True,
                    help="tuning: choose parameters on these; test: report only")
    ap.add_argument("--n", type=int, required=True, help="how many worlds (the set's first N seeds)")
    ap.add_argument("--out", required=True, help="output directory: scenes/<label>.toml and suite.toml")
    ap.add_argument("--max-duration", type=float, default=None, metavar="S",
                    help="stop every drive after S simulated seconds (drive.max_duration_s)")
    ap.add_argument("--force", action="store_true", help="write into a non-empty --out")
    ap.add_argument("--preset", choices=("tuned", "paper"), default="tuned",
                    help="the matching methods' configuration in every run (as simimap run --preset)")
    args = ap.parse_args(argv)
    try:
        suite_path, paths = write_worlds(args.set_name, args.n, Path(args.out), args.max_duration, args.force,
                                         args.preset)
        check_written(paths)
    except ValueError as err:  # ScenarioError is a ValueError
        print(f"worlds.py: error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {len(paths)} {args.set_name} worlds in {Path(args.out) / 'scenes'} and the suite {suite_path}")
    print(f"next: simimap sweep {suite_path} --out {Path(args.out) / 'runs'} --workers 2")
    print(f"then: python benchmarks/worlds_report.py {Path(args.out) / 'runs'}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    sys.exit(main())
