"""World -> MuJoCo scene (mujoco.MjSpec -> MjModel): physics height field, textured render tiles, objects,
UGV.

What the model holds, and why:

- **Physics terrain**: one height field (`constants.TERRAIN_HFIELD`) that is a *window* of `world.height_m`
  (default 97 m x 97 m at the world's grid) on a mocap body. `Scene.recenter_terrain` moves the window with
  the vehicle by copying the aligned block of the world grid into `model.hfield_data` and moving the mocap
  body, so the contact surface under the wheels never changes (same grid nodes, same heights) while memory
  and GPU upload stay independent of the world's size. MuJoCo facts (DESIGN.md): hfield rows run south ->
  north (the north-up grid is flipped); elevation is normalized to [0, 1] x size[2] above the geom's z. The
  height field is in geom group `GROUP_PHYSICS_ONLY` and never drawn (the tiles below are drawn instead).
- **Render terrain**: square mesh tiles (`tile_size_m`, vertices every `tile_vertex_m`, heights from
  `World.height_at`, plus the ground-vegetation layer's height where `sensors.lidar.ground_vegetation` is on,
  so the cameras see the grass top the LiDAR returns from: sim.world.ground_cover) over a corridor around the
  route; contype = conaffinity = 0. Their ground textures
  (`sim.world.appearance.render_ground` at the drive season and time of day, RGB and thermal IR) are rendered
  once at build time into a CPU-side cache, and *streamed*: MuJoCo's GL context holds at most 1000 textures
  and materials, so the model has a fixed pool of `texture_slots` slot textures/materials per modality, and
  `Scene.stream_textures` copies the textures of the tiles near the vehicle into free slots
  (`model.tex_data`), bumping `slot_version` so that each renderer re-uploads the changed slots
  (sim.sensors.camera). IR slot materials are emissive, so the IR image is independent of lighting.
  Outside the corridor nothing is drawn; fog hides the edge of the drawn disc.
- **Objects**: trees (trunk cylinder + crown ellipsoid), bushes and rocks (ellipsoids) within the corridor,
  coloured by `sim.world.appearance.object_colors`. Trunks, bushes and rocks collide with the vehicle; crowns
  (foliage overhead) do not.
- **Two models**: the render model holds everything that is drawn (tiles, every object in the corridor);
  the physics model only the UGV, the height field and the colliding objects within `physics_objects_m` of
  the route, because MuJoCo's kinematics touch every geom each step (12k static geoms made a step 5x slower).
  Both share the UGV's bodies and joints, so a render state is the physics qpos (sim.sensors.camera).
- **Culling** (render cost must not grow with the route): every tile and object geom lives in `GROUP_HIDDEN`;
  before each camera render, `Scene.prepare_render` moves the geoms inside that camera's view cone and within
  `render_radius_m` into `GROUP_VISIBLE` (a vectorized write to `model.geom_group`) and swaps the RGB or IR
  materials in (`model.geom_matid`, `model.geom_rgba`). So the vertices drawn depend on the view, not the
  world.
- **Lights**: a sun (directional, no shadows: they cost 4x, DESIGN.md) by day; at night the sun is off,
  ambient is ~0 and the UGV's head- and work lights are on.

The UGV comes from `sim/ugv/ugv.xml` (robot file separate from the scene, menagerie style); the scene is built
around it, and camera poses / fov and the LiDAR site are set from the scenario's sensor configuration.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial import cKDTree

from sim.scenario import CameraConfig, LidarConfig, Season, TimeOfDay
from sim.ugv import constants as C
from sim.world.ground_cover import GroundVegetation
from sim.world.model import ObjectKind, World
from simimap.config import Config
from simimap.geo import MapCanvas
from simimap.types import Modality

log = logging.getLogger(__name__)

TEXTURE_MARGIN_PX = 6  # texels around each tile's texture (covers GL filtering up to mip level ~3)
# MuJoCo camera axes (look along -z, y up) -> OpenCV camera axes (z forward, y down): flip y and z.
R_MJCAM_CV = np.diag([1.0, -1.0, -1.0])


class SceneConfig(Config):
    """How the MuJoCo scene is built from a World (render/physics trade-offs, not part of the scenario)."""

    tile_size_m: float = 20.0  # side of one render tile
    tile_vertex_m: float = 1.0  # mesh vertex spacing of the near render tiles (render cost ~ vertices drawn)
    # far level of detail: beyond ~20 m a ground pixel spans metres along the view, and 4 m vertices cut the
    # render cost by ~10 % (six cameras); skirts hide the T-junction cracks between the levels
    tile_far_vertex_m: float = 4.0
    lod_distance_m: float = 20.0  # tiles whose centre is farther from the camera use the far level of detail
    texture_m_per_px: float = 0.2  # ground texture resolution of the tiles
    corridor_m: float = 95.0  # tiles and objects are built within this distance of the route
    render_radius_m: float = 80.0  # tiles and objects farther from a camera are not drawn
    hfield_half_size_m: float = 48.0  # physics height field window: +-this around its centre
    hfield_recenter_m: float = 16.0  # move the window when the vehicle is this far from its centre
    fog_start_m: float = 45.0
    fog_end_m: float = 80.0
    sun_elevation_deg: float = 50.0
    sun_azimuth_deg: float = 135.0  # counter-clockwise from east (135 = from the north-west)
    texture_block_m: float = 200.0  # render_ground is called on blocks of this size (then cut into tiles)
    texture_slots: int = 200  # streamed tile textures per modality (GL contexts hold at most 1000 textures)
    msaa_samples: int = 0  # offscreen multisampling: 4 costs ~40 % more per image on llvmpipe
    render_terrain: bool = True  # False: no render tiles or ground textures (no cameras; builds in seconds)
    physics_objects_m: float = 30.0  # objects within this distance of the route collide (physics model)


@dataclass
class Scene:
    """A compiled MuJoCo model of a World plus what is needed to cull, re-texture and re-centre it.

    The arrays index render geoms: `tile_*` (T,) for terrain tiles, `obj_*` (G,) for object geoms.
    Positions are map-frame metres. The scene mutates its own `model` (geom groups, materials, the height
    field window); one Scene belongs to one simulation.
    """

    model: mujoco.MjModel  # the render model (everything drawn; also used by tests and tools)
    physics_model: mujoco.MjModel  # what the simulation steps: UGV, height field, objects within reach
    world: World
    season: Season
    time_of_day: TimeOfDay
    cfg: SceneConfig
    tile_geom_ids: np.ndarray  # (T,) int, near level of detail
    tile_far_geom_ids: np.ndarray  # (T,) int, far level of detail (same texture)
    tile_xy_map_m: np.ndarray  # (T,2) tile centres
    tile_radius_m: float
    tile_tex_rgb: np.ndarray  # (T,P,P,3) uint8 ground texture of each tile (row 0 = north), CPU cache
    tile_tex_ir: np.ndarray  # (T,P,P) uint8 thermal grey
    slot_tex_rgb: np.ndarray  # (K,) texture ids of the RGB slots
    slot_tex_ir: np.ndarray  # (K,)
    slot_mat_rgb: np.ndarray  # (K,) material ids of the slots
    slot_mat_ir: np.ndarray  # (K,)
    tile_slot: np.ndarray  # (T,) slot holding each tile's texture, -1 = not loaded
    slot_tile: np.ndarray  # (K,) tile in each slot, -1 = free
    slot_version: np.ndarray  # (K,) int64, bumped whenever a slot's texture data change
    obj_geom_ids: np.ndarray  # (G,)
    obj_xy_map_m: np.ndarray  # (G,2)
    obj_radius_m: np.ndarray  # (G,) horizontal bounding radius
    obj_rgba_rgb: np.ndarray  # (G,4) float32
    obj_rgba_ir: np.ndarray  # (G,4)
    obj_mat_rgb: int
    obj_mat_ir: int
    hfield_id: int
    hfield_mocap_id: int
    hfield_n: int  # rows = cols of the height field window
    hfield_z0_m: float  # height of normalized elevation 0
    hfield_zrange_m: float  # size[2]
    hfield_center_xy_m: np.ndarray  # (2,) current window centre
    sky_top_rgb: tuple[float, float, float] = (0.35, 0.55, 0.85)  # zenith colour (0-1)
    sky_horizon_rgb: tuple[float, float, float] = (0.78, 0.84, 0.9)
    _tile_tree: cKDTree | None = None
    _obj_tree: cKDTree | None = None
    _visible: np.ndarray | None = None  # geom ids now in GROUP_VISIBLE
    _stream_xy: np.ndarray | None = None  # where the textures were last streamed for

    # --- texture streaming ---------------------------------------------------------------------------------
    @property
    def stream_radius_m(self) -> float:
        return self.cfg.render_radius_m + self.tile_radius_m + 10.0

    def stream_textures(self, xy_map_m: np.ndarray, force: bool = False) -> int:
        """Load the textures of every tile within `stream_radius_m` of xy (2,) into slots; returns how many
        slots were (re)written. Does nothing while xy is within 4 m of the last call's point, unless
        `force`."""
        xy = np.asarray(xy_map_m, dtype=np.float64)[:2]
        if self._tile_tree is None:
            return 0
        if not force and self._stream_xy is not None and np.hypot(*(xy - self._stream_xy)) < 4.0:
            return 0
        self._stream_xy = xy.copy()
        need = np.asarray(self._tile_tree.query_ball_point(xy, self.stream_radius_m + 4.0), dtype=np.intp)
        K = len(self.slot_tile)
        if len(need) > K:
            raise ValueError(
                f"{len(need)} terrain tiles lie within {self.stream_radius_m:.0f} m but the scene has "
                f"only {K} "
                f"texture slots: raise SceneConfig.texture_slots or lower render_radius_m"
            )
        needed = np.zeros(len(self.tile_slot), bool)
        needed[need] = True
        new = need[self.tile_slot[need] < 0]
        if len(new) == 0:
            return 0
        free = np.flatnonzero((self.slot_tile < 0) | ~needed[np.maximum(self.slot_tile, 0)])
        m = self.model
        for tile, slot in zip(new, free[: len(new)], strict=True):
            old = self.slot_tile[slot]
            if old >= 0:
                self.tile_slot[old] = -1
            self.slot_tile[slot] = tile
            self.tile_slot[tile] = slot
            for tex_id, pixels in (
                (self.slot_tex_rgb[slot], self.tile_tex_rgb[tile]),
                (self.slot_tex_ir[slot], np.repeat(self.tile_tex_ir[tile][..., None], 3, 2)),
            ):
                adr = m.tex_adr[tex_id]
                m.tex_data[adr : adr + pixels.size] = pixels.ravel()
            self.slot_version[slot] += 1
        return len(new)

    # --- physics terrain -----------------------------------------------------------------------------------
    def recenter_terrain(self, data: mujoco.MjData, xy_map_m: np.ndarray, force: bool = False) -> bool:
        """Move the physics height-field window so that it is centred (to the grid) near `xy_map_m` (2,).

        Does nothing (returns False) while the point is within `hfield_recenter_m` of the current centre,
        unless `force`. The window is snapped to world grid nodes, so heights under the wheels do not change.
        """
        xy = np.asarray(xy_map_m, dtype=np.float64)
        if not force and np.max(np.abs(xy - self.hfield_center_xy_m)) < self.cfg.hfield_recenter_m:
            return False
        canvas = self.world.canvas
        n = self.hfield_n
        h, w = self.world.height_m.shape
        cr = canvas.map_to_px(xy)
        c0 = int(np.clip(np.rint(cr[0]) - (n - 1) // 2, 0, w - n))
        r0 = int(np.clip(np.rint(cr[1]) - (n - 1) // 2, 0, h - n))
        block = self.world.height_m[r0 : r0 + n, c0 : c0 + n][::-1]  # hfield rows run south -> north
        elev = (block.astype(np.float64) - self.hfield_z0_m) / self.hfield_zrange_m
        elev = elev.ravel().astype(np.float32)
        for m in (self.physics_model, self.model):
            adr = m.hfield_adr[self.hfield_id]
            m.hfield_data[adr : adr + n * n] = elev
        center = canvas.px_to_map(np.array([c0 + (n - 1) / 2, r0 + (n - 1) / 2]))
        self.hfield_center_xy_m = center
        data.mocap_pos[self.hfield_mocap_id] = [center[0], center[1], self.hfield_z0_m]
        return True

    # --- rendering -----------------------------------------------------------------------------------------
    def prepare_render(
        self,
        cam_pos_map_m: np.ndarray,
        cam_forward_map: np.ndarray,
        hfov_rad: float,
        modality: Modality,
        rad_per_px: float = 0.0,
    ) -> int:
        """Show only the tiles/objects in one camera's view and swap in the modality's materials.

        cam_pos_map_m (3,), cam_forward_map (3,) unit optical axis in the map frame. A geom is shown when it
        is within `render_radius_m` of the camera and its bounding circle overlaps the horizontal view cone
        (plus a margin for the vertical field of view); tiles farther than `lod_distance_m` use their coarse
        mesh; objects smaller than one pixel (`rad_per_px`: the camera's angle per pixel) are skipped.
        Returns the number of geoms shown.
        """
        m = self.model
        if self._visible is not None and len(self._visible):
            m.geom_group[self._visible] = C.GROUP_HIDDEN
        p = np.asarray(cam_pos_map_m, dtype=np.float64)[:2]
        self.stream_textures(p)
        f = np.asarray(cam_forward_map, dtype=np.float64)[:2]
        fn = np.linalg.norm(f)
        # a camera looking (nearly) straight down sees all around: no yaw culling
        yaw_cull = fn > 0.2
        half = 0.5 * hfov_rad + np.deg2rad(8.0)
        radius = self.cfg.render_radius_m
        shown = []
        tiles_shown = np.zeros(0, np.intp)
        for tree, ids, xy, rad in (
            (self._tile_tree, self.tile_geom_ids, self.tile_xy_map_m, None),
            (self._obj_tree, self.obj_geom_ids, self.obj_xy_map_m, self.obj_radius_m),
        ):
            if tree is None:
                continue
            r_obj = self.tile_radius_m if rad is None else None
            idx = np.asarray(
                tree.query_ball_point(p, radius + (self.tile_radius_m if rad is None else 12.0)),
                dtype=np.intp,
            )
            if len(idx) == 0:
                continue
            d = xy[idx] - p
            dist = np.hypot(d[:, 0], d[:, 1])
            rr = np.full(len(idx), r_obj) if rad is None else rad[idx]
            keep = dist - rr < radius
            if yaw_cull:
                ang = np.abs(np.angle((d[:, 0] + 1j * d[:, 1]) * np.conj(f[0] + 1j * f[1])))
                slack = np.arcsin(np.clip(rr / np.maximum(dist, 1e-6), 0.0, 1.0))
                keep &= (ang <= half + slack) | (dist <= rr + 3.0)
            if rad is None:
                keep &= self.tile_slot[idx] >= 0
                tiles_shown = idx[keep]
                far = dist[keep] > self.cfg.lod_distance_m
                shown.append(np.where(far, self.tile_far_geom_ids[tiles_shown], ids[tiles_shown]))
            else:
                keep &= rr >= rad_per_px * np.maximum(dist, 1e-6)
                shown.append(ids[idx[keep]])
        vis = np.concatenate(shown) if shown else np.zeros(0, np.intp)
        m.geom_group[vis] = C.GROUP_VISIBLE
        self._visible = vis
        slots = self.tile_slot[tiles_shown]
        tile_geoms = np.concatenate([self.tile_geom_ids[tiles_shown], self.tile_far_geom_ids[tiles_shown]])
        if modality is Modality.IR:
            m.geom_matid[tile_geoms] = np.tile(self.slot_mat_ir[slots], 2)
            m.geom_matid[self.obj_geom_ids] = self.obj_mat_ir
            m.geom_rgba[self.obj_geom_ids] = self.obj_rgba_ir
        else:
            m.geom_matid[tile_geoms] = np.tile(self.slot_mat_rgb[slots], 2)
            m.geom_matid[self.obj_geom_ids] = self.obj_mat_rgb
            m.geom_rgba[self.obj_geom_ids] = self.obj_rgba_rgb
        return len(vis)


# ----------------------------------------------------------------------------------------------------------
def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def camera_rotation_base(yaw_deg: float, pitch_down_deg: float) -> np.ndarray:
    """(3,3) rotation of a camera's OpenCV frame (x right, y down, z forward) in the base frame."""
    psi, th = np.deg2rad(yaw_deg), np.deg2rad(pitch_down_deg)
    fwd = np.array([np.cos(th) * np.cos(psi), np.cos(th) * np.sin(psi), -np.sin(th)])
    right = np.array([np.sin(psi), -np.cos(psi), 0.0])
    down = np.cross(fwd, right)
    return np.stack([right, down, fwd], axis=1)


def camera_pose_base(cfg: CameraConfig, index: int, modality: Modality) -> np.ndarray:
    """(4,4) T_base_cam (OpenCV axes) of camera `index` (0 front, 1 left, 2 right) of a modality.

    Cameras sit at `mount_height_m` on a roof rack that reaches past the body (front at the bumper, sides
    beyond the body's flanks: x = 0.3 + 1.75 cos(yaw), y = 1.05 sin(yaw)), so the body hides little of the
    view; the IR camera of each side is 0.12 m to the right of its RGB twin (as on a dual-camera mount).
    """
    yaw = cfg.yaw_offsets_deg[index]
    R = camera_rotation_base(yaw, cfg.pitch_down_deg)
    psi = np.deg2rad(yaw)
    p = np.array([0.3 + 1.75 * np.cos(psi), 1.05 * np.sin(psi), cfg.mount_height_m])
    if modality is Modality.IR:
        p = p + 0.12 * R[:, 0]
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def camera_intrinsics(cfg: CameraConfig) -> tuple[np.ndarray, float]:
    """(K (3,3), fovy_deg) of a pinhole camera with square pixels, principal point at the image centre.

    OpenCV pixel convention (centres at integers): cx = (W-1)/2, cy = (H-1)/2; f = (W/2) / tan(hfov/2).
    MuJoCo's `fovy` is the vertical field of view of the same pinhole: 2 atan((H/2) / f).
    """
    w, h = cfg.width_px, cfg.height_px
    f = 0.5 * w / np.tan(0.5 * np.deg2rad(cfg.hfov_deg))
    K = np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    fovy = float(np.rad2deg(2.0 * np.arctan(0.5 * h / f)))
    return K, fovy


def lidar_pose_base(cfg: LidarConfig) -> np.ndarray:
    """(4,4) T_base_lidar: on the roof mast, 0.3 m ahead of the base origin, axes aligned with the base."""
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, cfg.mount_height_m]
    return T


