"""The CLI contract: one-line errors and non-zero exits on bad input, and the smoke scenario end to end."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simimap.results import MethodMetrics

ROOT = Path(__file__).resolve().parents[1]


def simimap(*args: str, cwd: Path = ROOT, timeout: float = 900, startup: str = "") -> subprocess.CompletedProcess:
    """The `simimap` CLI in a subprocess (`python -m testbed.cli`); `startup`: Python run before it loads."""
    cmd = [sys.executable, "-m", "testbed.cli", *args]
    if startup:
        cmd = [sys.executable, "-c", f"{startup}\nimport sys\nfrom testbed.cli import main\nsys.exit(main())",
               *args]
    return subprocess.run(
        cmd, capture_output=True, text=True, cwd=cwd, timeout=timeout,
        env={**__import__("os").environ, "MUJOCO_GL": "egl"},
    )


def _one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


def test_missing_scene_is_a_one_line_error(tmp_path):
    msg = _one_line_error(simimap("run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")))
    assert "nope.toml" in msg and "no such scenario" in msg


def test_invalid_scene_names_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[drive]\nspeed_m_s = -3\n')
    msg = _one_line_error(simimap("world", str(bad), "--out", str(tmp_path / "o")))
    assert "bad.toml" in msg and "drive.speed_m_s" in msg


def test_non_empty_out_dir_is_refused_and_kept(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    msg = _one_line_error(simimap("run", "smoke", "--out", str(out)))
    assert "--force" in msg
    assert (out / "keep.txt").read_text() == "precious"


def test_unknown_method_is_rejected(tmp_path):
    proc = simimap("run", "smoke", "--method", "magic", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "magic" in proc.stderr


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke") / "run"
    proc = simimap("run", "smoke", "--method", "all", "--out", str(out), "--cache-dir", str(out.parent / "cache"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc


def test_smoke_run_writes_the_output_contract(smoke_run):
    out, proc = smoke_run
    assert "simimappose" in proc.stdout and "ate_m" in proc.stdout
    for method in ("simimappose", "colormappose", "odometry"):
        d = out / method
        for name in ("metrics.json", "estimate.tum", "groundtruth.tum", "odometry.tum", "trajectory.png",
                     "config.toml"):
            assert (d / name).is_file(), f"{d / name} missing"
        text = (d / "metrics.json").read_text()
        assert list(json.loads(text)) == MethodMetrics.keys()  # every contract key, in the contract's order
        metrics = MethodMetrics.read(d)  # extra="forbid": no key beyond the model's
        assert metrics.to_json() == text
        assert metrics.method == method and metrics.scene == "smoke" and metrics.simulation is not None
        rows = [r for r in (d / "estimate.tum").read_text().splitlines() if r and not r.startswith("#")]
        assert len(rows) == metrics.frames and len(rows[0].split()) == 8


def test_smoke_run_localizes(smoke_run):
    """Honest bounds for 150 m: the paper-level accuracy target is for `default` (benchmarks); here the
    matching methods must at least stay on the trail and not diverge, starting 3 m off. A method that follows the
    field profile's map perfectly still carries its misregistration: the LPE bound is the map's stated CE90
    (sim.realism.georegistration.stated_ce90_m, 2.40 m; 1.5 m from the ideal testbed until session 14)."""
    from sim.realism.map_config import GeoregistrationConfig
    from simimap.geo import CE90_PER_SIGMA

    out, _ = smoke_run
    simi = json.loads((out / "simimappose" / "metrics.json").read_text())
    assert 100 <= simi["distance_m"] <= 200
    assert not simi["diverged"]
    assert simi["ate_m"] < 3.0, simi
    geo = GeoregistrationConfig()
    assert simi["lpe_m"] < CE90_PER_SIGMA * math.hypot(geo.offset_std_m, geo.warp_rms_m), simi


def test_dead_reckoning_starts_at_the_fix_and_heights_are_the_estimators_own(smoke_run):
    """The odometry baseline starts where a real run starts, at the first GNSS fix (RTK: centimetres), while the
    matching methods start from the scenario's 3 m prior; estimate.tum's heights are the odometry's, not a copy
    of the truth's."""
    out, _ = smoke_run

    def rows(method: str, name: str) -> np.ndarray:
        return np.array([[float(v) for v in r.split()] for r in (out / method / name).read_text().splitlines()
                         if r and not r.startswith("#")])

    gt = rows("odometry", "groundtruth.tum")
    first_error_m = {m: float(np.hypot(*(rows(m, "estimate.tum")[0, 1:3] - gt[0, 1:3]))) for m in
                     ("odometry", "colormappose")}
    assert first_error_m["odometry"] < 0.2, first_error_m
    assert first_error_m["colormappose"] > 2.0, first_error_m
    est_z, gt_z = rows("simimappose", "estimate.tum")[:, 3], gt[:, 3]
    assert not np.array_equal(est_z, gt_z)
    assert np.array_equal(est_z, rows("simimappose", "odometry.tum")[:, 3])
    assert np.max(np.abs(est_z - gt_z)) < 5.0  # the LIO's climb over 150 m, from the fix's height


