"""World -> MuJoCo scene (mujoco.MjSpec -> MjModel): the vehicle, physics height field, textured render tiles,
objects, lights and sensor mounts, compiled into a `sim.world.scene.Scene`.

`build_scene` reads as the list of what it builds, each part a short function:

- **Vehicle**: `sim/ugv/ugv.xml` (robot file separate from the scene, menagerie style), loaded once for the
  render model and once for the physics model; the scene is built around it.
- **Visual settings and lights**: model extent, fog, skybox, offscreen size; a sun (directional, no shadow maps:
  they cost 4x, DESIGN.md; with `realism.camera.shadow_direct_share_pct` on, the drive's own sun, its shadows baked
  into the ground textures by sim.realism.shadows) by day; at night the sun is off, ambient is ~0 and the UGV's
  head- and work lights are on.
- **Sensor mounts**: camera poses / fov and the LiDAR site from the scenario's sensor configuration
  (`sim.ugv.mounts`, the rig's calibration).
- **Physics terrain**: one height field (`constants.TERRAIN_HFIELD`) that is a *window* of `world.height_m`
  (default 97 m x 97 m at the world's grid) on a mocap body, moved with the vehicle by
  `Scene.recenter_terrain`. It is in geom group `GROUP_PHYSICS_ONLY` and never drawn (the tiles are drawn
  instead).
- **Render terrain** (sim.world.build_tiles): textured mesh tiles over the route corridor, their ground
  textures rendered once into a CPU-side cache and streamed into `texture_slots` slot textures.
- **Objects** (sim.world.build_objects): trees, bushes and rocks within the corridor.
- **Two models**: the render model holds everything that is drawn (tiles, every object in the corridor);
  the physics model only the UGV, the height field and the colliding objects within `physics_objects_m` of
  the route. Both share the UGV's bodies and joints, so a render state is the physics qpos (sim.sensors.camera).

What the Scene does while driving (streaming, culling, the moving height-field window) is in sim.world.scene.
"""

from __future__ import annotations

import logging

import mujoco
import numpy as np
from scipy.spatial import cKDTree

from sim.realism.shadows import ShadowBake
from sim.realism.solar import Sun, drive_sun
from sim.scenario import Season, SensorsConfig, TimeOfDay
from sim.ugv import constants as C
from sim.ugv.mounts import R_MJCAM_CV, camera_intrinsics, camera_pose_base, lidar_pose_base
from sim.world.build_objects import OBJ_MAT_IR, OBJ_MAT_RGB, ObjectGeoms, add_objects
from sim.world.build_tiles import (
    add_texture_slots,
    add_tile_slots,
    slot_mesh_names,
    slot_names,
    texture_px,
    tile_corners,
    tile_textures,
)
from sim.world.ground_cover import GroundVegetation
from sim.world.model import World
from sim.world.scene import Scene, SceneConfig
from simimap.types import Modality

__all__ = ["Scene", "SceneConfig", "build_scene"]

log = logging.getLogger(__name__)

DAY_SKY = ((0.35, 0.55, 0.85), (0.78, 0.84, 0.9))  # (zenith, horizon) colour, 0-1
SUN_DIFFUSE_RGB = (0.72, 0.7, 0.66)  # the GL sun: diffuse * max(n.s, 0) + ambient per channel
SUN_AMBIENT_RGB = (0.38, 0.4, 0.43)
NIGHT_SKY = ((0.01, 0.01, 0.02), (0.02, 0.02, 0.03))


