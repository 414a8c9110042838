"""The UGV: realistic size and mass, rests on its suspension, follows a route upright with a small error."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest
from synthetic_world import ensure_appearance, make_world

from sim.control import RouteFollower
from sim.scenario import load_scenario
from sim.simulation import Simulation
from sim.ugv import constants as C
from sim.ugv.drive import UgvGeometry

ensure_appearance()


def test_ugv_model_size_and_mass():
    m = mujoco.MjModel.from_xml_path(str(C.UGV_XML))
    assert 1500.0 <= m.body_subtreemass[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, C.BASE_BODY)] <= 2500.0
    g = UgvGeometry.from_model(m)
    assert 2.5 <= g.wheelbase_m <= 3.2 and 1.5 <= g.track_m <= 1.9 and 0.35 <= g.wheel_radius_m <= 0.5
    for name in (C.LIDAR_SITE, C.IMU_SITE, C.GNSS_SITE):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name) >= 0
    for name in C.CAMERAS:
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, name) >= 0
    for w in C.WHEELS:
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, C.drive_actuator(w)) >= 0


def test_pure_pursuit_geometry():
    """On a straight route, a vehicle left of it steers right; on the route, aligned, it steers straight."""
    route = np.stack([np.arange(0.0, 100.0), np.zeros(100)], 1)
    f = RouteFollower(route, 5.0, wheelbase_m=2.8, rear_axle_x_m=-1.4, max_steer_rad=0.6)
    out = f.update(np.array([10.0, 0.0]), 0.0, 5.0)
    assert abs(out.steer_rad) < 1e-6 and abs(out.cross_track_m) < 1e-9
    out = f.update(np.array([12.0, 1.0]), 0.0, 5.0)
    assert out.steer_rad < -0.01 and out.cross_track_m == pytest.approx(1.0)
    # the goal: speed ramps down and `done` at the end
    f.reset(progress_m=97.0)  # projection searches near the last progress (no jumps across the route)
    out = f.update(np.array([98.8, 0.0]), 0.0, 1.0)
    assert out.done and out.speed_m_s == 0.0


@pytest.fixture(scope="module")
def drive_run():
    sc = load_scenario("smoke").with_overrides(
        **{"sensors.cameras_enabled": False, "sensors.lidar.beams": 8, "sensors.lidar.azimuth_steps": 128}
    )
    world = make_world(length_m=110.0, relief_m=3.0, scenario=sc)
    sim = Simulation(sc, world=world, seed=0)
    z0 = sim.truth.T_map_base[2, 3]
    cross, tilt, speed = [], [], []
    for _ in range(400):
        if sim.done:
            break
        f = sim.step_frame()
        cross.append(sim.cross_track_m)
        tilt.append(np.degrees(np.arccos(f.truth.T_map_base[2, 2])))
        speed.append(np.linalg.norm(f.truth.v_map_m_s))
    return sim, world, z0, np.array(cross), np.array(tilt), np.array(speed)


def test_vehicle_rests_on_suspension(drive_run):
    sim, world, z0, *_ = drive_run
    start = world.route_xy_map_m[0]
    # base origin ~ ground level at the start (within the suspension's travel and the slope)
    assert abs(z0 - world.height_at(start)) < 0.25


def test_vehicle_follows_route_upright(drive_run):
    sim, world, _, cross, tilt, speed = drive_run
    assert sim.done and sim.failure is None, sim.failure
    assert sim.progress_m > sim.follower.length_m - 2.0
    # a realistic tracking error: centimetres to tens of centimetres, never off the trail
    assert 0.02 < np.mean(np.abs(cross)) < 0.4, np.mean(np.abs(cross))
    assert np.max(np.abs(cross)) < 1.2
    assert np.max(tilt) < 15.0
    # it reaches the cruise speed and does not overshoot it much
    assert 4.0 < speed.max() < 5.6
    # the suspension lets the body pitch and roll on the undulating ground
    assert np.ptp(tilt) > 0.2


def test_vehicle_cannot_drive_through_a_rock():
    """A rock beside the route is solid: driven straight at it, the UGV stops at it."""
    import dataclasses

    sc = load_scenario("smoke").with_overrides(
        **{"sensors.cameras_enabled": False, "sensors.lidar.beams": 8, "sensors.lidar.azimuth_steps": 128}
    )
    world = make_world(length_m=60.0, relief_m=0.0, n_objects=0, scenario=sc)
    start = world.route_xy_map_m[0]
    rock_xy = start + np.array([0.0, 14.0])  # 14 m north of the start, well off the (eastward) route
    rock = dataclasses.replace(
        world.objects,
        kind=np.array([2], np.uint8),
        xy_map_m=rock_xy[None],
        ground_z_m=world.height_at(rock_xy[None]),
        trunk_radius_m=np.zeros(1),
        trunk_height_m=np.zeros(1),
        crown_center_height_m=np.array([0.6]),
        crown_radius_m=np.array([1.2]),
        crown_half_height_m=np.array([1.0]),
    )
    world = dataclasses.replace(world, objects=rock)
    sim = Simulation(sc, world=world, seed=0)
    # turn the UGV to face the rock (north), then drive straight at it
    d = sim.data
    d.qpos[3:7] = [np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]
    mujoco.mj_forward(sim.model, d)
    for _ in range(70):
        f = sim.step_frame(command=(0.0, 3.0))
    y = f.truth.T_map_base[1, 3] - start[1]
    assert 5.0 < y < 14.0 - 1.2 - 1.9, y  # moved towards it, stopped with the bumper (2 m ahead) at the rock
    assert np.linalg.norm(f.truth.v_map_m_s) < 0.5
