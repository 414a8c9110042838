"""Issue 16: the bad-input corpus (tests/bad_inputs/manifest.toml), through the real CLI in
process (`testbed.cli.main`): each case ends with its exit status and message, never a traceback. The seeded fuzzing
is test_fuzz_inputs.py."""

import dataclasses
import json
import re
import shutil
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from bad_input_tools import assert_clean, run_cli, write_geotiff

from simimap.logio import HEADER, read_log, write_log
from simimap.results import MethodMetrics
from simimap.types import Frame, LidarScan

CORPUS = Path(__file__).resolve().parent / "bad_inputs"
CASES = tomllib.loads((CORPUS / "manifest.toml").read_text(encoding="utf-8"))["case"]


# ---------------------------------------------------------------------------------------------- GeoTIFF maps


def _truncated(path: Path, keep: float, **kwargs) -> None:
    write_geotiff(path, **kwargs)
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


MAPS: dict[str, Callable[[Path], object]] = {
    "no_crs": lambda p: write_geotiff(p, crs=None),
    "geographic": lambda p: write_geotiff(p, crs="EPSG:4326", px_m=0.00001),
    "other_zone": lambda p: write_geotiff(p, crs="EPSG:32633"),
    "coarse": lambda p: write_geotiff(p, px_m=10.0),
    "rotated": lambda p: write_geotiff(p, rotated=True),
    "float32": lambda p: write_geotiff(p, dtype="float32"),
    "truncated_header": lambda p: _truncated(p, 0.002),
    "truncated_data": lambda p: _truncated(p, 0.25, cover_m=3000.0),
    "elsewhere": lambda p: write_geotiff(p, offset_m=50_000.0),
    "not_a_tiff": lambda p: p.write_text("II* not really a TIFF\n"),
    "ce90_garbage": lambda p: write_geotiff(p, tags={"SIMIMAP_CE90_M": "two metres"}),
    "ce90_negative": lambda p: write_geotiff(p, tags={"SIMIMAP_CE90_M": "-1.5"}),
}


# ---------------------------------------------------------------------------------------------- log damage


def _rewrite(log_dir: Path, edit: Callable[[int, Frame], Frame | list[Frame] | None]) -> None:
    """Rewrite a log with its frames passed through `edit` (None: drop; a list: several frames)."""
    lg = read_log(log_dir)
    attachments = {p.name: p.read_bytes() for p in (log_dir / "attachments").iterdir()}
    frames = []
    for i, f in enumerate(lg.frames()):
        out = edit(i, f)
        frames += out if isinstance(out, list) else [] if out is None else [out]
    write_log(log_dir, lg.rig, frames, lg.metadata, overwrite=True, attachments=attachments)


def _scan(f: Frame, points: np.ndarray) -> Frame:
    n = len(points)
    s = f.scan
    return dataclasses.replace(f, scan=LidarScan(s.t_s, points, s.t_point_s[:n], s.ring[:n]))


def _edit_json(path: Path, edit: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _edit_header(log_dir: Path, edit: Callable[[dict], None]) -> None:
    _edit_json(log_dir / HEADER, edit)


def _frame_file(log_dir: Path, i: int) -> Path:
    return log_dir / "frames" / f"{i:06d}.npz"


def _drop_npz_key(path: Path, key: str) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != key}
    np.savez(path.with_suffix(""), **arrays)  # numpy adds the .npz back


