"""Fault injection (sim.faults, issue 16 item 2): each kind does what it says inside its window and nothing outside
it, a scenario without faults gives the frames it gave before faults existed, and bad schedules are one-line
errors naming the file and the key."""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from synthetic_world import ensure_appearance, make_world

from sim.faults.config import CAMERA_NAMES
from sim.faults.inject import FrameFaults, fault_report, spike_directions
from sim.scenario import ScenarioError, load_scenario, validate_scenario
from sim.simulation import Simulation
from sim.ugv import constants as C
from sim.world.build import SceneConfig
from simimap.types import CameraImage, Frame, ImuSamples, LidarScan

ensure_appearance()

ROOT = Path(__file__).resolve().parents[1]
SCENE_CFG = SceneConfig(corridor_m=50.0, render_radius_m=40.0)
# frames_sha of the first 5 frames of _scenario() under the ideal profile on make_world(60 m) (cameras on), measured
# on the code before sim.faults existed (commit 318eab9, session 7: under the field profile the frames change with
# every new field effect, under ideal they must not): a scenario without faults must still give exactly these.
# Recomputed on 318eab9 in session 8 with the libraries of constraints.txt (the value for session 7's libraries
# was fb605e58...)
# Since the render tiles are streamed into mesh slots the pixels differ from 318eab9's by float32 rounding (see
# tests/test_realism.py), so the digest without pixels (recomputed on 318eab9 with pixels=False) is the anchor to
# the code before sim.faults, and the pixels' digest is pinned from the slot commit on.
CLEAN_FRAMES_NO_PIXELS_SHA256 = "57d04e46c7e4be7d5b0fad0b7d6b4918c4b8b30563ef78c58afc66ca93a0a49c"
CLEAN_FRAMES_SHA256 = "9d9496183588f0f92587af10bc5dabb8e5c399441ac480783bed36c2647e9073"


def _scenario(cameras: bool = True, **overrides):
    return load_scenario("smoke").with_overrides(**{
        "sensors.cameras_enabled": cameras, "sensors.lidar.beams": 16, "sensors.lidar.azimuth_steps": 128,
        "sensors.camera.width_px": 96, "sensors.camera.height_px": 64, **overrides})


@pytest.fixture(scope="module")
def world():
    return make_world(length_m=60.0, relief_m=2.0, scenario=_scenario())


def frames_sha(frames: list[Frame], pixels: bool = True) -> str:
    h = hashlib.sha256()
    for f in frames:
        h.update(np.float64(f.t_s).tobytes())
        h.update(np.int64(f.index).tobytes())
        if f.scan is not None:
            for a in (f.scan.points_lidar_m, f.scan.t_point_s, f.scan.ring):
                h.update(np.ascontiguousarray(a).tobytes())
        for im in f.images:
            h.update(im.camera.encode())
            h.update(np.float64(im.t_s).tobytes())
            if pixels:
                h.update(im.pixels.tobytes())
        for a in (f.imu.t_s, f.imu.gyro_rad_s, f.imu.accel_m_s2):
            h.update(np.ascontiguousarray(a).tobytes())
        if f.gnss is not None:
            h.update(repr(f.gnss).encode())
        h.update(f.truth.T_map_base.tobytes())
    return h.hexdigest()


def _run(scenario, world, n: int) -> list[Frame]:
    sim = Simulation(scenario, world=world, scene_cfg=SCENE_CFG)
    return [sim.step_frame() for _ in range(n)]


def test_no_faults_gives_the_frames_of_before():
    sc = _scenario(**{"realism.profile": "ideal"})
    frames = _run(sc, make_world(length_m=60.0, relief_m=2.0, scenario=sc), 5)
    assert frames_sha(frames, pixels=False) == CLEAN_FRAMES_NO_PIXELS_SHA256
    assert frames_sha(frames) == CLEAN_FRAMES_SHA256


