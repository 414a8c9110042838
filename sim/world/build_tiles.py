"""The scene builder's render terrain: textured mesh tiles over the route corridor (part of sim.world.build).

Square mesh tiles (`tile_size_m`, vertices every `tile_vertex_m`, a coarse copy every `tile_far_vertex_m`;
heights from `World.height_at`, plus the ground-vegetation layer's height where `sensors.lidar.ground_vegetation`
is on, so the cameras see the grass top the LiDAR returns from: sim.world.ground_cover) over a corridor around
the route; contype = conaffinity = 0. Their ground textures (`sim.world.appearance.render_ground` at the drive
season and time of day, RGB and thermal IR) are rendered once here into a CPU-side cache; the model holds a fixed
pool of slots (a texture per modality, a near and a far mesh: sim.world.tile_mesh) that the Scene streams the
tiles near the vehicle into (sim.world.scene). Outside the corridor nothing is drawn; fog hides the edge of the
drawn disc.
"""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial import cKDTree

from sim.realism.shadows import ShadowBake, bake_shadows
from sim.scenario import Season, TimeOfDay
from sim.ugv import constants as C
from sim.world.ground_cover import GroundVegetation
from sim.world.model import World
from sim.world.scene import SceneConfig
from sim.world.tile_mesh import tile_mesh, tile_origin
from simimap.geo import MapCanvas
from simimap.types import Modality

TEXTURE_MARGIN_PX = 6  # texels around each tile's texture (covers GL filtering up to mip level ~3)


def route_distance(world: World, xy: np.ndarray) -> np.ndarray:
    """(N,) distance of (N,2) points to the route polyline (to its ~1 m vertices, +0.5 m at most)."""
    return cKDTree(world.route_xy_map_m).query(xy, k=1)[0]


def texture_px(cfg: SceneConfig) -> tuple[int, int]:
    """(texels across a tile, texels across its texture including the margin on both sides)."""
    tpx = int(round(cfg.tile_size_m / cfg.texture_m_per_px))
    return tpx, tpx + 2 * TEXTURE_MARGIN_PX


def tile_corners(world: World, cfg: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """(south-west corners (T,2), centres (T,2)) of the render tiles within `corridor_m` of the route, map m;
    T = 0 when `cfg.render_terrain` is off."""
    S = cfg.tile_size_m
    canvas = world.canvas
    route = world.route_xy_map_m
    lo = np.maximum(route.min(0) - cfg.corridor_m, [canvas.x_min_m, canvas.y_min_m])
    hi = np.minimum(route.max(0) + cfg.corridor_m, [canvas.x_max_m, canvas.y_max_m])
    ix = np.arange(np.floor(lo[0] / S), np.ceil(hi[0] / S))
    iy = np.arange(np.floor(lo[1] / S), np.ceil(hi[1] / S))
    gx, gy = np.meshgrid(ix, iy)
    sw = np.stack([gx.ravel(), gy.ravel()], 1) * S  # south-west corners
    centers = sw + S / 2
    need = route_distance(world, centers) <= cfg.corridor_m + S / np.sqrt(2)
    if not cfg.render_terrain:
        need[:] = False
    return sw[need], centers[need]


def tile_textures(
    world: World, sw: np.ndarray, cfg: SceneConfig, season: Season, time_of_day: TimeOfDay,
    shadows: ShadowBake | None = None, canopy: GroundVegetation | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Ground textures of the tiles with south-west corners sw (T,2): (rgb (T,P,P,3), ir (T,P,P)) uint8, row 0
    north, each the tile plus TEXTURE_MARGIN_PX texels on every side. render_ground is called on blocks of
    `texture_block_m` (one call per block, then cut into tiles), not per tile. shadows: the drive's sun and
    shadows baked into the RGB textures (sim.realism.shadows) on the surface the tiles show (canopy: the
    ground-vegetation layer they are raised by, as their meshes); None: the albedo as rendered."""
    from sim.world.appearance import render_ground  # noqa: PLC0415 (heavy, built by issue 2)

    S = cfg.tile_size_m
    tpx, tex_px = texture_px(cfg)
    mpx = TEXTURE_MARGIN_PX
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
        if shadows is not None:
            rgb = bake_shadows(world, bcanvas, rgb, shadows, canopy)
        ir = render_ground(world, bcanvas, season, time_of_day, Modality.IR).mean(axis=2)
        for i in members:
            col0 = int(round((sw[i, 0] - bcanvas.x_min_m) / cfg.texture_m_per_px)) - mpx
            row0 = int(round((bcanvas.y_max_m - (sw[i, 1] + S)) / cfg.texture_m_per_px)) - mpx
            tile_tex_rgb[i] = rgb[row0 : row0 + tex_px, col0 : col0 + tex_px]
            tile_tex_ir[i] = np.rint(ir[row0 : row0 + tex_px, col0 : col0 + tex_px])
    return tile_tex_rgb, tile_tex_ir


def slot_names(n_slots: int) -> list[tuple[str, str]]:
    """(RGB, IR) texture = material name of each streamed texture slot."""
    return [(f"slot_{k}_rgb", f"slot_{k}_ir") for k in range(n_slots)]


def slot_mesh_names(k: int) -> tuple[str, str]:
    """(near, far) mesh = geom name of mesh slot k."""
    return (f"{C.TILE_PREFIX}{k}", f"{C.TILE_PREFIX}{k}_far")


def add_texture_slots(spec: mujoco.MjSpec, n_slots: int, tex_px: int) -> None:
    """The fixed pool of streamed slot textures and their materials, per modality (IR materials are emissive,
    so the IR image is independent of lighting); blank until the Scene streams tile textures in."""
    blank = np.full((tex_px, tex_px, 3), 128, np.uint8)
    for k in range(n_slots):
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


def add_tile_slots(
    spec: mujoco.MjSpec,
    world: World,
    sw: np.ndarray,
    centers: np.ndarray,
    cfg: SceneConfig,
    canopy: GroundVegetation | None,
    n_slots: int,
) -> None:
    """The pool of mesh slots the Scene streams tiles into (sim.world.tile_mesh): per slot, two hidden mesh geoms,
    near and far level of detail (`tile_<k>`, `tile_<k>_far`), compiled from the first tile as the template (its
    grid, faces and texture coordinates are every tile's), vertices relative to the tile's reference point (its
    centre at its mean height) for float32 precision, the geom carrying the offset. No slots without tiles."""
    if len(sw) == 0:
        return
    S = cfg.tile_size_m
    _, tex_px = texture_px(cfg)
    template = [tile_mesh(float(sw[0, 0]), float(sw[0, 1]), S, step, world, tex_margin=TEXTURE_MARGIN_PX / tex_px,
                          canopy=canopy) for step in cfg.lod_vertex_m]  # (near, far)
    origin = tile_origin(centers[0], template[0][0])
    for k in range(n_slots):
        for name, (verts, faces, uv) in zip(slot_mesh_names(k), template, strict=True):
            mesh = spec.add_mesh(name=name)
            mesh.uservert = (verts - origin).ravel().astype(np.float32)
            mesh.userface = faces.ravel().astype(np.int32)
            mesh.usertexcoord = uv.ravel().astype(np.float32)
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            spec.worldbody.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=name,
                material=f"slot_{k}_rgb",
                pos=origin,
                contype=0,
                conaffinity=0,
                group=C.GROUP_HIDDEN,
                mass=0.0,
            )


def _add_texture(spec: mujoco.MjSpec, name: str, rgb: np.ndarray) -> None:
    t = spec.add_texture(
        name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=rgb.shape[1], height=rgb.shape[0], nchannel=3
    )
    t.data = np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()
