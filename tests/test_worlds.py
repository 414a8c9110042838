"""Benchmark worlds (benchmarks/worlds.py) and their report (benchmarks/worlds_report.py).

Only TUNING_SEEDS worlds are drawn here: the test worlds are for the README's report, and these tests only read
the TEST_SEEDS constant. The report is checked on a sweep-shaped folder built from one real short smoke run plus
two copies of it whose estimates sit a known distance from the truth, so the aggregates have answers by hand.
"""

import importlib.util
import json
import math
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from sim.scenario import load_scenario, validate_scenario
from simimap.metrics import ate, localization_metrics
from simimap.trajectory import read_tum, write_tum

ROOT = Path(__file__).resolve().parents[1]
CLI_MODULE = "testbed.cli"
METHODS = ("simimappose", "colormappose", "odometry")


def _load(name: str):
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


worlds = _load("worlds")
report = _load("worlds_report")


def _load_suite(path: Path):
    from testbed.sweep import load_suite

    return load_suite(path)


def _get(data: dict, dotted: str):
    for part in dotted.split("."):
        data = data[part]
    return data


# ------------------------------------------------------------------------------------------------ the generator


def test_draw_is_deterministic_per_seed_and_differs_between_seeds():
    a, b = worlds.TUNING_SEEDS[:2]
    assert worlds.draw_world(a) == worlds.draw_world(a)
    assert worlds.draw_world(a) != worlds.draw_world(b)
    assert worlds.draw_world(a)["seed"] == a and worlds.draw_world(a)["name"] == worlds.world_name(a)


def test_every_drawn_world_validates_and_stays_inside_the_stated_ranges():
    drawn = [worlds.draw_world(s) for s in worlds.TUNING_SEEDS]
    assert len(drawn) >= 50
    for data in drawn:
        sc = validate_scenario(data, source=data["name"])
        assert sc.trails.route_length_m == pytest.approx(600.0)
        for key, (lo, hi) in worlds.RANGES.items():
            assert lo <= _get(data, key) <= hi, (data["name"], key, _get(data, key))
        assert sc.drive.max_duration_s is None
        assert data["satellite"]["capture_season"] in worlds.SEASONS and data["drive"]["season"] in worlds.SEASONS
        assert data["drive"]["time_of_day"] in ("day", "night")
    # the draws cover their ranges (a stuck generator, or one range drawn for all keys, fails here)
    for key, (lo, hi) in worlds.RANGES.items():
        values = np.array([_get(d, key) for d in drawn], dtype=float)
        assert values.min() < lo + 0.25 * (hi - lo) and values.max() > hi - 0.25 * (hi - lo), key
    assert {d["satellite"]["capture_season"] for d in drawn} == set(worlds.SEASONS)
    assert {d["drive"]["season"] for d in drawn} == set(worlds.SEASONS)
    nights = sum(d["drive"]["time_of_day"] == "night" for d in drawn)
    assert 5 <= nights <= 30  # P(night) = 0.3 over 50 worlds
    assert any(d["satellite"]["capture_season"] != d["drive"]["season"] for d in drawn)


def test_seed_sets_are_disjoint_from_each_other_and_from_every_other_seed():
    tuning, test = set(worlds.TUNING_SEEDS), set(worlds.TEST_SEEDS)
    assert len(tuning) == len(worlds.TUNING_SEEDS) and len(test) == len(worlds.TEST_SEEDS)
    assert not tuning & test
    packaged = {tomllib.loads(p.read_text())["seed"] for p in (ROOT / "scenes").glob("*.toml")}
    suite_seeds = {r["seed"] for p in (ROOT / "benchmarks" / "suites").glob("*.toml")
                   for r in tomllib.loads(p.read_text())["runs"] if "seed" in r}
    unet = tomllib.loads((ROOT / "simimap" / "similarity" / "weights" / "unet.toml").read_text())
    trained = set(unet["dataset"]["seeds"])
    from sim.datasets import training_seeds

    trained |= set(training_seeds(500))  # `train-similarity --worlds N` draws these, far beyond the 8 shipped
    assert packaged and trained
    for other in (packaged, suite_seeds, trained, set(range(1000))):  # tests use small literal seeds
        assert not (tuning | test) & other


def test_the_test_set_is_refused_under_pytest(tmp_path):
    with pytest.raises(ValueError, match="TEST world"):
        worlds.draw_world(worlds.TEST_SEEDS[0])
    with pytest.raises(ValueError, match="TEST world"):
        worlds.write_worlds("test", 1, tmp_path / "w")
    assert not (tmp_path / "w").exists()