# one faulted drive holding every frame-content kind, in windows that leave clean frames between them
SENSOR_FAULTS = [
    {"kind": "lidar_dropout", "start_s": 0.25, "duration_s": 0.2},  # frames stamped 0.3, 0.4
    {"kind": "lidar_sector", "start_s": 0.55, "duration_s": 0.5, "azimuth_start_deg": -30.0,
     "azimuth_width_deg": 90.0},  # 0.6 .. 1.0
    {"kind": "camera_blackout", "start_s": 0.15, "duration_s": 0.4, "camera": "rgb_front"},
    {"kind": "camera_blackout", "start_s": 0.15, "duration_s": 0.4, "camera": "ir_left", "missing": True},
    {"kind": "camera_frozen", "start_s": 0.75, "duration_s": 0.5},  # every camera, images stamped 0.8 .. 1.2
    {"kind": "imu_spike", "start_s": 0.5, "duration_s": 0.02, "accel_m_s2": 80.0, "gyro_rad_s": 6.0},
    {"kind": "imu_dropout", "start_s": 1.0, "duration_s": 0.2},
    {"kind": "gnss_outage", "start_s": 1.25, "duration_s": 0.3},
    {"kind": "gnss_spoof", "start_s": 0.35, "duration_s": 0.8, "drift_m_s": 2.0, "direction_deg": 90.0},
]
N_FRAMES = 17


@pytest.fixture(scope="module")
def clean_and_faulted(world):
    clean = _run(_scenario(), world, N_FRAMES)
    faulted_sc = _scenario(faults=SENSOR_FAULTS)
    return faulted_sc, clean, _run(faulted_sc, world, N_FRAMES)


def _in(t: float, start: float, duration: float) -> bool:
    return start <= t < start + duration


def test_truth_and_stamps_are_untouched_by_faults(clean_and_faulted):
    _, clean, faulted = clean_and_faulted
    for a, b in zip(clean, faulted, strict=True):
        assert (a.index, a.t_s) == (b.index, b.t_s)
        np.testing.assert_array_equal(a.truth.T_map_base, b.truth.T_map_base)


def test_lidar_dropout_and_sector(clean_and_faulted):
    _, clean, faulted = clean_and_faulted
    n_sector = 0
    for a, b in zip(clean, faulted, strict=True):
        if _in(b.t_s, 0.25, 0.2):
            assert b.scan is None
            continue
        p = a.scan.points_lidar_m
        az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
        inside = (az >= -30.0) & (az < 60.0)
        if _in(b.t_s, 0.55, 0.5):
            assert inside.sum() > 20  # not vacuous: the sector held returns
            # every return in the sector removed, every other one kept as it was
            np.testing.assert_array_equal(b.scan.points_lidar_m, p[~inside])
            np.testing.assert_array_equal(b.scan.t_point_s, a.scan.t_point_s[~inside])
            np.testing.assert_array_equal(b.scan.ring, a.scan.ring[~inside])
            n_sector += 1
        else:
            np.testing.assert_array_equal(b.scan.points_lidar_m, p)
    assert n_sector == 5


def test_camera_blackout_frozen_and_untouched_cameras(clean_and_faulted):
    _, clean, faulted = clean_and_faulted
    first_frozen: dict[str, np.ndarray] = {}
    seen = {"black": 0, "missing": 0, "frozen": 0}
    for a, b in zip(clean, faulted, strict=True):
        for im in a.images:
            got = b.image(im.camera)
            if im.camera == "rgb_front" and _in(im.t_s, 0.15, 0.4):
                assert got.t_s == im.t_s and got.pixels.shape == im.pixels.shape and not got.pixels.any()
                seen["black"] += 1
            elif im.camera == "ir_left" and _in(im.t_s, 0.15, 0.4):
                assert got is None
                seen["missing"] += 1
            elif _in(im.t_s, 0.75, 0.5):
                assert got.t_s == im.t_s  # new stamps
                ref = first_frozen.setdefault(im.camera, got.pixels)
                np.testing.assert_array_equal(got.pixels, ref)  # bit-equal to the window's first image
                first = next(c.image(im.camera) for c in clean
                             if c.image(im.camera) is not None and _in(c.image(im.camera).t_s, 0.75, 0.5))
                np.testing.assert_array_equal(ref, first.pixels)  # the image the camera delivered then
                seen["frozen"] += got.pixels is ref
            else:
                np.testing.assert_array_equal(got.pixels, im.pixels)
    assert seen["black"] == 4 and seen["missing"] == 4
    assert set(first_frozen) == set(C.CAMERAS)
    # the scene moved while frozen: the clean images differ, the delivered ones do not
    late_clean = next(c for c in clean if c.t_s > 1.15).image("rgb_front").pixels
    assert not np.array_equal(late_clean, first_frozen["rgb_front"])


