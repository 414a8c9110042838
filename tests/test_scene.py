"""The MuJoCo scene of a World: compiles, steps cleanly, physics terrain = world heights, textures in
place."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest
from synthetic_world import ensure_appearance, make_world

from sim.scenario import SCENES_DIR, Season, TimeOfDay, load_scenario
from sim.ugv import constants as C
from sim.world.build import SceneConfig, build_scene
from simimap.types import Modality

ensure_appearance()


@pytest.fixture(scope="module")
def world():
    return make_world(length_m=100.0, relief_m=3.0)


@pytest.fixture(scope="module")
def scene(world):
    return build_scene(world, Season.SUMMER, TimeOfDay.DAY)


def test_hfield_window_matches_world_heights(world, scene):
    """Rays cast straight down onto the physics height field hit the world's terrain (flip +
    normalization)."""
    data = mujoco.MjData(scene.physics_model)
    center = world.route_xy_map_m[40]
    scene.recenter_terrain(data, center, force=True)
    data.qpos[2] = -1000.0  # the UGV's tyres share the physics-only group: move it out of the rays' way
    mujoco.mj_forward(scene.physics_model, data)
    rng = np.random.default_rng(0)
    pts = center + rng.uniform(-40.0, 40.0, (200, 2))
    groups = np.zeros(6, np.uint8)
    groups[C.GROUP_PHYSICS_ONLY] = 1
    geomid = np.zeros(1, np.int32)
    z_hit, on_terrain = [], []
    terrain = mujoco.mj_name2id(scene.physics_model, mujoco.mjtObj.mjOBJ_GEOM, C.TERRAIN_GEOM)
    for p in pts:
        dist = mujoco.mj_ray(
            scene.physics_model,
            data,
            np.array([p[0], p[1], 500.0]),
            np.array([0.0, 0.0, -1.0]),
            groups,
            1,
            -1,
            geomid,
        )
        z_hit.append(500.0 - dist)
        on_terrain.append(geomid[0] == terrain)  # else a (colliding) object stands there
    on_terrain = np.array(on_terrain)
    assert on_terrain.mean() > 0.9
    err = np.abs(np.array(z_hit) - world.height_at(pts))[on_terrain]
    # MuJoCo triangulates each grid cell while World.height_at is bilinear: they agree to a few mm here
    assert err.max() < 0.03, err.max()


def test_hfield_recenter_keeps_heights(world, scene):
    data = mujoco.MjData(scene.model)
    scene.recenter_terrain(data, world.route_xy_map_m[10], force=True)
    assert not scene.recenter_terrain(data, world.route_xy_map_m[12])  # small move: no re-centre
    moved = scene.recenter_terrain(data, world.route_xy_map_m[60])
    assert moved
    c = scene.hfield_center_xy_m
    # the window is snapped to the world grid: its centre is a grid node
    cr = world.canvas.map_to_px(c)
    np.testing.assert_allclose(cr, np.rint(cr), atol=1e-6)


def test_objects_and_tiles_present(world, scene):
    m = scene.model
    assert len(scene.tile_xy_map_m) > 10 and scene.slot_geom_ids.shape == (scene.cfg.texture_slots, 2)
    slot_geoms = scene.slot_geom_ids.ravel()
    assert np.all(m.geom_contype[slot_geoms] == 0) and np.all(m.geom_conaffinity[slot_geoms] == 0)
    assert m.nmesh == 2 * scene.cfg.texture_slots  # a mesh per slot and level of detail, not per tile
    # every tree has a trunk and a crown geom; trunks collide, crowns do not
    trunks = [
        i
        for i in range(m.ngeom)
        if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or "").endswith("_trunk")
    ]
    crowns = [
        i
        for i in range(m.ngeom)
        if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or "").endswith("_crown")
    ]
    assert trunks and crowns
    assert np.all(m.geom_conaffinity[trunks] == 1)
    # objects beyond the corridor (never seen by a camera, never hit) are left out
    o = world.objects
    d = np.min(np.hypot(*(o.xy_map_m[:, None, :] - world.route_xy_map_m[None]).transpose(2, 0, 1)), axis=1)
    n_trees = int(np.sum((o.kind == 0) & (d <= scene.cfg.corridor_m)))
    assert len(trunks) == n_trees
    # the physics model: the UGV, the height field and only the colliding objects within reach of the route
    pm = scene.physics_model
    names = [mujoco.mj_id2name(pm, mujoco.mjtObj.mjOBJ_GEOM, i) or "" for i in range(pm.ngeom)]
    assert not any(nm.startswith(C.TILE_PREFIX) for nm in names)
    p_trunks = [nm for nm in names if nm.endswith("_trunk")]
    assert len(p_trunks) == int(np.sum((o.kind == 0) & (d <= scene.cfg.physics_objects_m)))
    assert not any(nm.endswith("_crown") and f"{nm[:-6]}_trunk" in names for nm in names)  # no tree crowns


def test_culling_limits_drawn_geoms(world, scene):
    """Only geoms near the camera and in its view cone are put in the visible group."""
    p = np.array([*world.route_xy_map_m[0], 5.0])
    data = mujoco.MjData(scene.model)
    n_fwd = scene.prepare_render(data, p, np.array([1.0, 0.0, -0.2]), np.deg2rad(100), Modality.RGB)
    vis = scene.model.geom_group == C.GROUP_VISIBLE
    assert n_fwd == vis.sum() > 0
    assert vis.sum() < len(scene.tile_xy_map_m) + len(scene.obj_geom_ids)
    loaded = np.flatnonzero(scene.tile_slot >= 0)
    near_vis, far_vis = vis[scene.slot_geom_ids[scene.tile_slot[loaded]]].T  # per loaded tile
    assert vis[scene.slot_geom_ids.ravel()].sum() == near_vis.sum() + far_vis.sum()  # only loaded tiles drawn
    xy = scene.tile_xy_map_m[loaded[near_vis | far_vis]]
    # near tiles use the fine mesh, far ones the coarse one, never both
    assert not (near_vis & far_vis).any()
    d_fine = np.hypot(*(scene.tile_xy_map_m[loaded[near_vis]] - p[:2]).T)
    assert np.all(d_fine <= scene.cfg.lod_distance_m)
    assert np.all(np.hypot(*(xy - p[:2]).T) < scene.cfg.render_radius_m + scene.tile_radius_m)
    assert np.all(xy[:, 0] - p[0] > -(scene.tile_radius_m + 3.0))  # nothing behind a camera looking east
    scene.prepare_render(data, p, np.array([0.0, 0.0, -1.0]), np.deg2rad(100), Modality.IR)
    slots = np.flatnonzero((scene.model.geom_group[scene.slot_geom_ids] == C.GROUP_VISIBLE).any(axis=1))
    assert len(slots) and np.all(scene.slot_tile[slots] >= 0)
    for lod in (0, 1):
        np.testing.assert_array_equal(scene.model.geom_matid[scene.slot_geom_ids[slots, lod]], scene.slot_mat_ir[slots])


def test_texture_streaming_follows_the_vehicle(world):
    """Slots hold exactly the textures of the tiles near the last streaming point; far tiles get evicted."""
    scene = build_scene(
        world, Season.SUMMER, TimeOfDay.DAY, SceneConfig(texture_slots=90, render_radius_m=40)
    )
    m = scene.model
    for xy in (world.route_xy_map_m[0], world.route_xy_map_m[-1], world.route_xy_map_m[50]):
        before = scene.slot_version.copy()
        scene.stream_tiles(xy)
        d = np.hypot(*(scene.tile_xy_map_m - xy).T)
        near = np.flatnonzero(d <= scene.stream_radius_m)
        assert np.all(scene.tile_slot[near] >= 0)
        loaded = np.flatnonzero(scene.tile_slot >= 0)
        np.testing.assert_array_equal(scene.slot_tile[scene.tile_slot[loaded]], loaded)
        assert np.any(scene.slot_version != before)
        for t in near[:5]:
            k = scene.tile_slot[t]
            adr, n = m.tex_adr[scene.slot_tex_rgb[k]], scene.tile_tex_rgb[t].size
            np.testing.assert_array_equal(m.tex_data[adr : adr + n], scene.tile_tex_rgb[t].ravel())
            np.testing.assert_allclose(_drawn_vertices(m, scene.slot_geom_ids[k, 0], scene.slot_mesh_ids[k, 0]),
                                       _own_mesh(world, scene, t, scene.cfg.tile_vertex_m)[0], atol=1e-4)
    with pytest.raises(ValueError, match="texture slots"):
        small = build_scene(world, Season.SUMMER, TimeOfDay.DAY, SceneConfig(texture_slots=4))
        small.stream_tiles(world.route_xy_map_m[0])


def _drawn_vertices(m: mujoco.MjModel, geom: int, mesh: int) -> np.ndarray:
    """(V,3) map m: a compiled mesh geom's vertices where they are drawn (the geom's pose applied)."""
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, m.geom_quat[geom])
    adr, n = m.mesh_vertadr[mesh], m.mesh_vertnum[mesh]
    return m.geom_pos[geom] + m.mesh_vert[adr : adr + n].astype(np.float64) @ R.reshape(3, 3).T


def _own_mesh(world, scene, tile: int, step: float):
    from sim.world.tile_mesh import tile_mesh

    return tile_mesh(*scene.tile_sw_m[tile], scene.cfg.tile_size_m, step, world, canopy=scene.canopy)


def test_a_streamed_tile_is_drawn_as_mujoco_compiles_it(world, scene):
    """A tile put into a slot has the vertices and normals MuJoCo's compiler gives the same tile as a mesh of its
    own, at both levels of detail (the normals area-weighted; not compared on the skirt, whose two-sided faces
    cancel them, so that MuJoCo's normal there is its rounding: +z or sideways, under the neighbouring tiles)."""
    from sim.world.tile_mesh import tile_origin

    scene.stream_tiles(world.route_xy_map_m[len(world.route_xy_map_m) // 2], force=True)
    m = scene.model
    tile = int(np.flatnonzero(scene.tile_slot >= 0)[-1])
    k = scene.tile_slot[tile]
    origin = tile_origin(scene.tile_xy_map_m[tile], _own_mesh(world, scene, tile, scene.cfg.tile_vertex_m)[0])
    for lod, step in enumerate((scene.cfg.tile_vertex_m, scene.cfg.tile_far_vertex_m)):
        verts, faces, uv = _own_mesh(world, scene, tile, step)
        spec = mujoco.MjSpec()
        mesh = spec.add_mesh(name="own")
        mesh.uservert = (verts - origin).ravel().astype(np.float32)
        mesh.userface = faces.ravel().astype(np.int32)
        mesh.usertexcoord = uv.ravel().astype(np.float32)
        mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="own", pos=origin, contype=0,
                                conaffinity=0, mass=0.0)
        own = spec.compile()
        geom, mid = scene.slot_geom_ids[k, lod], scene.slot_mesh_ids[k, lod]
        np.testing.assert_allclose(_drawn_vertices(m, geom, mid), _drawn_vertices(own, 0, 0), atol=1e-4)

        def world_normals(model, g, me):
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, model.geom_quat[g])
            adr, n = model.mesh_normaladr[me], model.mesh_normalnum[me]
            return model.mesh_normal[adr : adr + n] @ R.reshape(3, 3).T

        surface = (int(round(scene.cfg.tile_size_m / step)) + 1) ** 2  # the grid's vertices; the skirt's follow
        np.testing.assert_allclose(world_normals(m, geom, mid)[:surface], world_normals(own, 0, 0)[:surface],
                                   atol=1e-5)


def test_top_down_texture_orientation(world):
    """Looking straight down at the ground (IR: emissive texture, no lighting) reproduces render_ground there:
    the tile texture is north-up and not mirrored."""
    from sim.world.appearance import render_ground
    from simimap.geo import MapCanvas

    scene = build_scene(world, Season.SUMMER, TimeOfDay.DAY, SceneConfig(fog_start_m=500, fog_end_m=600))
    m = scene.model
    data = mujoco.MjData(m)
    center = world.route_xy_map_m[len(world.route_xy_map_m) // 2]
    data.qpos[0:3] = [center[0], center[1], -200.0]  # move the UGV out of the way
    mujoco.mj_forward(m, data)
    z = float(world.height_at(center))
    height = 30.0
    scene.prepare_render(
        data, np.array([center[0], center[1], z + height]), np.array([0.0, 0.0, -1.0]), 1.0, Modality.IR
    )
    size = 160
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = [center[0], center[1], z]
    cam.distance = height
    cam.elevation = -90.0
    cam.azimuth = 90.0  # image up = +y (north)
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 0
    opt.geomgroup[C.GROUP_VISIBLE] = 1
    with mujoco.Renderer(m, size, size) as r:
        r.update_scene(data, camera=cam, scene_option=opt)
        r.scene.nlight = 0
        img = r.render().mean(axis=2)
    fovy = m.vis.global_.fovy
    ground_m = 2 * height * np.tan(np.deg2rad(fovy) / 2)
    canvas = MapCanvas.around(center, size, ground_m / size)
    expect = render_ground(world, canvas, Season.SUMMER, TimeOfDay.DAY, Modality.IR).mean(axis=2)

    def ncc(a, b):
        a, b = a - a.mean(), b - b.mean()
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))

    inner = (slice(20, -20), slice(20, -20))  # away from the perspective of terrain relief at the edges
    good = ncc(img[inner], expect[inner])
    assert good > 0.6, good
    assert good > ncc(img[inner], expect[::-1][inner]) + 0.2  # not flipped north-south
    assert good > ncc(img[inner], expect[:, ::-1][inner]) + 0.2  # not mirrored east-west