def build_scene(
    world: World,
    season: Season,
    time_of_day: TimeOfDay,
    cfg: SceneConfig | None = None,
    vegetation: GroundVegetation | None = None,
) -> Scene:
    """Build and compile the MuJoCo scene of a World for one drive season and time of day.

    vegetation: the ground-vegetation layer whose top the render terrain shows when
    `Scenario.ground_vegetation` is on (None: built from the world's land cover; pass the LiDAR's to
    build it once).

    The UGV (sim/ugv/ugv.xml) is placed at the map origin; the simulation puts it on the route start.
    Raises ValueError if the world is too small for the physics window or the route leaves the world.
    """
    cfg = cfg or SceneConfig()
    sensors = world.scenario.sensors
    night = time_of_day is TimeOfDay.NIGHT
    spec = _vehicle_spec(f"scene_{world.scenario.name}")
    sky = _visual_settings(spec, cfg, sensors, night)
    bake = drive_shadows(world, night)
    _add_lights(spec, cfg, sensors, night, None if bake is None else bake.sun)
    _set_sensor_mounts(spec, sensors)
    n, z0, zrange = _add_terrain_window(spec, world, cfg)
    pspec = _vehicle_spec(f"physics_{world.scenario.name}")
    pspec.site(C.LIDAR_SITE).pos = lidar_pose_base(sensors.lidar)[:3, 3]
    _add_terrain_window(pspec, world, cfg)

    sw, centers = tile_corners(world, cfg)
    # with the LiDAR's ground-vegetation layer on, the cameras see its top, as the LiDAR does (ground_cover.py)
    canopy = None
    if len(sw) and world.scenario.ground_vegetation:
        canopy = vegetation if vegetation is not None else GroundVegetation.of_world(world)
    tile_tex_rgb, tile_tex_ir = tile_textures(world, sw, cfg, season, time_of_day, bake, canopy)
    n_slots = int(cfg.texture_slots) if len(sw) else 0  # no tiles (render_terrain off): no slots
    add_texture_slots(spec, n_slots, texture_px(cfg)[1])
    add_tile_slots(spec, world, sw, centers, cfg, canopy, n_slots)
    objects = add_objects(spec, pspec, world, cfg, season, time_of_day)

    model = spec.compile()
    physics_model = pspec.compile()
    if physics_model.nq != model.nq or physics_model.nbody != model.nbody:
        raise RuntimeError("the physics and render models must share the UGV's bodies and joints")
    log.info(
        "scene %s: %d tiles, %d object geoms, %d textures, hfield window %dx%d",
        world.scenario.name,
        len(sw),
        len(objects.names),
        model.ntex,
        n,
        n,
    )
    scene = Scene(
        model=model,
        physics_model=physics_model,
        world=world,
        season=season,
        time_of_day=time_of_day,
        cfg=cfg,
        **_tile_fields(model, sw, centers, cfg, tile_tex_rgb, tile_tex_ir, n_slots),
        canopy=canopy,
        **_object_fields(model, objects),
        hfield_id=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, C.TERRAIN_HFIELD),
        hfield_mocap_id=int(model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, C.TERRAIN_BODY)]),
        hfield_n=n,
        hfield_z0_m=z0,
        hfield_zrange_m=zrange,
        hfield_center_xy_m=np.array([np.inf, np.inf]),
        sky_top_rgb=tuple(sky[0]),
        sky_horizon_rgb=tuple(sky[1]),
    )
    scene._tile_tree = cKDTree(scene.tile_xy_map_m) if len(scene.tile_xy_map_m) else None
    scene._obj_tree = cKDTree(scene.obj_xy_map_m) if len(scene.obj_geom_ids) else None
    return scene


def _vehicle_spec(model_name: str) -> mujoco.MjSpec:
    """A fresh spec of the UGV (sim/ugv/ugv.xml) to build a scene around."""
    spec = mujoco.MjSpec.from_file(str(C.UGV_XML))
    spec.modelname = model_name
    return spec