def test_imu_spike_and_dropout(clean_and_faulted):
    sc, clean, faulted = clean_and_faulted
    u_accel, u_gyro = spike_directions(sc.seed, 5)
    spiked = 0
    for a, b in zip(clean, faulted, strict=True):
        t = a.imu.t_s
        drop = (t >= 1.0) & (t < 1.2)
        np.testing.assert_array_equal(b.imu.t_s, t[~drop])
        spike = ((t >= 0.5) & (t < 0.52))[~drop]
        d_accel = b.imu.accel_m_s2 - a.imu.accel_m_s2[~drop]
        d_gyro = b.imu.gyro_rad_s - a.imu.gyro_rad_s[~drop]
        np.testing.assert_allclose(d_accel[spike], np.tile(80.0 * u_accel, (spike.sum(), 1)), atol=1e-9)
        np.testing.assert_allclose(d_gyro[spike], np.tile(6.0 * u_gyro, (spike.sum(), 1)), atol=1e-9)
        assert not d_accel[~spike].any() and not d_gyro[~spike].any()
        spiked += int(spike.sum())
    assert spiked == 4  # 200 Hz for 20 ms
    assert sum(len(f.imu) for f in clean) - sum(len(f.imu) for f in faulted) == 40


def test_gnss_outage_and_spoof_walk_off(clean_and_faulted, world):
    _, clean, faulted = clean_and_faulted
    geo = world.geo
    n_spoofed = 0
    for a, b in zip(clean, faulted, strict=True):
        if _in(a.t_s, 1.25, 0.3):
            assert a.gnss is not None and b.gnss is None
            continue
        xa = geo.lonlat_to_map(np.array([[a.gnss.lon_deg, a.gnss.lat_deg]]))[0]
        xb = geo.lonlat_to_map(np.array([[b.gnss.lon_deg, b.gnss.lat_deg]]))[0]
        expected = np.array([0.0, 2.0 * (a.gnss.t_s - 0.35)]) if _in(a.gnss.t_s, 0.35, 0.8) else np.zeros(2)
        np.testing.assert_allclose(xb - xa, expected, atol=1e-4)  # grows at its rate, due north (90 deg)
        assert b.gnss.yaw_enu_rad == a.gnss.yaw_enu_rad and b.gnss.alt_m == a.gnss.alt_m
        n_spoofed += bool(expected.any())
    assert n_spoofed == 8


def test_frame_drop_and_late_frames(world):
    faults = [{"kind": "frame_drop", "start_s": 0.25, "duration_s": 0.2},  # frames 2, 3 (0.3, 0.4 s)
              {"kind": "frame_late", "start_s": 0.65, "duration_s": 0.1, "delay_s": 0.25},  # frame 6 (0.7 s)
              {"kind": "frame_late", "start_s": 0.85, "duration_s": 0.1, "delay_s": 0.02}]  # frame 8: not overtaken
    clean = _run(_scenario(cameras=False), world, 12)
    sim = Simulation(_scenario(cameras=False, faults=faults), world=world, scene_cfg=SCENE_CFG)
    got = [sim.step_frame() for _ in range(9)]
    assert [f.index for f in got] == [0, 1, 4, 5, 7, 8, 6, 9, 10]
    for f in got:  # each frame delivered whole and unchanged, its stamps kept
        assert frames_sha([f]) == frames_sha([clean[f.index]])
    # the late frame arrives after the frames stamped less than 0.25 s after it: its stamp lags theirs
    assert got[6].t_s == pytest.approx(0.7) and got[5].t_s == pytest.approx(0.9)
    assert sim.faults.injected == {0: 2, 1: 1, 2: 1}  # frames dropped, frames delayed, per event