def test_cli_writes_loadable_scenes_and_a_sweep_suite(tmp_path, capsys):
    out = tmp_path / "gen"
    assert worlds.main(["--set", "tuning", "--n", "3", "--out", str(out), "--max-duration", "12"]) == 0
    scenes = sorted((out / "scenes").glob("*.toml"))
    assert [p.stem for p in scenes] == [worlds.world_name(s) for s in worlds.TUNING_SEEDS[:3]]
    for p in scenes:
        sc = load_scenario(p)
        assert sc.drive.max_duration_s == 12.0
        assert sc.model_dump(mode="json") == validate_scenario(worlds.draw_world(sc.seed, 12.0)).model_dump(
            mode="json")
    suite = _load_suite(out / "suite.toml")
    assert [r.label for r in suite.runs] == [p.stem for p in scenes]
    assert all(r.method == "all" and Path(r.scene).is_absolute() and Path(r.scene) == p.resolve()
               for r, p in zip(suite.runs, scenes, strict=True))
    # results are never mixed: a second write needs --force; bad counts are one-line errors
    assert worlds.main(["--set", "tuning", "--n", "1", "--out", str(out)]) == 2
    assert worlds.main(["--set", "tuning", "--n", "1", "--out", str(out), "--force"]) == 0
    assert worlds.main(["--set", "tuning", "--n", "0", "--out", str(tmp_path / "x")]) == 2
    assert "not empty" in capsys.readouterr().err


def test_paper_preset_suite_resolves_to_the_papers_filter(tmp_path):
    from simimap.methods import METHOD_PRESETS
    from testbed.sweep import plan_sweep

    tuned, _ = worlds.write_worlds("tuning", 2, tmp_path / "tuned")
    paper, _ = worlds.write_worlds("tuning", 2, tmp_path / "paper", preset="paper")
    _, tuned_plan = plan_sweep(tuned)
    _, paper_plan = plan_sweep(paper)
    for t, p in zip(tuned_plan, paper_plan, strict=True):
        assert t.run.label == p.run.label and Path(t.scene).read_text() == Path(p.scene).read_text()  # same worlds
        assert t.run.preset == "tuned" and t.run.pipeline_overrides() is None
        assert p.run.pipeline_overrides() == {"method": METHOD_PRESETS["paper"].model_dump(mode="json")}
        assert p.key != t.key  # a resumed sweep never mistakes one preset's results for the other's
    with pytest.raises(ValueError, match="unknown preset"):
        worlds.write_worlds("tuning", 1, tmp_path / "bad", preset="fast")


# ------------------------------------------------------------------------------------------------ the report


def _shift_run(src: Path, dst: Path, offset_xy_m: tuple[float, float], health: dict[str, float]) -> None:
    """A copy of a real run folder whose estimate is the truth shifted by a constant offset, re-scored."""
    shutil.copytree(src, dst)
    gt = read_tum(dst / "groundtruth.tum")
    est = gt.xy_yaw() + np.array([offset_xy_m[0], offset_xy_m[1], 0.0])
    write_tum(dst / "estimate.tum", gt.t_s, est, gt.xyz_m[:, 2])
    metrics = json.loads((dst / "metrics.json").read_text())
    metrics.update(localization_metrics(gt.t_s, est, gt.xy_yaw()))
    metrics["health_fraction"] = health
    (dst / "metrics.json").write_text(json.dumps(metrics))


