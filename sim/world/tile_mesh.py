"""One render terrain tile's mesh, and writing it into a compiled mesh slot (sim.world.scene streams tiles).

The render model holds a fixed pool of mesh slots (two meshes each: near and far level of detail), compiled from
one template tile; every tile of a level shares the template's grid, faces and texture coordinates, so putting a
tile into a slot rewrites only its vertices and normals (and the slot geoms' positions). MuJoCo stores a mesh's
vertices in the mesh's own inertial frame (`mesh_pos`, `mesh_quat`, folded into the geom's pose at compile), and
its vertex normals as the area-weighted mean of the faces' normals; `write_slot_mesh` writes a tile the same
way, so the drawn surface is the tile's (checked against a compiled tile in tests/test_scene.py). Where the faces'
normals cancel (the two-sided skirt, hidden under the neighbouring tiles) MuJoCo's normal is its
rounding, +z or sideways; here it is +z.
"""

from __future__ import annotations

import mujoco
import numpy as np

from sim.world.ground_cover import GroundVegetation
from sim.world.model import World


def tile_mesh(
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


def tile_origin(center_xy_m: np.ndarray, near_verts: np.ndarray) -> np.ndarray:
    """(3,) a tile's reference point: its centre (2,) map m at the mean height of its near mesh's vertices."""
    return np.array([center_xy_m[0], center_xy_m[1], float(near_verts[:, 2].mean())])


def vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,3) unit vertex normals as MuJoCo's compiler makes them: the sum of the incident faces' cross products
    (area-weighted normals), normalized; +z where they cancel."""
    v = np.asarray(verts, np.float64)
    cross = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    acc = np.zeros_like(v)
    for k in range(3):
        for d in range(3):
            acc[:, d] += np.bincount(faces[:, k], weights=cross[:, d], minlength=len(v))
    norm = np.linalg.norm(acc, axis=1)
    out = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    ok = norm > 1e-12
    out[ok] = acc[ok] / norm[ok, None]
    return out


def write_slot_mesh(model: mujoco.MjModel, mesh_id: int, geom_id: int, verts: np.ndarray, faces: np.ndarray,
                    origin_m: np.ndarray) -> None:
    """Put a tile's mesh (verts (V,3) map m, faces (F,3): the slot template's topology) into a compiled slot mesh
    and place its geom at origin_m (3,) (the tile's reference point, as the template's geom was placed)."""
    nv = int(model.mesh_vertnum[mesh_id])
    if len(verts) != nv or len(faces) != int(model.mesh_facenum[mesh_id]) or int(model.mesh_normalnum[mesh_id]) != nv:
        raise ValueError(f"tile mesh has {len(verts)} vertices / {len(faces)} faces, its slot {nv} / "
                         f"{int(model.mesh_facenum[mesh_id])} (normals {int(model.mesh_normalnum[mesh_id])}): every "
                         "tile of a level must share the template's grid")
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, model.mesh_quat[mesh_id])
    R = R.reshape(3, 3)
    pos = model.mesh_pos[mesh_id]
    rel = verts - origin_m
    va, na = int(model.mesh_vertadr[mesh_id]), int(model.mesh_normaladr[mesh_id])
    model.mesh_vert[va : va + nv] = (rel - pos) @ R  # row form of R^T (v - pos)
    model.mesh_normal[na : na + nv] = vertex_normals(rel, faces) @ R
    model.geom_pos[geom_id] = origin_m + pos