def test_late_frames_are_flushed_and_the_last_frame_is_never_dropped(world):
    faults = [{"kind": "frame_late", "start_s": 0.35, "duration_s": 0.1, "delay_s": 5.0},
              {"kind": "frame_drop", "start_s": 0.45, "duration_s": 0.2}]
    sim = Simulation(_scenario(cameras=False, faults=faults, **{"drive.max_duration_s": 0.55}), world=world,
                     scene_cfg=SCENE_CFG)
    got = []
    while not sim.done:
        got.append(sim.step_frame())
    # frame 3 (0.4 s) is held past the end and flushed; frame 4 is dropped; frame 5 (0.6 s) ends the drive
    assert [f.index for f in got] == [0, 1, 2, 5, 3]


def test_record_carries_the_faults_and_what_was_injected(world, tmp_path):
    from sim.log import SimulatedDrive
    from simimap.logio import read_log, write_log

    sc = _scenario(cameras=False, faults=[{"kind": "imu_dropout", "start_s": 0.15, "duration_s": 0.1}],
                   **{"drive.max_duration_s": 0.45})
    drive = SimulatedDrive(sc, world, Simulation(sc, world=world, scene_cfg=SCENE_CFG))
    write_log(tmp_path / "log", drive.simulation.rig, drive.frames(), drive.metadata())
    log = read_log(tmp_path / "log")
    clean = _run(sc.with_overrides(faults=[]), world, len(log))
    for a, b in zip(clean, log.frames(), strict=True):
        keep = (a.imu.t_s < 0.15) | (a.imu.t_s >= 0.25)
        np.testing.assert_array_equal(b.imu.t_s, a.imu.t_s[keep])
    assert sum(len(f.imu) for f in clean) - sum(len(f.imu) for f in log.frames()) == 20  # 0.1 s at 200 Hz
    assert log.metadata["faults_injected"] == [
        {**sc.faults[0].model_dump(mode="json"), "end_s": 0.25, "frames": [1, 1]}]  # frame 1 is stamped 0.2 s


def test_env_gets_the_faults():
    from sim.env import UGVEnv

    env = UGVEnv(scenario=_scenario(cameras=False, faults=[{"kind": "lidar_dropout", "start_s": 0.15,
                                                            "duration_s": 0.1}]), autopilot=True)
    obs, _ = env.reset(seed=1)
    assert obs["lidar_valid"].sum() > 100  # frame 0 (0.1 s): before the window
    obs, *_ = env.step(None)
    assert env.frame.index == 1 and env.frame.scan is None and obs["lidar_valid"].sum() == 0  # 0.2 s: no scan
    obs, *_ = env.step(None)
    assert env.frame.scan is not None and obs["lidar_valid"].sum() > 100


# ---- the map ---------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def map_world():
    """A small world in the ideal profile (exact map and route), so that the fault is all that moves the map."""
    return make_world(length_m=40.0, relief_m=2.0, n_objects=40, scenario=_scenario(
        **{"realism.profile": "ideal", "satellite.margin_m": 50.0}))


def _with_faults(world, faults):
    return dataclasses.replace(world, scenario=world.scenario.with_overrides(faults=faults))