@pytest.fixture(scope="module")
def smoke_log(tmp_path_factory) -> Path:
    """A 1.5 s sensor log of the smoke scenario (16 frames)."""
    log_dir = tmp_path_factory.mktemp("smoke_log") / "log"
    rec = simimap("record", "smoke", "--max-duration", "1.5", "--out", str(log_dir))
    assert rec.returncode == 0, rec.stderr[-2000:]
    return log_dir


def test_record_then_replay_matches_the_live_run(smoke_log, tmp_path):
    """A recorded log replays to exactly the estimates of the live run (odometry: no map needed)."""
    rep = simimap("replay", str(smoke_log), "--method", "odometry", "--out", str(tmp_path / "replay"))
    assert rep.returncode == 0, rep.stderr[-2000:]
    live = simimap("run", "smoke", "--max-duration", "1.5", "--method", "odometry", "--out", str(tmp_path / "live"))
    assert live.returncode == 0, live.stderr[-2000:]
    a = (tmp_path / "replay" / "estimate.tum").read_text()
    b = (tmp_path / "live" / "estimate.tum").read_text()
    assert a == b  # also proves the replay starts with the live run's initial error (the log's scenario's)
    assert 15 <= len([r for r in a.splitlines() if not r.startswith("#")]) <= 16


BLOCK_SIMULATOR = 'import sys\nsys.modules["mujoco"] = None\nsys.modules["gymnasium"] = None'


def test_replay_runs_without_mujoco_and_gymnasium(smoke_log, tmp_path):
    """`simimap replay` with every method, in a process where importing mujoco or gymnasium fails (as on a
    machine without them): the whole localization stack runs on the log alone."""
    out = tmp_path / "replay"
    proc = simimap("replay", str(smoke_log), "--method", "all", "--out", str(out),
                   "--cache-dir", str(tmp_path / "cache"), startup=BLOCK_SIMULATOR)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for method in ("simimappose", "colormappose", "odometry"):
        metrics = MethodMetrics.read(out / method)
        assert 15 <= metrics.frames <= 16 and metrics.simulation is None and metrics.scene == "smoke"
    # the blocking is real: the simulating commands fail in the same kind of process
    proc = simimap("record", "smoke", "--max-duration", "0.5", "--out", str(tmp_path / "log"),
                   startup=BLOCK_SIMULATOR)
    assert proc.returncode != 0 and ("mujoco" in proc.stderr or "gymnasium" in proc.stderr), proc.stderr[-2000:]


def test_packaged_sweep_suites_validate():
    from testbed.sweep import load_suite

    for path in sorted((ROOT / "benchmarks" / "suites").glob("*.toml")):
        suite = load_suite(path)
        assert suite.runs and len({r.label for r in suite.runs}) == len(suite.runs), path