def _visual_settings(
    spec: mujoco.MjSpec, cfg: SceneConfig, sensors: SensorsConfig, night: bool
) -> tuple[list[float], list[float]]:
    """Clip planes, fog, offscreen buffer, mesh detail and the sky; returns the sky's (zenith, horizon) rgb."""
    extent = 100.0  # MuJoCo scales znear/zfar/fog by the model extent: fix it to 100 m
    spec.stat.extent = extent
    spec.stat.center = [0.0, 0.0, 0.0]
    vis = spec.visual
    vis.map.znear = 0.05 / extent
    vis.map.zfar = 400.0 / extent
    vis.map.fogstart = cfg.fog_start_m / extent
    vis.map.fogend = cfg.fog_end_m / extent
    vis.headlight.active = 0  # the viewer's headlight is not a real light: the sun / headlights light the scene
    vis.headlight.ambient = [0.0, 0.0, 0.0]
    vis.headlight.diffuse = [0.0, 0.0, 0.0]
    vis.headlight.specular = [0.0, 0.0, 0.0]
    vis.quality.shadowsize = 0
    vis.quality.offsamples = cfg.msaa_samples
    cam_cfg = sensors.camera
    vis.global_.offwidth = max(640, cam_cfg.width_px)
    vis.global_.offheight = max(480, cam_cfg.height_px)
    vis.quality.numslices = 12  # ellipsoids/cylinders: fewer vertices per object (render cost ~ vertices)
    vis.quality.numstacks = 6
    vis.quality.numquads = 1
    sky_top, sky_horizon = (list(c) for c in (NIGHT_SKY if night else DAY_SKY))
    vis.rgba.fog = [*sky_horizon, 1.0]
    vis.rgba.haze = [*sky_horizon, 1.0]
    sky = spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        width=256,
        height=256,
    )
    sky.rgb1 = sky_top
    sky.rgb2 = sky_horizon
    return sky_top, sky_horizon


def drive_shadows(world: World, night: bool) -> ShadowBake | None:
    """The drive's sun and shadow bake (sim.realism.shadows) when `realism.camera.shadow_direct_share_pct` is on
    and it is day; None: the scene's fixed sun (SceneConfig.sun_*), no baked shadows."""
    share = world.scenario.realism.resolved().camera.value("shadow_direct_share_pct") / 100.0
    if night or share <= 0:
        return None
    return ShadowBake(drive_sun(world.scenario), share, SUN_AMBIENT_RGB, SUN_DIFFUSE_RGB)


def _add_lights(spec: mujoco.MjSpec, cfg: SceneConfig, sensors: SensorsConfig, night: bool, sun: Sun | None) -> None:
    """The sun by day (the drive's `sun`, or SceneConfig's when None); the UGV's head- and work lights (in ugv.xml)
    at night, reaching `headlight_range_m`."""
    if sun is None:
        el, az = np.deg2rad(cfg.sun_elevation_deg), np.deg2rad(cfg.sun_azimuth_deg)
        sun_dir = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    else:
        sun_dir = -np.array(sun.direction_map())
    spec.worldbody.add_light(
        name=C.SUN_LIGHT,
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0, 0, 100],
        dir=sun_dir,
        diffuse=list(SUN_DIFFUSE_RGB),
        ambient=list(SUN_AMBIENT_RGB),
        specular=[0.05, 0.05, 0.05],
        castshadow=False,
        active=not night,
    )
    for light in spec.lights:
        if light.name in C.HEADLIGHTS:
            light.active = night
            light.attenuation = [1.0, 0.0, 8.0 / sensors.camera.headlight_range_m**2]