def test_map_misregistration_moves_map_features_and_route_by_its_offset(map_world):
    from sim.world.generate import apply_map_realism
    from sim.world.orthophoto import satellite_map

    clean = satellite_map(map_world)
    w = _with_faults(map_world, [{"kind": "map_misregistration", "offset_x_m": 10.0, "offset_y_m": -4.0}])
    sat = satellite_map(w)
    assert sat.canvas == clean.canvas and sat.geo == clean.geo  # it still claims the true georeference
    # 10 m east = 50 px right, 4 m south = 20 px down: exactly the clean image moved
    a, b = clean.pixels, sat.pixels
    assert np.abs(a.astype(int) - b.astype(int)).max() > 50  # not vacuous
    np.testing.assert_array_equal(b[40:-40, 80:-40], a[20:-60, 30:-90])
    # the route digitised on the map moved with it
    moved = apply_map_realism(w, w.scenario.realism.map_realism)
    shift = moved.prior_route_xy_map_m - map_world.route_xy_map_m
    np.testing.assert_allclose(shift, np.tile([10.0, -4.0], (len(shift), 1)), atol=1e-6)
    np.testing.assert_array_equal(moved.route_xy_map_m, map_world.route_xy_map_m)  # the trail did not move


def test_map_rotation_composes_with_the_maps_own_georegistration(map_world):
    from sim.realism.georegistration import draw_displacement
    from sim.realism.map_config import effect_rng
    from sim.realism.route import displayed_positions
    from sim.realism.satellite import map_misregistration
    from sim.world.orthophoto import satellite_canvas

    c = np.array([5.0, -3.0])
    w = _with_faults(map_world, [
        {"kind": "map_misregistration", "offset_x_m": 2.0, "rotation_deg": 20.0, "center_xy_m": list(c)}])
    w = dataclasses.replace(w, scenario=w.scenario.with_overrides(**{"realism.georegistration.enabled": True,
                                                                      "realism.georegistration.offset_std_m": 3.0}))
    mr = w.scenario.realism.map_realism
    own = draw_displacement(satellite_canvas(w), mr.georegistration, effect_rng(w.scenario.seed, "georegistration"))
    p = map_world.route_xy_map_m[::7]
    q1 = displayed_positions(p, own)  # where the map's own error shows the trail
    th = np.radians(20.0)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    expected = c + (q1 + [2.0, 0.0] - c) @ R.T  # then the fault: offset, rotated about c
    np.testing.assert_allclose(displayed_positions(p, map_misregistration(w, mr)), expected, atol=1e-3)
    assert np.abs(q1 - p).max() > 0.5  # the map's own field is not zero: the composition is tested


def test_stale_map_is_another_seasons_capture(map_world):
    from sim.world.orthophoto import satellite_map

    winter = _with_faults(map_world, [{"kind": "map_misregistration", "capture_season": "winter"}])
    direct = dataclasses.replace(map_world, scenario=map_world.scenario.with_overrides(
        **{"satellite.capture_season": "winter"}))
    np.testing.assert_array_equal(satellite_map(winter).pixels, satellite_map(direct).pixels)
    assert not np.array_equal(satellite_map(winter).pixels, satellite_map(map_world).pixels)


def test_fault_report_says_what_and_when():
    sc = _scenario(faults=SENSOR_FAULTS[:1] + SENSOR_FAULTS[5:6])
    rows = fault_report(sc.faults, sc.seed, sc.sensors.lidar.rate_hz, None)
    assert rows[0]["kind"] == "lidar_dropout" and rows[0]["end_s"] == pytest.approx(0.45)
    assert rows[0]["frames"] == [2, 3]  # stamped 0.3 and 0.4 s
    u, _ = spike_directions(sc.seed, 1)
    np.testing.assert_allclose(rows[1]["accel_direction_imu"], u, atol=1e-6)
    assert spike_directions(sc.seed, 1)[0].tolist() == u.tolist()  # seeded: the same draw again
    assert not np.allclose(spike_directions(sc.seed + 1, 1)[0], u)


def test_fault_injector_without_faults_returns_its_inputs():
    ff = FrameFaults((), seed=0)
    scan = LidarScan(0.1, np.ones((3, 3)), np.zeros(3), np.zeros(3, np.uint16))
    imu = ImuSamples(np.array([0.1]), np.zeros((1, 3)), np.zeros((1, 3)))
    ims = (CameraImage(0.1, "rgb_front", np.zeros((2, 2, 3), np.uint8)),)
    assert ff.scan(scan) is scan and ff.imu(imu) is imu and ff.images(ims) is ims