def _bitflip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    for i in range(len(data) // 4, len(data) // 2, 97):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def _nan_scan(f: Frame) -> Frame:
    p = f.scan.points_lidar_m.copy()
    p[:] = np.nan
    return _scan(f, p)


LOG_DAMAGE: dict[str, Callable[[Path], object]] = {
    "truncate_frame": lambda d: _frame_file(d, 2).write_bytes(_frame_file(d, 2).read_bytes()[:500]),
    "bitflip_frame": lambda d: _bitflip(_frame_file(d, 2)),
    "delete_frame": lambda d: _frame_file(d, 3).unlink(),
    "frame_without_imu": lambda d: _drop_npz_key(_frame_file(d, 1), "imu_t_s"),
    "delete_image": lambda d: (d / "frames" / "000002.rgb_front.png").unlink(),
    "header_garbage": lambda d: (d / HEADER).write_text("{ not json"),
    "header_version": lambda d: _edit_header(d, lambda h: h.update(version=99)),
    "header_bad_calibration": lambda d: _edit_header(d, lambda h: h["rig"].update(T_base_imu=np.eye(3).tolist())),
    "metadata_incomplete": lambda d: _edit_header(d, lambda h: h["metadata"]["scenario"].pop("init")),
    "prior_garbage": lambda d: (d / "attachments" / "prior.json").write_bytes(b"\x00\xff garbage"),
    "prior_ce90_negative": lambda d: _edit_json(d / "attachments" / "prior.json", lambda m: m.update(ce90_m=-1.0)),
    "prior_image_garbage": lambda d: (d / "attachments" / "satellite.png").write_bytes(b"not a png"),
    "all_scans_nan": lambda d: _rewrite(d, lambda i, f: _nan_scan(f)),
    "all_scans_empty": lambda d: _rewrite(d, lambda i, f: _scan(f, np.zeros((0, 3)))),
    "all_times_equal": lambda d: _rewrite(d, lambda i, f: dataclasses.replace(f, t_s=1.0)),
    "truth_nan": lambda d: _rewrite(d, lambda i, f: f if i != 2 else dataclasses.replace(
        f, truth=dataclasses.replace(f.truth, T_map_base=np.full((4, 4), np.nan)))),
    "some_points_nan": lambda d: _rewrite(d, lambda i, f: f if i != 3 else _scan(
        f, np.where(np.arange(len(f.scan.points_lidar_m))[:, None] % 10 == 0, np.nan, f.scan.points_lidar_m))),
    "repeat_frame": lambda d: _rewrite(d, lambda i, f: [f, f] if i == 3 else f),
    "swap_frames": lambda d: _rewrite(d, lambda i, f: f if i != 4 else dataclasses.replace(f, t_s=f.t_s - 0.25)),
    "one_scan_empty": lambda d: _rewrite(d, lambda i, f: f if i != 3 else _scan(f, np.zeros((0, 3)))),
    "drop_camera_frames": lambda d: _rewrite(d, lambda i, f: f if i not in (2, 3) else dataclasses.replace(
        f, images=())),
    "imu_nan": lambda d: _rewrite(d, lambda i, f: f if i != 3 else dataclasses.replace(f, imu=dataclasses.replace(
        f.imu, gyro_rad_s=np.where(np.arange(len(f.imu))[:, None] == 1, np.nan, f.imu.gyro_rad_s)))),
}


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    """A copy of tests/bad_inputs with {corpus} filled in and the GeoTIFFs of MAPS written."""
    root = tmp_path_factory.mktemp("corpus") / "bad_inputs"
    shutil.copytree(CORPUS, root)
    for p in root.glob("*.toml"):
        raw = p.read_bytes()
        p.write_bytes(raw.replace(b"{corpus}", str(root).encode()))
    (root / "maps").mkdir()
    for name, make in MAPS.items():
        make(root / "maps" / f"{name}.tif")
    return root


def _args(case: dict, corpus: Path, out: Path, log: Path) -> list[str]:
    subs = {"{corpus}": str(corpus), "{out}": str(out), "{log}": str(log)}
    return [re.sub(r"\{corpus\}|\{out\}|\{log\}", lambda m: subs[m.group(0)], a) for a in case["args"]]


def test_the_manifest_is_complete():
    names = [c["name"] for c in CASES]
    assert len(names) == len(set(names)) and len(names) >= 60
    for c in CASES:
        assert set(c) <= {"name", "args", "exit", "message", "log_damage", "skipped"}, c["name"]
        assert c["exit"] in (0, 2) and (c.get("message") if c["exit"] == 2 else c.get("skipped")), c["name"]
        assert c.get("log_damage") is None or c["log_damage"] in LOG_DAMAGE, c["name"]
    used = {c.get("log_damage") for c in CASES}
    assert set(LOG_DAMAGE) <= used  # every recipe has its case


@pytest.mark.parametrize("case", CASES, ids=[c["name"] for c in CASES])
def test_bad_input_corpus(case, corpus, tiny_log, tmp_path, capsys):
    log = tmp_path / "log"
    shutil.copytree(tiny_log, log)
    if case.get("log_damage"):
        LOG_DAMAGE[case["log_damage"]](log)
    out = tmp_path / "out"
    before = sorted(p.relative_to(corpus).as_posix() for p in corpus.rglob("*"))
    rc, err = run_cli(capsys, _args(case, corpus, out, log))
    assert_clean(rc, err, case["name"])
    assert rc == case["exit"], f"{case['name']}: exit {rc}: {err[-2000:]}"
    if rc == 2:
        line = [ln for ln in err.strip().splitlines() if not ln.startswith("WARNING")][0]
        missing = [m for m in case["message"] if m not in line]
        assert not missing, f"{case['name']}: {missing} not in: {line}"
        assert not out.exists()  # a refused or failed command leaves no folder under --out
    else:
        metrics = MethodMetrics.read(out)
        assert set(case["skipped"]) <= set(metrics.input_skipped), metrics.input_skipped
        assert metrics.frames >= 4
    # nothing is written into the corpus (the inputs), nor beside --out but under it
    assert sorted(p.relative_to(corpus).as_posix() for p in corpus.rglob("*")) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["log", *(["out"] if rc == 0 else [])])
