"""The Scene's runtime: texture streaming, the moving physics height-field window and per-camera culling.

A `Scene` is what `sim.world.build.build_scene` makes: the compiled render and physics models plus the index
arrays the runtime needs. Built once, it changes only its own models while the vehicle drives:

- **Tile streaming** (`Scene.stream_tiles`): MuJoCo's GL context holds at most 1000 textures and materials,
  and a mesh per tile would hold every tile of the route in the model (paper_10km: 9,400 meshes, 1.4 GB, and
  4 GB while compiling), so the render model has a fixed pool of `texture_slots` slots, each a texture and
  material per modality and a near and a far mesh geom (sim.world.tile_mesh). The tiles near the vehicle are
  put into free slots: their textures copied from the CPU-side cache rendered at build time
  (`model.tex_data`), their meshes made from the world's heights (`model.mesh_vert`, `mesh_normal`,
  `geom_pos`), bumping `slot_version` so that each renderer re-uploads the changed slots (sim.sensors.camera).
- **Physics terrain window** (`Scene.recenter_terrain`): the physics height field is a window of
  `world.height_m` on a mocap body; it is moved with the vehicle by copying the aligned block of the world grid
  into `model.hfield_data` and moving the mocap body, so the contact surface under the wheels never changes
  (same grid nodes, same heights) while memory and GPU upload stay independent of the world's size. hfield
  rows run south -> north (the north-up grid is flipped); elevation is normalized to [0, 1] x size[2] above
  the geom's z (DESIGN.md).
- **Culling** (`Scene.prepare_render`; render cost must not grow with the route): every slot and object geom
  lives in `GROUP_HIDDEN`; before each camera render the geoms inside that camera's view cone and within
  `render_radius_m` move into `GROUP_VISIBLE` (a vectorized write to `model.geom_group`) and the RGB or IR
  materials are swapped in (`model.geom_matid`, `model.geom_rgba`). So the vertices drawn depend on the view,
  not the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from scipy.spatial import cKDTree

from sim.scenario import Season, TimeOfDay
from sim.ugv import constants as C
from sim.world.ground_cover import GroundVegetation
from sim.world.model import World
from sim.world.tile_mesh import tile_mesh, tile_origin, write_slot_mesh
from simimap.config import Config
from simimap.types import Modality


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

    @property
    def lod_vertex_m(self) -> tuple[float, float]:
        """Vertex spacing (m) of a tile's meshes by level of detail: (near, far)."""
        return (self.tile_vertex_m, self.tile_far_vertex_m)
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
    tile_sw_m: np.ndarray  # (T,2) tile south-west corners
    tile_xy_map_m: np.ndarray  # (T,2) tile centres
    tile_radius_m: float
    tile_tex_rgb: np.ndarray  # (T,P,P,3) uint8 ground texture of each tile (row 0 = north), CPU cache
    tile_tex_ir: np.ndarray  # (T,P,P) uint8 thermal grey
    slot_tex_rgb: np.ndarray  # (K,) texture ids of the RGB slots
    slot_tex_ir: np.ndarray  # (K,)
    slot_mat_rgb: np.ndarray  # (K,) material ids of the slots
    slot_mat_ir: np.ndarray  # (K,)
    slot_geom_ids: np.ndarray  # (K,2) mesh geoms of the slots: near, far level of detail (same texture)
    slot_mesh_ids: np.ndarray  # (K,2) their meshes
    tile_slot: np.ndarray  # (T,) slot holding each tile (its textures and meshes), -1 = not loaded
    slot_tile: np.ndarray  # (K,) tile in each slot, -1 = free
    slot_version: np.ndarray  # (K,) int64, bumped whenever a slot takes another tile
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
    canopy: GroundVegetation | None = None  # the ground-vegetation layer the tiles' surface is raised by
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

    def stream_tiles(self, xy_map_m: np.ndarray, force: bool = False) -> int:
        """Load every tile within `stream_radius_m` of xy (2,) into a slot (its textures and meshes); returns how
        many slots were (re)written. Does nothing while xy is within 4 m of the last call's point, unless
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
            self._write_tile_meshes(tile, slot)
            self.slot_version[slot] += 1
        return len(new)

    def _write_tile_meshes(self, tile: int, slot: int) -> None:
        """Put a tile's near and far meshes (from the world's heights, as the build made the template) into a
        slot and place the slot's geoms at the tile."""
        x0, y0 = self.tile_sw_m[tile]
        origin = None
        for lod, step in enumerate(self.cfg.lod_vertex_m):
            verts, faces, _ = tile_mesh(float(x0), float(y0), self.cfg.tile_size_m, step, self.world,
                                        canopy=self.canopy)
            if origin is None:
                origin = tile_origin(self.tile_xy_map_m[tile], verts)
            write_slot_mesh(self.model, int(self.slot_mesh_ids[slot, lod]), int(self.slot_geom_ids[slot, lod]),
                            verts, faces, origin)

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
        data: mujoco.MjData,
        cam_pos_map_m: np.ndarray,
        cam_forward_map: np.ndarray,
        hfov_rad: float,
        modality: Modality,
        rad_per_px: float = 0.0,
    ) -> int:
        """Show only the tiles/objects in one camera's view and swap in the modality's materials.

        data: the render model's state the image is drawn from (its kinematics computed): when tiles are streamed
        into slots here, its kinematics are recomputed, so that their geoms are drawn where they now are.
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
        if self.stream_tiles(p):
            mujoco.mj_kinematics(m, data)
            mujoco.mj_camlight(m, data)
        f = np.asarray(cam_forward_map, dtype=np.float64)[:2]
        fn = np.linalg.norm(f)
        # a camera looking (nearly) straight down sees all around: no yaw culling
        yaw_cull = fn > 0.2
        half = 0.5 * hfov_rad + np.deg2rad(8.0)
        radius = self.cfg.render_radius_m
        shown = []
        tiles_shown = np.zeros(0, np.intp)
        for tree, ids, xy, rad in (
            (self._tile_tree, None, self.tile_xy_map_m, None),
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
                far = (dist[keep] > self.cfg.lod_distance_m).astype(np.intp)
                shown.append(self.slot_geom_ids[self.tile_slot[tiles_shown], far])
            else:
                keep &= rr >= rad_per_px * np.maximum(dist, 1e-6)
                shown.append(ids[idx[keep]])
        vis = np.concatenate(shown) if shown else np.zeros(0, np.intp)
        m.geom_group[vis] = C.GROUP_VISIBLE
        self._visible = vis
        slots = self.tile_slot[tiles_shown]
        tile_geoms = self.slot_geom_ids[slots].T.ravel()  # near geoms, then far ones
        if modality is Modality.IR:
            m.geom_matid[tile_geoms] = np.tile(self.slot_mat_ir[slots], 2)
            m.geom_matid[self.obj_geom_ids] = self.obj_mat_ir
            m.geom_rgba[self.obj_geom_ids] = self.obj_rgba_ir
        else:
            m.geom_matid[tile_geoms] = np.tile(self.slot_mat_rgb[slots], 2)
            m.geom_matid[self.obj_geom_ids] = self.obj_mat_rgb
            m.geom_rgba[self.obj_geom_ids] = self.obj_rgba_rgb
        return len(vis)