@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory):
    """runs/<world>/<method>/: 'a_real' is a real 4 s smoke drive with every method; 'b_2m' and 'c_20m' are its
    copies with every estimate 2 m and 20 m from the truth (lost 0.25 and 1.0 of the frames)."""
    base = tmp_path_factory.mktemp("worlds_report")
    real = base / "real"
    proc = subprocess.run(
        [sys.executable, "-m", CLI_MODULE, "run", "smoke", "--max-duration", "4", "--method", "all", "--out",
         str(real), "--cache-dir", str(base / "cache")],
        capture_output=True, text=True, cwd=ROOT, timeout=900, env={**__import__("os").environ, "MUJOCO_GL": "egl"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = base / "runs"
    for method in METHODS:
        shutil.copytree(real / method, runs / "a_real" / method)
        _shift_run(real / method, runs / "b_2m" / method, (1.2, 1.6), {"ok": 0.5, "degraded": 0.25, "lost": 0.25})
        _shift_run(real / method, runs / "c_20m" / method, (12.0, 16.0), {"ok": 0.0, "degraded": 0.0, "lost": 1.0})
    return runs


def test_report_aggregates_match_the_hand_computed_ones(sweep_folder):
    results = report.collect(sweep_folder)
    assert sorted({(r.world, r.method) for r in results}) == sorted(
        (w, m) for w in ("a_real", "b_2m", "c_20m") for m in METHODS)
    agg = report.aggregate(results)
    assert list(agg) == list(METHODS)
    for method in METHODS:
        real = json.loads((sweep_folder / "a_real" / method / "metrics.json").read_text())
        a = agg[method]
        assert a["worlds"] == 3
        lo, mid = sorted([real["ate_m"], 2.0])  # the third world's 20 m is the largest
        assert a["ate_median_m"] == pytest.approx(mid, abs=1e-5)
        assert a["ate_worst_m"] == pytest.approx(20.0, abs=1e-5)
        assert a["ate_p90_m"] == pytest.approx(mid + 0.8 * (20.0 - mid), abs=1e-5)  # linear between 2nd and 3rd
        lpes = sorted(json.loads((sweep_folder / w / method / "metrics.json").read_text())["lpe_m"]
                      for w in ("a_real", "b_2m", "c_20m"))
        assert a["lpe_median_m"] == pytest.approx(lpes[1]) and a["lpe_worst_m"] == pytest.approx(lpes[2])
        assert a["within_3m_mean"] == pytest.approx((real["within_3m"] + 1.0 + 0.0) / 3)
        assert a["within_5m_mean"] == pytest.approx((real["within_5m"] + 1.0 + 0.0) / 3)
        assert a["within_5m_min"] == 0.0
        assert a["lost_mean"] == pytest.approx((real["health_fraction"]["lost"] + 0.25 + 1.0) / 3)
        assert a["lost_worst"] == 1.0
        assert a["diverged"] == 1 + int(real["diverged"])  # 20 m to the end diverges; 2 m does not


def test_report_names_the_commit_the_runs_recorded(sweep_folder, tmp_path):
    from simimap.atomic import write_marker

    runs = tmp_path / "runs"
    shutil.copytree(sweep_folder, runs)
    marker = write_marker(runs / "a_real", "simimap sweep")  # the world folder's marker, as a sweep writes it
    recorded = json.loads(marker.read_text())["commit"]
    assert recorded and recorded != "unknown"  # the tests run from a git checkout
    for world in ("b_2m", "c_20m"):
        doc = json.loads(marker.read_text()) | {"commit": "abc1234"}
        (runs / world / ".simimap-result").write_text(json.dumps(doc))
    md = report.markdown(report.collect(runs), report.aggregate(report.collect(runs)))
    assert f"commit {', '.join(sorted({recorded, 'abc1234'}))};" in md


def test_error_curves_come_from_the_trajectories(sweep_folder):
    for method in METHODS:
        dist_m, err_m = report.error_along_distance(sweep_folder / "b_2m" / method)
        metrics = json.loads((sweep_folder / "b_2m" / method / "metrics.json").read_text())
        assert len(err_m) == metrics["frames"] and np.allclose(err_m, 2.0, atol=1e-5)
        assert dist_m[0] == 0.0 and np.all(np.diff(dist_m) >= 0.0)
        assert dist_m[-1] == pytest.approx(metrics["distance_m"], abs=1e-3)
        # the real run: its curve's mean is the run's own ATE (same trajectories, TUM rounding apart)
        real_dir = sweep_folder / "a_real" / method
        _, real_err = report.error_along_distance(real_dir)
        real = json.loads((real_dir / "metrics.json").read_text())
        est, gt = read_tum(real_dir / "estimate.tum").xyz_m, read_tum(real_dir / "groundtruth.tum").xyz_m
        assert float(np.mean(real_err)) == pytest.approx(ate(est, gt))
        assert ate(est, gt) == pytest.approx(real["ate_m"], abs=1e-4)


def test_report_files_header_and_tables(sweep_folder, tmp_path):
    md, md_path, json_path, png_path = report.write_report(sweep_folder, tmp_path / "rep")
    assert md_path.read_text().startswith(md)
    assert f"{__import__('os').cpu_count()} cores" in md and "commit " in md
    # the fixture's copies carry no marker: the header names this checkout's commit, as such
    git = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    assert git.stdout.strip() in md and "the runs record none" in md
    # aggregate rows: SimiMapPose first; the worst ATE and the divergence count as written
    agg_rows = [line for line in md.splitlines() if line.startswith(("| simimappose | 3 |", "| odometry | 3 |"))]
    assert len(agg_rows) == 2 and all("| 20.00 |" in row for row in agg_rows)
    assert all(row.endswith(("| 1/3 |", "| 2/3 |")) for row in agg_rows)
    per_world = [line for line in md.splitlines() if line.startswith(tuple(f"| b_2m | {m} |" for m in METHODS))]
    assert len(per_world) == 3 and all("| 2.00 |" in row for row in per_world)
    assert "| c_20m | summer | summer day | 15.0 |" in md  # the conditions table, from the run's config.toml
    # with the prior's own errors from config.toml's [prior_errors] (the field profile misregisters the map)
    prior = tomllib.loads((sweep_folder / "a_real" / "simimappose" / "config.toml").read_text())["prior_errors"]
    row = next(line for line in md.splitlines() if line.startswith("| c_20m | summer |"))
    assert row.endswith(f"| {prior['map_offset_rms_m']:.2f} | {prior['route_offset_rms_m']:.2f} |")
    assert f"misregistration along the true route, median over worlds {prior['map_offset_rms_m']:.2f} m RMS" in md
    data = json.loads(json_path.read_text())
    assert data["aggregate"]["simimappose"]["ate_worst_m"] == pytest.approx(20.0, abs=1e-5)
    assert png_path.stat().st_size > 10_000 and png_path.read_bytes()[:4] == b"\x89PNG"


def test_report_refuses_a_folder_without_results(tmp_path):
    (tmp_path / "empty_world").mkdir()
    with pytest.raises(ValueError, match="no <world>/<method>/metrics.json"):
        report.collect(tmp_path)
    with pytest.raises(ValueError, match="no such sweep output folder"):
        report.collect(tmp_path / "nope")
    assert report.main([str(tmp_path / "nope")]) == 2
    assert math.isnan(report._lost({}))


def test_the_error_against_the_maps_truth_is_the_estimate_against_the_truth_the_map_shows(sweep_folder):
    """metrics.json map_frame_ate_m: the mean distance from the estimate to where the (misregistered) prior map
    shows the truth; the smoke scene's field profile misregisters its map, so it differs from the ATE."""
    from sim.realism.route import shown_on_map
    from sim.world.generate import generate_world

    world = generate_world(load_scenario("smoke"))
    for method in METHODS:
        run = sweep_folder / "a_real" / method
        metrics = json.loads((run / "metrics.json").read_text())
        est, gt = read_tum(run / "estimate.tum").xy_yaw(), read_tum(run / "groundtruth.tum").xy_yaw()
        shown = shown_on_map(world, gt[:, :2])
        assert shown is not None and np.abs(shown - gt[:, :2]).max() > 0.1
        expected = float(np.mean(np.linalg.norm(est[:, :2] - shown, axis=1)))
        assert metrics["map_frame_ate_m"] == pytest.approx(expected, abs=1e-3)  # TUM's rounding apart
        assert abs(metrics["map_frame_ate_m"] - metrics["ate_m"]) > 1e-3
    agg = report.aggregate(report.collect(sweep_folder))
    assert agg["odometry"]["map_frame_ate_median_m"] > 0


def test_map_frame_error_splits_along_and_across_the_track():
    """benchmarks/map_frame_error.py --parts: an estimate 1.5 m ahead and 0.5 m left of a vehicle driving north,
    then east (a right-angle turn), reads +1.5 along and +0.5 across on both legs; behind and right read negative."""
    mfe = _load("map_frame_error")
    north = np.stack([np.zeros(50), np.arange(50.0)], axis=1)
    east = np.stack([np.arange(1.0, 51.0), np.full(50, 49.0)], axis=1)
    shown = np.concatenate([north, east])
    heading = np.concatenate([np.tile([0.0, 1.0], (50, 1)), np.tile([1.0, 0.0], (50, 1))])
    left = np.stack([-heading[:, 1], heading[:, 0]], axis=1)
    legs = np.r_[0:45, 55:100]  # away from the corner, where the direction of travel is one leg's
    e = mfe.along_across(shown + 1.5 * heading + 0.5 * left, shown)
    np.testing.assert_allclose(e[legs], np.tile([1.5, 0.5], (len(legs), 1)), atol=1e-9)
    e = mfe.along_across(shown - 2.0 * heading - 1.0 * left, shown)
    np.testing.assert_allclose(e[legs], np.tile([-2.0, -1.0], (len(legs), 1)), atol=1e-9)
