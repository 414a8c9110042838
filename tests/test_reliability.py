"""Issue 16: results land whole and only replace this project's own folders; a sweep validates every run before
the first starts and resumes by the resolved config's key. The real CLI, in process."""

import io
import json
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

from simimap.atomic import RESULT_MARKER, archived_commit, code_commit, read_marker
from simimap.results import MethodMetrics
from testbed.cli import main


def _cli(capsys, *args: str) -> tuple[int, str]:
    """(exit status, stderr) of the CLI run in process."""
    capsys.readouterr()
    rc = main(list(args))
    return rc, capsys.readouterr().err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def _siblings(out: Path) -> list[str]:
    """Names beside `out` that a run may leave: its staging folders."""
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


def test_results_carry_the_marker_and_force_replaces_them_whole(tiny_log, tmp_path, capsys):
    out = tmp_path / "o"
    rc, err = _cli(capsys, "replay", str(tiny_log), "--method", "odometry", "--out", str(out))
    assert rc == 0, err
    marker = read_marker(out)
    assert marker is not None and marker["command"].startswith("simimap replay") and marker["config_key"]
    assert marker["commit"] == code_commit()  # the code that wrote it
    # a clean recording: the entry audit drops nothing and metrics.json keeps the contract's keys
    assert MethodMetrics.read(out).input_skipped == {}
    assert "input_skipped" not in json.loads((out / "metrics.json").read_text())
    (out / "stale.txt").write_text("from an earlier run")
    rc, err = _cli(capsys, "replay", str(tiny_log), "--method", "odometry", "--out", str(out))
    assert rc == 2 and "--force" in _one_line(err) and (out / "stale.txt").is_file()
    rc, err = _cli(capsys, "replay", str(tiny_log), "--method", "odometry", "--out", str(out), "--force")
    assert rc == 0, err
    assert not (out / "stale.txt").exists() and (out / "metrics.json").is_file()  # replaced whole, not merged
    assert read_marker(out)["config_key"] == marker["config_key"]  # same log, same config: same key
    assert _siblings(out) == []


def test_a_tree_exported_without_git_still_names_its_commit(tmp_path):
    """simimap/COMMIT holds git's export-subst placeholder: `git archive` writes the commit into it."""
    root = Path(__file__).resolve().parents[1]
    assert archived_commit(root / "simimap" / "COMMIT") == "unknown"  # the placeholder, in a checkout
    assert archived_commit(tmp_path / "missing") == "unknown"
    (tmp_path / "COMMIT").write_text("1a2b3c4\n")
    assert archived_commit(tmp_path / "COMMIT") == "1a2b3c4"
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    archive = subprocess.run(["git", "-C", str(root), "archive", "HEAD", "simimap/COMMIT"], capture_output=True)
    if head.returncode != 0 or archive.returncode != 0:
        pytest.skip("not a git checkout")
    member = tarfile.open(fileobj=io.BytesIO(archive.stdout)).extractfile("simimap/COMMIT")
    assert member.read().decode().strip() == head.stdout.strip()
    assert code_commit().split("+")[0] == head.stdout.strip()


def test_force_refuses_a_folder_without_the_marker(tiny_log, tmp_path, capsys):
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "chapter1.tex").write_text("precious")
    rc, err = _cli(capsys, "replay", str(tiny_log), "--method", "odometry", "--out", str(mine), "--force")
    msg = _one_line(err)
    assert rc == 2 and str(mine) in msg and RESULT_MARKER in msg and "choose another path" in msg
    assert sorted(p.name for p in mine.iterdir()) == ["chapter1.tex"]


def test_a_failed_run_leaves_the_earlier_result_untouched(tiny_log, tmp_path, capsys):
    out = tmp_path / "o"
    assert _cli(capsys, "replay", str(tiny_log), "--method", "odometry", "--out", str(out))[0] == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    damaged = tmp_path / "log"
    shutil.copytree(tiny_log, damaged)
    last = sorted((damaged / "frames").glob("*.npz"))[-1]
    last.write_bytes(last.read_bytes()[:100])  # fails at the end of the stream, after every other frame ran
    rc, err = _cli(capsys, "replay", str(damaged), "--method", "odometry", "--out", str(out), "--force")
    assert rc == 2 and last.name in _one_line(err)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert _siblings(out) == []
    fresh = tmp_path / "fresh"
    assert _cli(capsys, "replay", str(damaged), "--method", "odometry", "--out", str(fresh))[0] == 2
    assert not fresh.exists() and _siblings(fresh) == []  # no half-written folder under the --out name


def _suite(path: Path, runs: list[str], name: str = "tiny") -> Path:
    body = "".join(f"[[runs]]\n{r}\n" for r in runs)
    path.write_text(f'name = "{name}"\nscene = "smoke"\n{body}')
    return path


@pytest.mark.parametrize(("runs", "needles"), [
    (['label = "a"\nmethod = "odometry"', 'label = "b"\nmethod = "magic"'], ["run 2", "'b'", "magic"]),
    (['label = "a"\nmethod = "odometry"', 'label = "b"\ndrive_season = "monsoon"'], ["run 2", "drive.season"]),
    (['label = "a"\nmethod = "odometry"', 'label = "b"\nscene = "nowhere"'], ["run 2", "nowhere"]),
    (['label = "same"\nmethod = "odometry"', 'label = "x"', 'label = "same"'],
     ["runs 1 and 3", "'same'", "own label"]),
    (['label = "../outside"'], ["runs.0.label", "plain folder name"]),
    (['label = "/tmp/abs"'], ["runs.0.label", "plain folder name"]),
])
def test_a_sweep_validates_every_run_before_the_first_starts(tmp_path, capsys, runs, needles):
    suite = _suite(tmp_path / "suite.toml", runs)
    out = tmp_path / "o"
    rc, err = _cli(capsys, "sweep", str(suite), "--out", str(out))
    msg = _one_line(err)
    assert rc == 2 and "suite.toml" in msg and all(n in msg for n in needles), msg
    assert not out.exists()  # nothing ran, nothing was written
    assert not (tmp_path / "outside").exists()


