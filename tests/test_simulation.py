"""Simulation.step_frame: frame contents, sensor rates and stamps, determinism, commands, the end of the
route."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest
from synthetic_world import ensure_appearance, make_world

from sim.scenario import load_scenario
from sim.simulation import Simulation, SimulationError
from sim.ugv import constants as C
from sim.world.build import SceneConfig

ensure_appearance()


def _scenario(cameras: bool = False):
    return load_scenario("smoke").with_overrides(
        **{
            "sensors.cameras_enabled": cameras,
            "sensors.lidar.beams": 16,
            "sensors.lidar.azimuth_steps": 128,
            "sensors.camera.width_px": 96,
            "sensors.camera.height_px": 64,
        }
    )


@pytest.fixture(scope="module")
def world():
    return make_world(length_m=60.0, relief_m=2.0, scenario=_scenario())


def test_frame_contents_and_rates(world):
    # exact rates and stamps: the ideal profile (the field profile's clocks: tests/test_realism.py)
    sc = _scenario(cameras=True).with_overrides(**{"realism.profile": "ideal"})
    sim = Simulation(sc, world=world, seed=3, scene_cfg=SceneConfig(corridor_m=50.0, render_radius_m=40.0))
    frames = [sim.step_frame() for _ in range(3)]
    period = 1.0 / sc.sensors.lidar.rate_hz
    for i, f in enumerate(frames):
        assert f.index == i and f.t_s == pytest.approx((i + 1) * period)
        # LiDAR: rolling, per-point stamps within this revolution
        assert len(f.scan.points_lidar_m) > 100
        assert f.t_s - period - 1e-9 <= f.scan.t_point_s.min() and f.scan.t_point_s.max() <= f.t_s + 1e-9
        assert np.ptp(f.scan.t_point_s) > 0.8 * period
        # IMU: rate_hz samples per period, strictly inside (t - period, t]
        n_imu = round(sc.sensors.imu.rate_hz * period)
        assert len(f.imu) == n_imu
        np.testing.assert_allclose(np.diff(f.imu.t_s), 1.0 / sc.sensors.imu.rate_hz, atol=1e-9)
        assert f.imu.t_s[-1] == pytest.approx(f.t_s)
        # at rest-ish at the start the accelerometer reads ~ +g along the IMU's z
        assert 8.0 < np.mean(f.imu.accel_m_s2[:, 2]) < 11.5
        assert f.gnss is not None and f.gnss.t_s == pytest.approx(f.t_s)
        assert {im.camera for im in f.images} == set(C.CAMERAS)
        assert all(im.pixels.shape == (64, 96, 3) for im in f.images)
        assert f.truth is not None and f.truth.t_s == pytest.approx(f.t_s)
    assert {c.name for c in sim.rig.cameras} == set(C.CAMERAS)
    np.testing.assert_allclose(sim.rig.lidar.T_base_lidar[:3, 3], [0.3, 0.0, sc.sensors.lidar.mount_height_m])


def test_same_seed_same_frames(world):
    sc = _scenario()
    a = Simulation(sc, world=world, seed=5)
    fa = [a.step_frame() for _ in range(3)]
    a.reset(5)
    fr = [a.step_frame() for _ in range(3)]
    b = Simulation(sc, world=world, seed=6)
    fb = [b.step_frame() for _ in range(3)]
    for x, y in zip(fa, fr, strict=True):
        np.testing.assert_array_equal(x.scan.points_lidar_m, y.scan.points_lidar_m)
        np.testing.assert_array_equal(x.imu.accel_m_s2, y.imu.accel_m_s2)
        np.testing.assert_array_equal(x.truth.T_map_base, y.truth.T_map_base)
        assert x.gnss == y.gnss
    assert not np.array_equal(fa[-1].imu.gyro_rad_s, fb[-1].imu.gyro_rad_s)  # other seed, other noise
    assert not np.array_equal(fa[-1].scan.points_lidar_m, fb[-1].scan.points_lidar_m)


def test_lidar_points_lie_on_the_terrain(world):
    """Points brought into the map frame with the (interpolated) truth land on the world's ground (bare: no
    grass layer, whose returns lie up to 0.5 m above it)."""
    sim = Simulation(_scenario().with_overrides(**{"sensors.lidar.ground_vegetation": False}), world=world, seed=0)
    for _ in range(5):
        f = sim.step_frame()
    T = f.truth.T_map_base @ sim.rig.lidar.T_base_lidar
    # the vehicle moves ~0.5 m during a scan: use points of the last 5 % of the revolution (pose ~ truth)
    late = f.scan.t_point_s > f.t_s - 0.05 / sc_rate(sim)
    p = f.scan.points_lidar_m[late] @ T[:3, :3].T + T[:3, 3]
    ground = np.abs(p[:, 2] - world.height_at(p[:, :2])) < 0.3
    assert ground.mean() > 0.8


def sc_rate(sim):
    return sim.scenario.sensors.lidar.rate_hz


def test_command_drives_and_route_end_sets_done(world):
    sim = Simulation(_scenario(), world=world, seed=0)
    for _ in range(20):
        f = sim.step_frame(command=(0.0, 0.0))  # parked
    assert np.linalg.norm(f.truth.v_map_m_s) < 0.05
    while not sim.done:
        sim.step_frame()
        assert sim.t_s < 60.0
    assert sim.failure is None
    assert sim.progress_m >= sim.follower.length_m - sim.follower.cfg.goal_tolerance_m
    with pytest.raises(SimulationError):
        sim.step_frame()


def test_bad_command_is_rejected(world):
    sim = Simulation(_scenario(), world=world, seed=0)
    with pytest.raises(ValueError, match="finite"):
        sim.step_frame(command=(np.nan, 1.0))


def test_imu_integrates_to_the_true_motion(world):
    """Oracle: the gyro integrates to the true heading change, the accelerometer (minus gravity) to the true
    velocity change, over 3 s of driving through a bend (IMU noise and bias are small at this horizon)."""
    from scipy.spatial.transform import Rotation

    sim = Simulation(_scenario(), world=world, seed=2)
    for _ in range(10):
        sim.step_frame()  # get going
    frames = [sim.step_frame() for _ in range(30)]
    gyro = np.concatenate([f.imu.gyro_rad_s for f in frames])
    accel = np.concatenate([f.imu.accel_m_s2 for f in frames])
    dt = 1.0 / sim.scenario.sensors.imu.rate_hz
    R_start = frames[0].truth.T_map_base[:3, :3]
    R_end = frames[-1].truth.T_map_base[:3, :3]
    # integrate the body rates (IMU axes = base axes) from the first frame's end
    R = R_start.copy()
    a_map = []
    for w, a in zip(gyro[20:], accel[20:], strict=True):
        R = R @ Rotation.from_rotvec(w * dt).as_matrix()
        a_map.append(R @ a - [0.0, 0.0, 9.81])
    dyaw_true = np.arctan2(R_end[1, 0], R_end[0, 0]) - np.arctan2(R_start[1, 0], R_start[0, 0])
    dyaw_imu = np.arctan2(R[1, 0], R[0, 0]) - np.arctan2(R_start[1, 0], R_start[0, 0])
    assert abs(dyaw_true) > 0.05  # the window has a bend in it
    assert abs(dyaw_imu - dyaw_true) < 0.01
    dv_true = frames[-1].truth.v_map_m_s - frames[0].truth.v_map_m_s
    dv_imu = np.sum(a_map, axis=0) * dt
    np.testing.assert_allclose(dv_imu, dv_true, atol=0.15)


def test_render_process_gives_the_same_images(world):
    """Cameras rendered in a worker process (overlapping the LiDAR) give exactly the in-process images."""
    from sim.simulation import SimulationConfig

    sc = _scenario(cameras=True)
    small = SceneConfig(corridor_m=50.0, render_radius_m=40.0)
    frames = {}
    for rp in (False, True):
        sim = Simulation(sc, world=world, seed=3, scene_cfg=small, cfg=SimulationConfig(render_process=rp))
        try:
            frames[rp] = [sim.step_frame() for _ in range(3)]
        finally:
            sim.cameras.close()
    for a, b in zip(frames[False], frames[True], strict=True):
        assert [im.camera for im in a.images] == [im.camera for im in b.images]
        for x, y in zip(a.images, b.images, strict=True):
            assert x.t_s == y.t_s
            np.testing.assert_array_equal(x.pixels, y.pixels)


def test_a_subset_of_cameras_gives_the_same_images(world):
    """SimulationConfig.cameras: only the named cameras are simulated (the rig lists only them), and their images
    are exactly those of a simulation of all six; other streams are untouched. A name that is no camera is refused."""
    from pydantic import ValidationError

    from sim.simulation import SimulationConfig

    sc = _scenario(cameras=True)
    small = SceneConfig(corridor_m=50.0, render_radius_m=40.0)
    frames, rigs = {}, {}
    for cams in (None, C.RGB_CAMERAS):
        sim = Simulation(sc, world=world, seed=3, scene_cfg=small, cfg=SimulationConfig(cameras=cams))
        try:
            frames[cams], rigs[cams] = [sim.step_frame() for _ in range(5)], sim.rig
        finally:
            sim.close()
    assert [c.name for c in rigs[C.RGB_CAMERAS].cameras] == list(C.RGB_CAMERAS)
    assert len(rigs[None].cameras) == 6
    assert sum(len(f.images) for f in frames[C.RGB_CAMERAS]) >= 6
    for a, b in zip(frames[None], frames[C.RGB_CAMERAS], strict=True):
        full = {im.camera: im for im in a.images}
        assert [im.camera for im in b.images] == [n for n in C.RGB_CAMERAS if n in full]
        for y in b.images:
            assert y.t_s == full[y.camera].t_s
            np.testing.assert_array_equal(y.pixels, full[y.camera].pixels)
        np.testing.assert_array_equal(a.scan.points_lidar_m, b.scan.points_lidar_m)
        np.testing.assert_array_equal(a.imu.accel_m_s2, b.imu.accel_m_s2)
    with pytest.raises(ValidationError, match="cameras must name"):
        SimulationConfig(cameras=("rgb_front", "thermal_top"))
