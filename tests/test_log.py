"""Sensor logs: bitwise round trip, atomic replacement, clear errors on bad paths."""

from __future__ import annotations

import json

import numpy as np
import pytest

from simimap.logio import LogError, frames_equal, read_log, write_log
from simimap.types import (
    CameraImage,
    CameraModel,
    Frame,
    GnssFix,
    ImuSamples,
    LidarModel,
    LidarScan,
    Modality,
    SensorRig,
    TruthState,
)


def _rig() -> SensorRig:
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 1.9]
    K = np.array([[200.0 / 3, 0, 160.5], [0, 200.0 / 3, 100.25], [0, 0, 1]])
    cams = tuple(
        CameraModel(f"{side}_{m.value}", m, 32, 20, K, np.eye(4) * (1 + 1e-17), 10.0)
        for side in ("front", "left") for m in (Modality.RGB, Modality.IR)
    )
    return SensorRig(LidarModel(T, 16, 64, 10.0, 100.0, 1.0), cams, np.eye(4), 200.0)


def _frames(rng: np.random.Generator, n: int = 4) -> list[Frame]:
    rig = _rig()
    out = []
    for i in range(n):
        t = 0.1 * (i + 1) + 1e-13 * rng.standard_normal()
        npts = int(rng.integers(50, 200))
        scan = None if i == 2 else LidarScan(
            t, rng.standard_normal((npts, 3)) * 30, t - 0.1 * rng.random(npts),
            rng.integers(0, 16, npts).astype(np.uint16))
        imgs = tuple(
            CameraImage(t - 0.01, c.name, rng.integers(0, 256, (20, 32, 3), dtype=np.uint8))
            for c in rig.cameras if not (i == 1 and c.name == "left_ir")  # a dropped camera frame
        )
        m = 20
        imu = ImuSamples(t - 0.1 + np.arange(m) / 200.0, rng.standard_normal((m, 3)),
                         rng.standard_normal((m, 3)))
        gnss = None if i == 3 else GnssFix(t, 38.6 + 1e-9 * rng.random(), 105.9 + rng.random() * 1e-7, 1234.5,
                                           float(rng.uniform(-np.pi, np.pi)), 0.02)
        T = np.eye(4)
        T[:3, 3] = rng.standard_normal(3) * 100
        out.append(Frame(i, t, scan, imgs, imu, gnss, TruthState(t, T, rng.standard_normal(3))))
    return out


def test_round_trip_is_bitwise_exact(tmp_path):
    rng = np.random.default_rng(0)
    frames = _frames(rng)
    meta = {"scenario": {"name": "smoke", "seed": 3}, "note": "ünïcode", "x": 0.1 + 0.2}
    p = write_log(tmp_path / "log1", _rig(), iter(frames), meta)
    lg = read_log(p)
    assert len(lg) == len(frames) and lg.metadata == meta
    back = list(lg)
    for a, b in zip(frames, back, strict=True):
        assert frames_equal(a, b)
    assert back[2].scan is None and back[3].gnss is None and back[1].image("left_ir") is None
    r0, r1 = _rig(), lg.rig
    assert np.array_equal(r0.lidar.T_base_lidar, r1.lidar.T_base_lidar)
    assert [c.name for c in r0.cameras] == [c.name for c in r1.cameras]
    for c0, c1 in zip(r0.cameras, r1.cameras, strict=True):
        assert c0.modality is c1.modality and np.array_equal(c0.K, c1.K)
        assert c0.T_base_cam.tobytes() == c1.T_base_cam.tobytes()
    assert frames_equal(lg.frame(3), frames[3])


def test_one_modality_and_read_ahead_give_the_same_frames(tmp_path):
    """Log.with_cameras keeps one modality's cameras (rig and images; the others' PNGs are not read); frames read
    ahead by a thread are the frames read in the caller's thread; a damaged frame raises at its place in both."""
    rng = np.random.default_rng(1)
    frames = _frames(rng, n=6)
    lg = read_log(write_log(tmp_path / "log", _rig(), iter(frames), {}))
    ir = lg.with_cameras(Modality.IR)
    assert [c.name for c in ir.rig.cameras] == ["front_ir", "left_ir"]
    for a, b in zip(frames, ir.frames(read_ahead=2), strict=True):
        assert [im.camera for im in b.images] == [im.camera for im in a.images if im.camera.endswith("_ir")]
        for im in b.images:
            np.testing.assert_array_equal(im.pixels, a.image(im.camera).pixels)
    for a, b in zip(lg.frames(), lg.frames(read_ahead=3), strict=True):
        assert frames_equal(a, b)
    (tmp_path / "log" / "frames" / "000004.front_rgb.png").unlink()  # an RGB image lost
    assert len(list(ir.frames(read_ahead=2))) == 6  # not read for the IR cameras
    got = []
    with pytest.raises(LogError, match="000004.front_rgb.png: image missing"):
        for f in lg.frames(read_ahead=2):
            got.append(f.index)
    assert got == [0, 1, 2, 3]