def test_sweep_resume_skips_finished_runs_and_reruns_changed_ones(tmp_path, capsys):
    out = tmp_path / "o"
    suite = _suite(tmp_path / "suite.toml", ['label = "a"\nmethod = "odometry"\nmax_duration_s = 0.5',
                                             'label = "b"\nmethod = "odometry"\nmax_duration_s = 0.5'])
    rc, err = _cli(capsys, "sweep", str(suite), "--out", str(out))
    assert rc == 0, err
    first = {label: (out / label / "metrics.json").stat().st_mtime_ns for label in "ab"}
    keys = {label: read_marker(out / label)["config_key"] for label in "ab"}
    rows = json.loads((out / "sweep.json").read_text())
    rc, err = _cli(capsys, "sweep", str(suite), "--out", str(out))
    assert rc == 2 and "--resume" in _one_line(err)
    rc, err = _cli(capsys, "sweep", str(suite), "--out", str(out), "--resume")
    assert rc == 0, err
    assert {label: (out / label / "metrics.json").stat().st_mtime_ns for label in "ab"} == first  # both skipped
    assert json.loads((out / "sweep.json").read_text()) == rows  # the table from the finished runs
    _suite(suite, ['label = "a"\nmethod = "odometry"\nmax_duration_s = 0.5',
                   'label = "b"\nmethod = "odometry"\nmax_duration_s = 0.6'])
    rc, err = _cli(capsys, "sweep", str(suite), "--out", str(out), "--resume")
    assert rc == 0, err
    assert (out / "a" / "metrics.json").stat().st_mtime_ns == first["a"]  # unchanged: skipped
    assert (out / "b" / "metrics.json").stat().st_mtime_ns != first["b"]  # its config changed: rerun
    assert read_marker(out / "b")["config_key"] != keys["b"]
    assert [r["label"] for r in json.loads((out / "sweep.json").read_text())] == ["a", "b"]


def test_sweep_force_replaces_only_a_marked_sweep(tmp_path, capsys):
    suite = _suite(tmp_path / "suite.toml", ['label = "a"\nmethod = "odometry"\nmax_duration_s = 0.3'])
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    rc, err = _cli(capsys, "sweep", str(suite), "--out", str(mine), "--force")
    assert rc == 2 and RESULT_MARKER in _one_line(err) and (mine / "notes.txt").is_file()
    rc, err = _cli(capsys, "sweep", str(suite), "--out", str(mine), "--resume")
    assert rc == 2 and "no sweep to resume" in _one_line(err)
    out = tmp_path / "o"
    assert _cli(capsys, "sweep", str(suite), "--out", str(out))[0] == 0
    (out / "old_run").mkdir()
    assert _cli(capsys, "sweep", str(suite), "--out", str(out), "--force")[0] == 0
    assert not (out / "old_run").exists() and (out / "a" / "metrics.json").is_file() and _siblings(out) == []


def test_the_scenario_lidar_check_uses_the_odometry_minimum():
    from sim.scenario import ODOMETRY_MIN_POINTS, LidarConfig, SensorsConfig
    from simimap.odometry import OdometryConfig

    assert ODOMETRY_MIN_POINTS == OdometryConfig().min_points
    # 4 beams over +-22.5 deg: the two downward ones hit flat ground at 4.6 and 14.4 m from 1.9 m up, 64 columns
    small = LidarConfig(beams=4, azimuth_steps=64, dropout=0.0)
    assert small.ground_returns_per_scan() == 2 * 64
    with pytest.raises(ValueError, match="ground returns"):
        SensorsConfig(lidar=small)
    # a 6 m max range keeps only the 4.6 m ring; with 512 columns the two rings serve
    assert LidarConfig(beams=4, azimuth_steps=64, max_range_m=6.0, dropout=0.0).ground_returns_per_scan() == 64
    SensorsConfig(lidar=LidarConfig(beams=4, azimuth_steps=512))


def test_reconverged_is_under_3_m_and_under_5_m_from_then_on():
    """benchmarks/bench_reliability.py's time to reconverge, issue 16's definition, by hand."""
    import sys

    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_reliability import reconverge_s

    t = np.arange(10.0)
    assert reconverge_s(t, np.array([9, 9, 2, 4, 4.5, 2, 1, 1, 1, 1.0]), 1.0) == 1.0  # 3-5 m after is fine
    assert reconverge_s(t, np.array([9, 9, 2, 6, 4.5, 2, 1, 1, 1, 1.0]), 1.0) == 4.0  # 6 m: from after it
    assert reconverge_s(t, np.array([1.0] * 10), 0.0) == 0.0
    assert np.isnan(reconverge_s(t, np.array([1, 1, 1, 1, 1, 1, 1, 1, 1, 7.0]), 0.0))
    assert np.isnan(reconverge_s(t, np.array([1.0] * 10), 20.0))