def _route_distance(world: World, xy: np.ndarray) -> np.ndarray:
    """(N,) distance of (N,2) points to the route polyline (to its ~1 m vertices, +0.5 m at most)."""
    return cKDTree(world.route_xy_map_m).query(xy, k=1)[0]


def _tile_mesh(
    x0: float,
    y0: float,
    size: float,
    step: float,
    world: World,
    skirt_m: float = 0.3,
    tex_margin: float = 0.0,
    canopy: GroundVegetation | None = None,
) -> tuple[np.ndarray, ...]:
    """Vertices (V,3), faces (F,3) and texcoords (V,2) of one terrain tile whose south-west corner is x0, y0.

    Texture coordinates: u east, v = 0 at the north edge of the tile's texture (a north-up texture buffer's
    row 0 is v = 0). The texture covers the tile plus `tex_margin` (a fraction of the texture's side) on every
    side, so that GL's wrap-around filtering at the texture's edges (MuJoCo textures repeat) never reaches the
    drawn tile: without it, mip-mapped tile borders show as seams.
    A skirt (the border copied `skirt_m` down, with its own vertices so the surface normals are untouched)
    hides the hairline cracks where a fine tile meets a coarse one (T-junctions between levels of detail).
    canopy: the ground-vegetation layer whose top the cameras see (the surface is raised by its height).
    """
    n = int(round(size / step)) + 1
    s = np.linspace(0.0, size, n)
    X, Y = np.meshgrid(x0 + s, y0 + s)
    XY = np.stack([X, Y], axis=-1)
    Z = world.height_at(XY)
    if canopy is not None:
        Z = Z + canopy.at(XY.reshape(-1, 2))[0].reshape(Z.shape)
    verts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    scale = 1.0 - 2.0 * tex_margin
    uv = tex_margin + scale * np.stack([(X.ravel() - x0) / size, (y0 + size - Y.ravel()) / size], axis=1)
    i = np.arange(n - 1)
    r, c = np.meshgrid(i, i, indexing="ij")
    a = (r * n + c).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    if skirt_m > 0:
        k = np.arange(n - 1)
        ring = np.concatenate([k, (n - 1) + k * n, (n * n - 1) - k, (n - 1 - k) * n])  # closed loop
        v0 = len(verts)
        top, bot = verts[ring], verts[ring] - [0.0, 0.0, skirt_m]
        verts = np.concatenate([verts, top, bot])
        uv = np.concatenate([uv, uv[ring], uv[ring]])
        m = len(ring)
        t0, t1 = v0 + np.arange(m), v0 + (np.arange(m) + 1) % m
        b0, b1 = t0 + m, t1 + m
        quads = [np.stack([t0, b0, b1], 1), np.stack([t0, b1, t1], 1)]
        faces = np.concatenate([faces, *quads, *(q[:, ::-1] for q in quads)])  # both sides
    return verts, faces, uv