def _set_sensor_mounts(spec: mujoco.MjSpec, sensors: SensorsConfig) -> None:
    """Camera poses and field of view, and the LiDAR site, from the scenario's rig (sim.ugv.mounts)."""
    _, fovy = camera_intrinsics(sensors.camera)
    for cam in spec.cameras:
        modality = Modality.IR if cam.name in C.IR_CAMERAS else Modality.RGB
        side = cam.name.split("_", 1)[1]
        T = camera_pose_base(sensors.camera, C.CAMERA_SIDES.index(side), modality)
        cam.pos = T[:3, 3]
        cam.quat = _quat_from_matrix(T[:3, :3] @ R_MJCAM_CV)
        cam.fovy = fovy
    spec.site(C.LIDAR_SITE).pos = lidar_pose_base(sensors.lidar)[:3, 3]


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _add_terrain_window(spec: mujoco.MjSpec, world: World, cfg: SceneConfig) -> tuple[int, float, float]:
    """Add the physics height-field window on its mocap body; returns (rows = cols, z0_m, zrange_m)."""
    g = world.canvas.m_per_px
    h, w = world.height_m.shape
    n = int(2 * round(cfg.hfield_half_size_m / g) + 1)
    n = min(n, (min(h, w) - 1) // 2 * 2 + 1)
    if n < 9:
        raise ValueError(f"world height grid {world.height_m.shape} is too small for a physics height field")
    z_min, z_max = float(world.height_m.min()), float(world.height_m.max())
    z0, zrange = z_min - 1.0, max(z_max - z_min + 2.0, 1.0)
    half = (n - 1) / 2 * g
    hf = spec.add_hfield(name=C.TERRAIN_HFIELD, nrow=n, ncol=n, size=[half, half, zrange, 1.0])
    hf.userdata = np.zeros(n * n, np.float32)  # filled by Scene.recenter_terrain
    tb = spec.worldbody.add_body(name=C.TERRAIN_BODY, mocap=True, pos=[0, 0, z0])
    tb.add_geom(
        name=C.TERRAIN_GEOM,
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname=C.TERRAIN_HFIELD,
        contype=0,
        conaffinity=1,
        group=C.GROUP_PHYSICS_ONLY,
        friction=[1.0, 0.02, 0.002],
        rgba=[0.4, 0.35, 0.3, 1],
    )
    return n, z0, zrange


def _tile_fields(
    model: mujoco.MjModel,
    sw: np.ndarray,
    centers: np.ndarray,
    cfg: SceneConfig,
    tile_tex_rgb: np.ndarray,
    tile_tex_ir: np.ndarray,
    n_slots: int,
) -> dict:
    """The Scene's tile and slot fields: the T tiles (corners, centres, textures) and the compiled ids of the
    n_slots slots (textures, materials, near/far meshes and geoms)."""
    n_tiles = len(centers)

    def gid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    def mid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, name)

    def meid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MESH, name)

    def tid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, name)

    names = slot_names(n_slots)
    return dict(
        tile_sw_m=sw.astype(np.float64),
        tile_xy_map_m=centers.astype(np.float64),
        tile_radius_m=cfg.tile_size_m / np.sqrt(2),
        tile_tex_rgb=tile_tex_rgb,
        tile_tex_ir=tile_tex_ir,
        slot_tex_rgb=np.array([tid(a) for a, _ in names], np.intp),
        slot_tex_ir=np.array([tid(b) for _, b in names], np.intp),
        slot_mat_rgb=np.array([mid(a) for a, _ in names], np.intp),
        slot_mat_ir=np.array([mid(b) for _, b in names], np.intp),
        slot_geom_ids=np.array([[gid(n) for n in slot_mesh_names(k)] for k in range(n_slots)], np.intp).reshape(-1, 2),
        slot_mesh_ids=np.array([[meid(n) for n in slot_mesh_names(k)] for k in range(n_slots)], np.intp).reshape(-1, 2),
        tile_slot=np.full(n_tiles, -1, np.intp),
        slot_tile=np.full(n_slots, -1, np.intp),
        slot_version=np.zeros(n_slots, np.int64),
    )


def _object_fields(model: mujoco.MjModel, objects: ObjectGeoms) -> dict:
    """The Scene's object fields: compiled geom ids, centres, radii, colours and materials of the object geoms."""
    return dict(
        obj_geom_ids=np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, nm) for nm in objects.names], dtype=np.intp
        ),
        obj_xy_map_m=np.asarray(objects.xy_map_m, np.float64).reshape(-1, 2),
        obj_radius_m=np.asarray(objects.radius_m, np.float64),
        obj_rgba_rgb=np.asarray(objects.rgba_rgb, np.float32).reshape(-1, 4),
        obj_rgba_ir=np.asarray(objects.rgba_ir, np.float32).reshape(-1, 4),
        obj_mat_rgb=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, OBJ_MAT_RGB),
        obj_mat_ir=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, OBJ_MAT_IR),
    )