@pytest.mark.parametrize("name", ["smoke"])
def test_smoke_scene_compiles_and_steps_cleanly(name):
    from sim.world.generate import generate_world

    world = generate_world(load_scenario(name))
    scene = build_scene(world, world.scenario.drive.season, world.scenario.drive.time_of_day)
    m = scene.physics_model
    d = mujoco.MjData(m)
    start = world.route_xy_map_m[0]
    scene.recenter_terrain(d, start, force=True)
    d.qpos[0:3] = [start[0], start[1], float(world.height_at(start)) + 0.3]
    for _ in range(800):  # 2 s: the UGV falls onto the terrain and settles
        mujoco.mj_step(m, d)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert all(d.warning[i].number == 0 for i in range(len(d.warning))), [w.number for w in d.warning]
    assert np.linalg.norm(d.qvel[0:3]) < 0.2  # at rest
    assert d.qpos[2] > world.height_at(start) - 0.05  # on, not through, the ground


@pytest.mark.slow
@pytest.mark.parametrize("path", sorted(SCENES_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_every_scene_compiles(path):
    from sim.world.generate import generate_world

    world = generate_world(load_scenario(path))
    scene = build_scene(world, world.scenario.drive.season, world.scenario.drive.time_of_day)
    d = mujoco.MjData(scene.physics_model)
    scene.recenter_terrain(d, world.route_xy_map_m[0], force=True)
    for _ in range(50):
        mujoco.mj_step(scene.physics_model, d)
    assert np.all(np.isfinite(d.qpos))
    assert all(d.warning[i].number == 0 for i in range(len(d.warning)))


def test_render_terrain_shows_the_ground_vegetation_top_when_the_lidar_sees_the_layer(world):
    """With sensors.lidar.ground_vegetation on, the cameras' ground surface is the layer's top (soil height +
    layer height at every vertex), so a LiDAR return from the grass and the camera pixel that colours it look at
    the same surface; the trail (no layer) keeps the soil height."""
    from sim.world.ground_cover import GroundVegetation
    from sim.world.tile_mesh import tile_mesh as _tile_mesh

    veg = GroundVegetation.of_world(world)
    x0, y0 = world.route_xy_map_m[40] - 10.0
    bare, _, _ = _tile_mesh(x0, y0, 20.0, 1.0, world, skirt_m=0.0)
    grass, _, _ = _tile_mesh(x0, y0, 20.0, 1.0, world, skirt_m=0.0, canopy=veg)
    layer_h = veg.at(bare[:, :2])[0]
    np.testing.assert_allclose(grass[:, 2] - bare[:, 2], layer_h, atol=1e-9)
    assert (layer_h > 0).mean() > 0.3 and (layer_h == 0).any()  # both grass and bare (trail) vertices