def test_sweep_runs_each_run_through_an_experiment(tmp_path):
    """A one-run suite: the run's results directory, and sweep.json rows equal to its metrics.json plus the label."""
    suite = tmp_path / "suite.toml"
    suite.write_text('name = "tiny"\nscene = "smoke"\n[[runs]]\nlabel = "short"\nmethod = "odometry"\n'
                     "max_duration_s = 1.0\n")
    proc = simimap("sweep", str(suite), "--out", str(tmp_path / "o"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads((tmp_path / "o" / "sweep.json").read_text())
    metrics = MethodMetrics.read(tmp_path / "o" / "short")
    assert rows == [{"label": "short", **json.loads(metrics.to_json())}]
    assert metrics.method == "odometry" and 10 <= metrics.frames <= 11
    assert "| short | odometry |" in proc.stdout and proc.stdout.startswith("## tiny")


def test_bad_sweep_suite_is_a_one_line_error(tmp_path):
    bad = tmp_path / "suite.toml"
    bad.write_text('name = "x"\n[[runs]]\nlabel = "a"\nmethd = "all"\n')
    msg = _one_line_error(simimap("sweep", str(bad), "--out", str(tmp_path / "o")))
    assert "suite.toml" in msg and "methd" in msg


def test_progress_lines_for_a_log_file(monkeypatch, capsys):
    """Without a terminal, long runs print a progress line (count, share, time left) every PROGRESS_EVERY_S."""
    from testbed import progress

    monkeypatch.setattr(progress, "PROGRESS_EVERY_S", 0.0)
    p = progress.ProgressLines(total=4)
    for _ in range(2):
        p.tick()
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and err[-1].startswith("localize: 2/4 frames (50 %)") and "min left" in err[-1]
    for _ in range(3):  # past the estimated total: a count, never a negative time left
        p.tick()
    err = capsys.readouterr().err.splitlines()
    assert err[-1].startswith("localize: 5 frames,") and "left" not in err[-1]
    monkeypatch.setattr(progress, "PROGRESS_EVERY_S", 3600.0)
    p.tick()
    assert capsys.readouterr().err == ""


TIMING_KEYS = {"wall_s", "realtime_factor", "stage_ms", "sim_wall_s", "prior_wall_s", "sim_realtime_factor"}


def test_same_seed_same_numbers_at_one_and_two_threads_in_a_worker_or_not(tmp_path):
    """Two runs of one scenario and seed, one with every library on 1 thread and the simulation in its worker
    process (the default), one on 2 threads and the simulation in the localizer's process, write the same
    metrics.json (timing keys aside) and the same trajectories, byte for byte, for every method."""
    outs = []
    for threads, where in (("1", ()), ("2", ("--sim-in-process",))):
        out = tmp_path / f"t{threads}"
        proc = simimap("--threads", threads, "run", "smoke", "--method", "all", "--max-duration", "8", *where,
                       "--out", str(out), "--cache-dir", str(tmp_path / "cache"))
        assert proc.returncode == 0, proc.stderr[-3000:]
        outs.append(out)
    for method in ("simimappose", "colormappose", "odometry"):
        a, b = (json.loads((o / method / "metrics.json").read_text()) for o in outs)
        assert a["frames"] >= 70
        drop = lambda m: json.dumps({k: v for k, v in m.items() if k not in TIMING_KEYS}, sort_keys=True)  # noqa: E731
        assert drop(a) == drop(b), method
        for name in ("estimate.tum", "odometry.tum"):
            assert (outs[0] / method / name).read_bytes() == (outs[1] / method / name).read_bytes(), (method, name)


def test_every_flags_help_says_its_default():
    """Issue 18 item 5: each option of every command says its default (or that it is required)."""
    import argparse

    from testbed.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    commands = {"simimap": parser, **sub.choices}
    assert {"run", "replay", "record", "world", "sweep", "train-similarity", "convert", "localize"} <= set(commands)
    missing = [f"{name} {'/'.join(a.option_strings)}" for name, p in commands.items() for a in p._actions
               if a.option_strings and not isinstance(a, argparse._HelpAction | argparse._VersionAction)
               and "(default:" not in (a.help or "") and "(required)" not in (a.help or "")]
    assert missing == []


@pytest.mark.parametrize("damage", ["truncated", "bit_flipped"])
def test_a_damaged_frame_in_a_log_is_a_one_line_error(smoke_log, tmp_path, damage):
    """A truncated or bit-flipped frame file ends replay with exit 2 and a line naming the file, no traceback."""
    import shutil

    log_dir = tmp_path / "log"
    shutil.copytree(smoke_log, log_dir)
    frame = log_dir / "frames" / "000003.npz"
    data = bytearray(frame.read_bytes())
    if damage == "truncated":
        data = data[: len(data) // 3]
    else:
        for i in range(len(data) // 4, len(data) // 2, 97):  # inside the compressed members
            data[i] ^= 0xFF
    frame.write_bytes(bytes(data))
    msg = _one_line_error(simimap("replay", str(log_dir), "--method", "odometry", "--out", str(tmp_path / "o")))
    assert "000003.npz" in msg and "unreadable frame file" in msg


@pytest.mark.parametrize("flag", ["--cache-dir", "--save-bev"])
def test_a_file_where_a_folder_is_wanted_is_a_one_line_error(tmp_path, flag):
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    msg = _one_line_error(simimap("run", "smoke", "--max-duration", "0.3", "--method", "simimappose", flag,
                                  str(a_file), "--out", str(tmp_path / "o")))
    assert flag in msg and "a_file" in msg and "not a folder" in msg
    assert a_file.read_text() == "not a folder"


def test_version():
    from importlib.metadata import version

    proc = simimap("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"simimap {version('simimappose')}"


def test_preset_paper_is_selectable_and_recorded(tiny_log, tmp_path):
    """--preset paper runs the paper's configuration exactly (METHOD_PRESETS["paper"]) and says so in config.toml;
    the default is the tuned one."""
    import tomllib

    from simimap.methods import METHOD_PRESETS, MethodConfig
    from testbed.cli import main

    for preset in ("paper", "tuned"):
        out = tmp_path / preset
        assert main(["replay", str(tiny_log), "--method", "colormappose", "--preset", preset, "--out", str(out)]) == 0
        method = tomllib.loads((out / "config.toml").read_text())["localization"]["method"]
        expected = METHOD_PRESETS["paper"] if preset == "paper" else MethodConfig()
        assert MethodConfig.model_validate(method) == expected
    assert METHOD_PRESETS["paper"] != MethodConfig()


def test_a_suite_run_sets_method_config_keys_and_a_bad_one_is_named(tmp_path):
    """[runs] method_config merges key by key into MethodConfig (the rest keeps its defaults); an unknown or bad key
    is a one-line error naming it, before any run starts."""
    from simimap.recovery import RecoveryConfig
    from testbed.sweep import SweepRun

    run = SweepRun(label="r", method_config={"recovery": {"enabled": True, "radius_m": 30.0}})
    method = run.pipeline_overrides()["method"]
    assert method["recovery"]["enabled"] is True and method["recovery"]["radius_m"] == 30.0
    assert method["recovery"]["retry_s"] == RecoveryConfig().retry_s and method["pf_preset"] == "sharp"
    assert SweepRun(label="r").pipeline_overrides() is None
    # preset = "paper" is --preset paper; method_config keys go over it
    from simimap.methods import METHOD_PRESETS, MethodConfig

    paper = SweepRun(label="r", preset="paper", method_config={"recovery": {"radius_m": 30.0}})
    expected = METHOD_PRESETS["paper"].model_copy(
        update={"recovery": METHOD_PRESETS["paper"].recovery.model_copy(update={"radius_m": 30.0})})
    assert MethodConfig.model_validate(paper.pipeline_overrides()["method"]) == expected
    with pytest.raises(ValueError, match="preset 'fast'"):
        SweepRun(label="r", preset="fast").pipeline_overrides()
    bad = tmp_path / "suite.toml"
    bad.write_text('name = "x"\nscene = "smoke"\n[[runs]]\nlabel = "a"\nmethod = "odometry"\n'
                   'method_config = { recovery = { radius_m = -1.0 } }\n')
    msg = _one_line_error(simimap("sweep", str(bad), "--out", str(tmp_path / "o")))
    assert "suite.toml" in msg and "radius_m" in msg and not (tmp_path / "o" / "a").exists()