def test_empty_scan_dropout_and_a_sector_across_forward():
    sc = _scenario(faults=[{"kind": "lidar_dropout", "start_s": 0.0, "duration_s": 1.0, "empty_scan": True},
                           {"kind": "lidar_sector", "start_s": 1.0, "duration_s": 1.0, "azimuth_start_deg": 350.0,
                            "azimuth_width_deg": 20.0}])
    ff = FrameFaults(sc.faults, sc.seed)
    az = np.radians(np.arange(-179.75, 180.0, 0.5))  # no point on a sector edge
    p = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], axis=1) * 10.0
    scan = LidarScan(0.5, p, np.zeros(len(p)), np.arange(len(p), dtype=np.uint16))
    empty = ff.scan(scan)
    assert empty is not None and empty.points_lidar_m.shape == (0, 3) and len(empty.ring) == 0
    out = ff.scan(LidarScan(1.5, p, np.zeros(len(p)), np.arange(len(p), dtype=np.uint16)))
    gone = np.setdiff1d(np.arange(len(p)), out.ring)
    np.testing.assert_allclose(np.degrees(az[gone]).min(), -9.75)  # [350, 370) deg = [-10, 10) deg, across 0
    np.testing.assert_allclose(np.degrees(az[gone]).max(), 9.75)
    assert len(gone) == 40
    assert ff.scan(LidarScan(2.5, p, np.zeros(len(p)), np.arange(len(p), dtype=np.uint16))).points_lidar_m is p


def test_camera_names_match_the_vehicle():
    assert CAMERA_NAMES == C.CAMERAS


def test_the_localizer_never_reads_the_faults():
    """simimap (the library every method lives in) never names the schedule: its health is scored against it."""
    hits = [str(p.relative_to(ROOT)) for p in (ROOT / "simimap").rglob("*.py")
            if re.search(r"\.faults\b|\[\"faults\"\]|faults_injected|sim\.faults|FaultScheduleError",
                         p.read_text(encoding="utf-8"))]
    assert not hits


# ---- validation ----------------------------------------------------------------------------------------------


def _error(faults, **top) -> str:
    with pytest.raises(ScenarioError) as e:
        validate_scenario({"name": "f", **top, "faults": faults}, source="f.toml")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("f.toml: ")
    return msg


@pytest.mark.parametrize(("faults", "top", "needles"), [
    ([{"kind": "lidar_dropout", "start_s": 70.0, "duration_s": 5.0}], {"drive": {"max_duration_s": 60.0}},
     ["faults.0.start_s", "starts at 70 s", "drive ends at about 60 s"]),
    ([{"kind": "lidar_dropout", "start_s": 250.0, "duration_s": 5.0}], {},  # 1 km at 5 m/s: 200 s
     ["faults.0.start_s", "drive ends at about 200 s"]),
    ([{"kind": "imu_dropout", "start_s": 10.0, "duration_s": 5.0}, {"kind": "imu_dropout", "start_s": 12.0,
                                                                    "duration_s": 1.0}], {},
     ["faults.1.start_s", "overlaps faults.0", "same kind"]),
    ([{"kind": "camera_frozen", "start_s": 10.0, "duration_s": 5.0},
      {"kind": "camera_frozen", "start_s": 12.0, "duration_s": 1.0, "camera": "rgb_left"}], {},
     ["faults.1.start_s", "overlaps"]),
    ([{"kind": "gnss_spoof", "start_s": 1.0, "duration_s": 5.0, "drift_m_s": -1.0, "direction_deg": 0.0}], {},
     ["faults.0.drift_m_s", "greater than 0", "gnss_spoof"]),
    ([{"kind": "lidar_sector", "start_s": 1.0, "duration_s": -5.0, "azimuth_start_deg": 0.0,
       "azimuth_width_deg": 10.0}], {}, ["faults.0.duration_s", "greater than 0"]),
    ([{"kind": "imu_spike", "start_s": 1.0, "duration_s": 0.1, "accel_m_s2": -3.0, "gyro_rad_s": 0.0}], {},
     ["faults.0.accel_m_s2", "greater than or equal to 0"]),
    ([{"kind": "lidar_dropot", "start_s": 1.0, "duration_s": 1.0}], {}, ["faults.0.kind", "'lidar_dropot'",
                                                                         "lidar_dropout"]),
    ([{"start_s": 1.0, "duration_s": 1.0}], {}, ["faults.0", "no kind"]),
    ([{"kind": "frame_drop", "start_s": 1.0, "duration_s": 1.0, "size": 3}], {}, ["faults.0.size", "unknown key"]),
    ([{"kind": "camera_blackout", "start_s": 1.0, "duration_s": 1.0, "camera": "rgb_back"}], {},
     ["faults.0.camera", "rgb_front"]),
    ([{"kind": "map_misregistration"}], {}, ["faults.0", "change nothing"]),
    ([{"kind": "map_misregistration", "offset_x_m": 3.0}, {"kind": "map_misregistration", "rotation_deg": 1.0}],
     {}, ["faults.1.kind", "both misregister the map"]),
    ({"kind": "frame_drop"}, {}, ["faults", "[[faults]]"]),
])
def test_bad_schedules_are_one_line_errors_naming_the_key(faults, top, needles):
    msg = _error(faults, **top)
    for n in needles:
        assert n in msg, msg