def test_frames_equal_detects_a_one_bit_change():
    rng = np.random.default_rng(1)
    a = _frames(rng, 1)[0]
    pts = a.scan.points_lidar_m.copy()
    pts[0, 0] = np.nextafter(pts[0, 0], np.inf)
    b = Frame(a.index, a.t_s, LidarScan(a.scan.t_s, pts, a.scan.t_point_s, a.scan.ring), a.images, a.imu,
              a.gnss, a.truth)
    assert frames_equal(a, a) and not frames_equal(a, b)


def test_interrupted_write_leaves_the_existing_log_intact(tmp_path):
    rng = np.random.default_rng(2)
    frames = _frames(rng)
    p = write_log(tmp_path / "log", _rig(), frames, {"v": 1})

    def broken():
        yield frames[0]
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_log(p, _rig(), broken(), {"v": 2}, overwrite=True)
    lg = read_log(p)
    assert lg.metadata == {"v": 1} and len(lg) == 4
    assert all(frames_equal(a, b) for a, b in zip(frames, lg, strict=True))
    assert sorted(x.name for x in tmp_path.iterdir()) == ["log"]  # no temporary left behind
    write_log(p, _rig(), frames[:2], {"v": 3}, overwrite=True)
    assert read_log(p).metadata == {"v": 3} and len(read_log(p)) == 2


def test_bad_paths_and_inputs_give_clear_errors(tmp_path):
    rng = np.random.default_rng(3)
    frames = _frames(rng, 1)
    with pytest.raises(LogError, match="no such sensor log"):
        read_log(tmp_path / "nope")
    (tmp_path / "afile").write_text("x")
    with pytest.raises(LogError, match="is a file"):
        read_log(tmp_path / "afile")
    (tmp_path / "adir").mkdir()
    with pytest.raises(LogError, match="not a sensor log"):
        read_log(tmp_path / "adir")
    with pytest.raises(LogError, match="not a sensor log"):
        write_log(tmp_path / "adir", _rig(), frames, {})
    with pytest.raises(LogError, match="does not exist"):
        write_log(tmp_path / "missing" / "log", _rig(), frames, {})
    with pytest.raises(LogError, match="JSON"):
        write_log(tmp_path / "l2", _rig(), frames, {"a": object()})
    p = write_log(tmp_path / "l3", _rig(), frames, {})
    with pytest.raises(LogError, match="already holds"):
        write_log(p, _rig(), frames, {})
    h = json.loads((p / "log.json").read_text())
    h["version"] = 99
    (p / "log.json").write_text(json.dumps(h))
    with pytest.raises(LogError, match="version 99"):
        read_log(p)
    h["version"] = 1
    (p / "log.json").write_text(json.dumps(h))
    (p / "frames" / "000000.npz").unlink()
    with pytest.raises(LogError, match="frame file missing"):
        list(read_log(p))


def test_live_simulation_frames_round_trip(tmp_path):
    """The frames a live Simulation produced (LiDAR, six cameras, IMU, GNSS, truth) come back bitwise."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim.scenario import load_scenario
    from sim.simulation import Simulation

    sc = load_scenario("smoke").with_overrides(**{
        "sensors.lidar.beams": 16, "sensors.lidar.azimuth_steps": 128,
        "sensors.camera.width_px": 64, "sensors.camera.height_px": 40, "realism.profile": "ideal"})
    s = Simulation(sc, seed=4)
    live = [s.step_frame() for _ in range(3)]
    assert all(f.scan is not None and len(f.images) == 6 and f.truth is not None for f in live)
    p = write_log(tmp_path / "drive", s.rig, live, {"scenario": sc.model_dump(mode="json"), "seed": 4})
    lg = read_log(p)
    assert all(frames_equal(a, b) for a, b in zip(live, lg, strict=True))
    assert lg.metadata["scenario"]["name"] == "smoke"
    assert [c.name for c in lg.rig.cameras] == [c.name for c in s.rig.cameras]
    for c0, c1 in zip(s.rig.cameras, lg.rig.cameras, strict=True):
        assert c0.K.tobytes() == c1.K.tobytes() and c0.T_base_cam.tobytes() == c1.T_base_cam.tobytes()