def _add_texture(spec: mujoco.MjSpec, name: str, rgb: np.ndarray) -> None:
    t = spec.add_texture(
        name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=rgb.shape[1], height=rgb.shape[0], nchannel=3
    )
    t.data = np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()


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


def build_scene(
    world: World,
    season: Season,
    time_of_day: TimeOfDay,
    cfg: SceneConfig | None = None,
    vegetation: GroundVegetation | None = None,
) -> Scene:
    """Build and compile the MuJoCo scene of a World for one drive season and time of day.

    vegetation: the ground-vegetation layer whose top the render terrain shows when
    `sensors.lidar.ground_vegetation` is on (None: built from the world's land cover; pass the LiDAR's to
    build it once).

    The UGV (sim/ugv/ugv.xml) is placed at the map origin; the simulation puts it on the route start.
    Raises ValueError if the world is too small for the physics window or the route leaves the world.
    """
    from sim.world.appearance import object_colors, render_ground  # noqa: PLC0415 (heavy, built by issue 2)

    cfg = cfg or SceneConfig()
    sensors = world.scenario.sensors
    night = time_of_day is TimeOfDay.NIGHT
    spec = mujoco.MjSpec.from_file(str(C.UGV_XML))
    spec.modelname = f"scene_{world.scenario.name}"

    # ---- visual settings --------------------------------------------------------------------------------
    extent = 100.0  # MuJoCo scales znear/zfar/fog by the model extent: fix it to 100 m
    spec.stat.extent = extent
    spec.stat.center = [0.0, 0.0, 0.0]
    vis = spec.visual
    vis.map.znear = 0.05 / extent
    vis.map.zfar = 400.0 / extent
    vis.map.fogstart = cfg.fog_start_m / extent
    vis.map.fogend = cfg.fog_end_m / extent
    vis.headlight.active = (
        0  # the viewer's headlight is not a real light: the sun / headlights light the scene
    )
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
    sky_top, sky_horizon = (
        ([0.01, 0.01, 0.02], [0.02, 0.02, 0.03]) if night else ([0.35, 0.55, 0.85], [0.78, 0.84, 0.9])
    )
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

    # ---- lights -----------------------------------------------------------------------------------------
    el, az = np.deg2rad(cfg.sun_elevation_deg), np.deg2rad(cfg.sun_azimuth_deg)
    sun_dir = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    spec.worldbody.add_light(
        name=C.SUN_LIGHT,
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[0, 0, 100],
        dir=sun_dir,
        diffuse=[0.72, 0.7, 0.66],
        ambient=[0.38, 0.4, 0.43],
        specular=[0.05, 0.05, 0.05],
        castshadow=False,
        active=not night,
    )
    for light in spec.lights:
        if light.name in C.HEADLIGHTS:
            light.active = night
            light.attenuation = [1.0, 0.0, 8.0 / sensors.camera.headlight_range_m**2]

    # ---- sensor mounts from the scenario ----------------------------------------------------------------
    K, fovy = camera_intrinsics(sensors.camera)
    del K
    for cam in spec.cameras:
        modality = Modality.IR if cam.name in C.IR_CAMERAS else Modality.RGB
        side = cam.name.split("_", 1)[1]
        T = camera_pose_base(sensors.camera, C.CAMERA_SIDES.index(side), modality)
        cam.pos = T[:3, 3]
        cam.quat = _quat_from_matrix(T[:3, :3] @ R_MJCAM_CV)
        cam.fovy = fovy
    spec.site(C.LIDAR_SITE).pos = lidar_pose_base(sensors.lidar)[:3, 3]

    # ---- physics height field window (in both models) ----------------------------------------------------
    n, z0, zrange = _add_terrain_window(spec, world, cfg)
    pspec = mujoco.MjSpec.from_file(str(C.UGV_XML))
    pspec.modelname = f"physics_{world.scenario.name}"
    pspec.site(C.LIDAR_SITE).pos = lidar_pose_base(sensors.lidar)[:3, 3]
    _add_terrain_window(pspec, world, cfg)
    canvas = world.canvas

    # ---- render tiles over the route corridor -----------------------------------------------------------
    S = cfg.tile_size_m
    route = world.route_xy_map_m
    lo = np.maximum(route.min(0) - cfg.corridor_m, [canvas.x_min_m, canvas.y_min_m])
    hi = np.minimum(route.max(0) + cfg.corridor_m, [canvas.x_max_m, canvas.y_max_m])
    ix = np.arange(np.floor(lo[0] / S), np.ceil(hi[0] / S))
    iy = np.arange(np.floor(lo[1] / S), np.ceil(hi[1] / S))
    gx, gy = np.meshgrid(ix, iy)
    sw = np.stack([gx.ravel(), gy.ravel()], 1) * S  # south-west corners
    centers = sw + S / 2
    need = _route_distance(world, centers) <= cfg.corridor_m + S / np.sqrt(2)
    if not cfg.render_terrain:
        need[:] = False
    sw, centers = sw[need], centers[need]
    # with the LiDAR's ground-vegetation layer on, the cameras see its top, as the LiDAR does (ground_cover.py)
    canopy = None
    if len(sw) and sensors.lidar.ground_vegetation:
        canopy = vegetation if vegetation is not None else GroundVegetation.of_world(world)
    tpx = int(round(S / cfg.texture_m_per_px))
    mpx = TEXTURE_MARGIN_PX
    tex_px = tpx + 2 * mpx  # each tile's texture: the tile plus a margin (see _tile_mesh)
    blk_tiles = max(1, int(round(cfg.texture_block_m / S)))
    blocks: dict[tuple[int, int], list[int]] = {}
    for i, corner in enumerate(sw):
        key = (int(np.floor(corner[0] / S / blk_tiles)), int(np.floor(corner[1] / S / blk_tiles)))
        blocks.setdefault(key, []).append(i)
    tile_tex_rgb = np.zeros((len(sw), tex_px, tex_px, 3), np.uint8)
    tile_tex_ir = np.zeros((len(sw), tex_px, tex_px), np.uint8)
    for (bx, by), members in blocks.items():
        bw = blk_tiles * S
        mm = mpx * cfg.texture_m_per_px
        bcanvas = MapCanvas(
            bx * bw - mm,
            (by + 1) * bw + mm,
            cfg.texture_m_per_px,
            blk_tiles * tpx + 2 * mpx,
            blk_tiles * tpx + 2 * mpx,
        )
        rgb = render_ground(world, bcanvas, season, time_of_day, Modality.RGB)
        ir = render_ground(world, bcanvas, season, time_of_day, Modality.IR).mean(axis=2)
        for i in members:
            col0 = int(round((sw[i, 0] - bcanvas.x_min_m) / cfg.texture_m_per_px)) - mpx
            row0 = int(round((bcanvas.y_max_m - (sw[i, 1] + S)) / cfg.texture_m_per_px)) - mpx
            tile_tex_rgb[i] = rgb[row0 : row0 + tex_px, col0 : col0 + tex_px]
            tile_tex_ir[i] = np.rint(ir[row0 : row0 + tex_px, col0 : col0 + tex_px])
    K = int(cfg.texture_slots) if cfg.render_terrain else 0
    blank = np.full((tex_px, tex_px, 3), 128, np.uint8)
    for k in range(K):
        for mod in (Modality.RGB, Modality.IR):
            name = f"slot_{k}_{mod.value}"
            _add_texture(spec, name, blank)
            mat = spec.add_material(
                name=name,
                specular=0.0,
                shininess=0.0,
                reflectance=0.0,
                emission=1.0 if mod is Modality.IR else 0.0,
            )
            mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
    for i, corner in enumerate(sw):
        c3 = None
        for suffix, step in (("", cfg.tile_vertex_m), ("_far", cfg.tile_far_vertex_m)):
            verts, faces, uv = _tile_mesh(
                float(corner[0]), float(corner[1]), S, step, world, tex_margin=mpx / tex_px, canopy=canopy
            )
            name = f"{C.TILE_PREFIX}{i}{suffix}"
            mesh = spec.add_mesh(name=name)
            # vertices relative to the tile centre (float32 precision), the geom carries the offset
            if c3 is None:
                c3 = np.array([centers[i, 0], centers[i, 1], float(verts[:, 2].mean())])
            mesh.uservert = (verts - c3).ravel().astype(np.float32)
            mesh.userface = faces.ravel().astype(np.int32)
            mesh.usertexcoord = uv.ravel().astype(np.float32)
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            spec.worldbody.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=name,
                material="slot_0_rgb",
                pos=c3,
                contype=0,
                conaffinity=0,
                group=C.GROUP_HIDDEN,
                mass=0.0,
            )

    # ---- objects ----------------------------------------------------------------------------------------
    objs = world.objects
    crown_rgb, trunk_rgb = object_colors(world, season, time_of_day, Modality.RGB)
    crown_ir, trunk_ir = object_colors(world, season, time_of_day, Modality.IR)
    obj_names: list[str] = []
    obj_xy, obj_rad, rgba_rgb, rgba_ir = [], [], [], []
    spec.add_material(name="obj_rgb", specular=0.05, shininess=0.1, emission=0.0)
    spec.add_material(name="obj_ir", specular=0.0, shininess=0.0, emission=1.0)
    if len(objs):
        d_route = _route_distance(world, objs.xy_map_m)
        keep = np.flatnonzero(d_route <= cfg.corridor_m)
        # the route corridor must stay drivable: objects the chassis would hit lose their collision
        half_width = world.scenario.trails.trail_width_m / 2
        blocking = d_route - np.maximum(objs.crown_radius_m, objs.trunk_radius_m) < half_width + 0.5
        if np.any(blocking[keep]):
            log.warning(
                "%d objects stand in the route corridor; they are drawn but do not collide",
                int(np.sum(blocking[keep])),
            )
        for k in keep:
            kind = ObjectKind(int(objs.kind[k]))
            x, y = objs.xy_map_m[k]
            gz = float(objs.ground_z_m[k])
            collide = 0 if blocking[k] else 1
            in_reach = collide and d_route[k] <= cfg.physics_objects_m
            if objs.trunk_radius_m[k] > 0 and objs.trunk_height_m[k] > 0:
                th = float(objs.trunk_height_m[k])
                nm = f"{C.OBJECT_PREFIX}{k}_trunk"
                if in_reach:
                    pspec.worldbody.add_geom(
                        name=nm,
                        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                        size=[float(objs.trunk_radius_m[k]), th / 2, 0],
                        pos=[x, y, gz + th / 2],
                        contype=0,
                        conaffinity=1,
                        group=C.GROUP_PHYSICS_ONLY,
                    )
                spec.worldbody.add_geom(
                    name=nm,
                    type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                    size=[float(objs.trunk_radius_m[k]), th / 2, 0],
                    pos=[x, y, gz + th / 2],
                    contype=0,
                    conaffinity=collide,
                    group=C.GROUP_HIDDEN,
                    material="obj_rgb",
                    rgba=[*(trunk_rgb[k] / 255.0), 1.0],
                )
                obj_names.append(nm)
                obj_xy.append((x, y))
                obj_rad.append(float(objs.trunk_radius_m[k]))
                rgba_rgb.append([*(trunk_rgb[k] / 255.0), 1.0])
                rgba_ir.append([*(trunk_ir[k] / 255.0), 1.0])
            r, hh = float(objs.crown_radius_m[k]), float(objs.crown_half_height_m[k])
            if r > 0 and hh > 0:
                nm = f"{C.OBJECT_PREFIX}{k}_crown"
                solid = kind is not ObjectKind.TREE  # tree crowns are foliage overhead: no collision
                if in_reach and solid:
                    pspec.worldbody.add_geom(
                        name=nm,
                        type=mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                        size=[r, r, hh],
                        pos=[x, y, gz + float(objs.crown_center_height_m[k])],
                        contype=0,
                        conaffinity=1,
                        group=C.GROUP_PHYSICS_ONLY,
                    )
                spec.worldbody.add_geom(
                    name=nm,
                    type=mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                    size=[r, r, hh],
                    pos=[x, y, gz + float(objs.crown_center_height_m[k])],
                    contype=0,
                    conaffinity=collide if solid else 0,
                    group=C.GROUP_HIDDEN,
                    material="obj_rgb",
                    rgba=[*(crown_rgb[k] / 255.0), 1.0],
                )
                obj_names.append(nm)
                obj_xy.append((x, y))
                obj_rad.append(r)
                rgba_rgb.append([*(crown_rgb[k] / 255.0), 1.0])
                rgba_ir.append([*(crown_ir[k] / 255.0), 1.0])

    model = spec.compile()
    physics_model = pspec.compile()
    if physics_model.nq != model.nq or physics_model.nbody != model.nbody:
        raise RuntimeError("the physics and render models must share the UGV's bodies and joints")
    log.info(
        "scene %s: %d tiles, %d object geoms, %d textures, hfield window %dx%d",
        world.scenario.name,
        len(sw),
        len(obj_names),
        model.ntex,
        n,
        n,
    )

    def gid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    def mid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, name)

    tile_ids = np.array([gid(f"{C.TILE_PREFIX}{i}") for i in range(len(sw))], dtype=np.intp)
    tile_far_ids = np.array([gid(f"{C.TILE_PREFIX}{i}_far") for i in range(len(sw))], dtype=np.intp)

    def tid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, name)

    slot_names = [(f"slot_{k}_rgb", f"slot_{k}_ir") for k in range(K)]
    obj_ids = np.array([gid(nm) for nm in obj_names], dtype=np.intp)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, C.TERRAIN_BODY)
    scene = Scene(
        model=model,
        physics_model=physics_model,
        world=world,
        season=season,
        time_of_day=time_of_day,
        cfg=cfg,
        tile_geom_ids=tile_ids,
        tile_far_geom_ids=tile_far_ids,
        tile_xy_map_m=centers.astype(np.float64),
        tile_radius_m=S / np.sqrt(2),
        tile_tex_rgb=tile_tex_rgb,
        tile_tex_ir=tile_tex_ir,
        slot_tex_rgb=np.array([tid(a) for a, _ in slot_names], np.intp),
        slot_tex_ir=np.array([tid(b) for _, b in slot_names], np.intp),
        slot_mat_rgb=np.array([mid(a) for a, _ in slot_names], np.intp),
        slot_mat_ir=np.array([mid(b) for _, b in slot_names], np.intp),
        tile_slot=np.full(len(sw), -1, np.intp),
        slot_tile=np.full(K, -1, np.intp),
        slot_version=np.zeros(K, np.int64),
        obj_geom_ids=obj_ids,
        obj_xy_map_m=np.asarray(obj_xy, np.float64).reshape(-1, 2),
        obj_radius_m=np.asarray(obj_rad, np.float64),
        obj_rgba_rgb=np.asarray(rgba_rgb, np.float32).reshape(-1, 4),
        obj_rgba_ir=np.asarray(rgba_ir, np.float32).reshape(-1, 4),
        obj_mat_rgb=mid("obj_rgb"),
        obj_mat_ir=mid("obj_ir"),
        hfield_id=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, C.TERRAIN_HFIELD),
        hfield_mocap_id=int(model.body_mocapid[body]),
        hfield_n=n,
        hfield_z0_m=z0,
        hfield_zrange_m=zrange,
        hfield_center_xy_m=np.array([np.inf, np.inf]),
        sky_top_rgb=tuple(sky_top),
        sky_horizon_rgb=tuple(sky_horizon),
    )
    scene._tile_tree = cKDTree(scene.tile_xy_map_m) if len(tile_ids) else None
    scene._obj_tree = cKDTree(scene.obj_xy_map_m) if len(obj_ids) else None
    return scene
