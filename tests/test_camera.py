"""Cameras: the exposed calibration (K, T_base_cam) projects 3D points onto the pixels the renderer drew;
night RGB sees only what the headlights light, IR works day and night."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree
from synthetic_world import ensure_appearance, make_world

from sim.scenario import Season, TimeOfDay, load_scenario
from sim.sensors.camera import CameraRig, camera_models
from sim.ugv import constants as C
from sim.world.build import SceneConfig, build_scene

SMALL = SceneConfig(corridor_m=60.0, render_radius_m=50.0)  # less texture to build: faster tests

ensure_appearance()


def _place_ugv(scene, data, xy, yaw):
    z = float(scene.world.height_at(xy)) + 0.45
    data.qpos[0:3] = [xy[0], xy[1], z]
    data.qpos[3:7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    scene.recenter_terrain(data, xy, force=True)
    mujoco.mj_forward(scene.model, data)


def _T_map_base(data, model):
    b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, C.BASE_BODY)
    T = np.eye(4)
    T[:3, :3] = data.xmat[b].reshape(3, 3)
    T[:3, 3] = data.xpos[b]
    return T


def test_intrinsics_from_hfov():
    cfg = load_scenario("smoke").sensors.camera
    cm = camera_models(cfg)[0]
    assert cm.K[0, 0] == pytest.approx(cfg.width_px / 2 / np.tan(np.deg2rad(cfg.hfov_deg) / 2))
    assert cm.K[0, 2] == pytest.approx((cfg.width_px - 1) / 2)
    R = cm.T_base_cam[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    # OpenCV axes: the front camera's optical axis (z) points forward and pitched down, its x to the right
    assert R[0, 2] > 0.9 and R[2, 2] < 0 and R[1, 0] < -0.99


@pytest.fixture(scope="module")
def day_scene():
    world = make_world(length_m=100.0, relief_m=2.0)
    return build_scene(world, Season.SUMMER, TimeOfDay.DAY, SMALL)


@pytest.mark.parametrize("camera", ["rgb_front", "ir_left", "rgb_right"])
def test_projection_lands_on_rendered_marker(day_scene, camera):
    """A small white sphere at a known map point appears where K and T_base_cam project it (< 1.5 px)."""
    scene = day_scene
    m = scene.model
    data = mujoco.MjData(m)
    world = scene.world
    _place_ugv(scene, data, world.route_xy_map_m[30], 0.3)
    rig = CameraRig(scene, world.scenario.sensors.camera, names=(camera,))
    cm = rig.models[0]
    T_map_cam = _T_map_base(data, m) @ cm.T_base_cam
    # the marker: re-use one object geom (moved, shrunk, painted white)
    j = 0
    gid = scene.obj_geom_ids[j]
    # (placed in the model and in data.geom_xpos: a render that streams tiles in recomputes the kinematics)
    old = (
        m.geom_type[gid],
        m.geom_size[gid].copy(),
        data.geom_xpos[gid].copy(),
        m.geom_pos[gid].copy(),
        scene.obj_xy_map_m[j].copy(),
    )
    m.geom_type[gid] = mujoco.mjtGeom.mjGEOM_SPHERE
    m.geom_size[gid] = [0.25, 0.25, 0.25]
    scene.obj_rgba_rgb[j] = scene.obj_rgba_ir[j] = [1, 1, 1, 1]
    rng = np.random.default_rng(1)
    try:
        for _ in range(3):
            # a point in the camera's view, 6-10 m ahead and above the ground, in OpenCV camera coordinates
            p_cam = np.array([rng.uniform(-3, 3), rng.uniform(-2.5, -1.8), rng.uniform(6, 10)])
            p_map = T_map_cam[:3, :3] @ p_cam + T_map_cam[:3, 3]
            data.geom_xpos[gid] = m.geom_pos[gid] = p_map
            scene.obj_xy_map_m[j] = p_map[:2]
            scene._obj_tree = cKDTree(scene.obj_xy_map_m)
            with_marker = rig.render_one(data, camera, synced=True).astype(np.float32)
            data.geom_xpos[gid] = m.geom_pos[gid] = p_map + [0, 0, -50.0]  # hide it underground
            without = rig.render_one(data, camera, synced=True).astype(np.float32)
            diff = np.abs(with_marker - without).sum(axis=2)
            mask = diff > 30
            assert mask.sum() > 5, "the marker was not drawn"
            rows, cols = np.nonzero(mask)
            w = diff[mask]
            uv_drawn = np.array([np.sum(cols * w) / w.sum(), np.sum(rows * w) / w.sum()])
            uvw = cm.K @ p_cam
            uv_proj = uvw[:2] / uvw[2]
            assert np.linalg.norm(uv_drawn - uv_proj) < 1.5, (uv_drawn, uv_proj)
    finally:
        m.geom_type[gid], m.geom_size[gid], data.geom_xpos[gid], m.geom_pos[gid], scene.obj_xy_map_m[j] = old
        scene._obj_tree = cKDTree(scene.obj_xy_map_m)
        rig.close()


def test_night_rgb_dark_ir_not():
    world = make_world(length_m=100.0, relief_m=2.0)
    means = {}
    for tod in (TimeOfDay.DAY, TimeOfDay.NIGHT):
        scene = build_scene(world, Season.SUMMER, tod, SMALL)
        data = mujoco.MjData(scene.model)
        _place_ugv(scene, data, world.route_xy_map_m[20], 0.0)
        rig = CameraRig(scene, world.scenario.sensors.camera)
        try:
            for im in rig.render(data, 0.0):
                means[(tod, im.camera)] = im.pixels.astype(np.float32)
        finally:
            rig.close()
    for side in C.CAMERA_SIDES:
        day, night = means[(TimeOfDay.DAY, f"rgb_{side}")], means[(TimeOfDay.NIGHT, f"rgb_{side}")]
        assert night.mean() < 0.35 * day.mean(), (side, night.mean(), day.mean())
        ir_day, ir_night = means[(TimeOfDay.DAY, f"ir_{side}")], means[(TimeOfDay.NIGHT, f"ir_{side}")]
        assert ir_night.mean() > 0.5 * ir_day.mean() > 10
        assert np.all(ir_night[..., 0] == ir_night[..., 1])  # grey, replicated in 3 channels
    # the headlights light the ground ahead: the lower half of the night front image is not black
    front = means[(TimeOfDay.NIGHT, "rgb_front")]
    h = front.shape[0]
    assert front[h // 2 :].mean() > 8.0 > front[: h // 8].mean()


def test_day_sky_is_the_elevation_gradient(day_scene):
    """Pixels where no surface was drawn show the sky: the horizon colour at the horizon, the top colour
    straight up, in between sqrt(elevation) (within a few grey levels of the per-pixel formula)."""
    scene = day_scene
    data = mujoco.MjData(scene.model)
    _place_ugv(scene, data, scene.world.route_xy_map_m[30], 0.3)
    rig = CameraRig(scene, scene.world.scenario.sensors.camera, names=("rgb_front",))
    img = rig.render_one(data, "rgb_front").astype(np.float64)
    rd = rig.sync(data)
    cm = rig.models[0]
    T_map_cam = _T_map_base(rd, scene.model) @ cm.T_base_cam
    h, w = img.shape[:2]
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    d = np.stack([(u - cm.K[0, 2]) / cm.K[0, 0], (v - cm.K[1, 2]) / cm.K[1, 1], np.ones(u.shape)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    elev = d @ T_map_cam[:3, :3][2]  # z component in the map frame of each pixel's ray
    t = np.sqrt(np.clip(elev, 0.0, 1.0))[..., None]
    hor, top = np.asarray(scene.sky_horizon_rgb) * 255.0, np.asarray(scene.sky_top_rgb) * 255.0
    expected = hor + t * (top - hor)
    sky = elev > 0.05  # well above the horizon: no terrain drawn there in this gentle world
    assert sky.mean() > 0.05
    err = np.abs(img[sky] - expected[sky])
    assert np.percentile(err, 99) <= 3.0 and err.max() <= 8.0