def test_legacy_gnss_outages_still_work_beside_the_faults():
    sc = validate_scenario({"name": "f", "sensors": {"gnss_outages": [{"start_s": 1.0, "end_s": 2.0}]},
                            "faults": [{"kind": "gnss_outage", "start_s": 5.0, "duration_s": 1.0}]})
    from sim.sensors.gnss import GnssModel

    gnss = GnssModel(sc.sensors.gnss, sc.sensors.gnss_outages, None, sc.faults)
    assert [gnss.in_outage(t) for t in (0.5, 1.5, 3.0, 5.5, 6.0)] == [False, True, False, True, False]


def test_a_kidnap_is_resolved_once_and_read_back_from_the_log_metadata():
    """The drawn direction depends only on the seed and the event's index; the report carries the resolved offset,
    and a replay (testbed.sources.logged_scenario) reads that offset, not a new draw."""
    from sim.faults.config import kidnap_offsets
    from testbed.sources import logged_scenario

    sc = _scenario(faults=[{"kind": "kidnap", "start_s": 0.3, "distance_m": 20.0, "yaw_deg": 10.0},
                           {"kind": "kidnap", "start_s": 0.1, "distance_m": 5.0, "direction_deg": 90.0}])
    (t1, dx1, dy1, yaw1), (t0, dx0, dy0, _) = kidnap_offsets(sc.faults, sc.seed)[::-1]
    assert (t0, t1) == (0.1, 0.3)  # in time order
    assert (dx0, dy0) == pytest.approx((0.0, 5.0), abs=1e-12) and np.hypot(dx1, dy1) == pytest.approx(20.0)
    assert yaw1 == pytest.approx(np.deg2rad(10.0))
    assert kidnap_offsets(sc.faults, sc.seed) == kidnap_offsets(sc.faults, sc.seed)
    assert kidnap_offsets(sc.faults, sc.seed + 1)[1][1:3] != (dx1, dy1)
    rows = fault_report(sc.faults, sc.seed, sc.sensors.lidar.rate_hz, None)
    assert rows[0]["offset_xy_m"] == pytest.approx([dx1, dy1], abs=1e-6)
    meta = {"scenario": sc.model_dump(mode="json"), "seed": sc.seed, "faults_injected": rows}
    _, initial = logged_scenario(meta, Path("log"), ValueError)
    assert [k[0] for k in initial.kidnaps] == [0.1, 0.3]
    assert initial.kidnaps[1][1:] == pytest.approx((dx1, dy1, yaw1), abs=1e-6)
    with pytest.raises(ScenarioError, match="faults.0.start_s"):
        _scenario(faults=[{"kind": "kidnap", "start_s": 1e5}])
