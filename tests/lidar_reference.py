"""The LiDAR's reference ray cast, the tests' oracle for the fast per-column object pass of sim.sensors.lidar.

Terrain as in `cast_scan`; objects by a simple per-ray 2D DDA (Amanatides & Woo 1987) through a uniform grid
of object *footprints* (each object registered in every cell its footprint touches, with a per-cell top
height), testing every object of every cell the ray crosses. Slower, but simple; the two must agree exactly.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from sim.sensors.lidar import OBJ_GRID_CELL_M, LidarSensor
from sim.sensors.lidar_kernels import ColumnPoses, Hits, column_frame, ellipsoid_hit, trunk_hit
from sim.sensors.lidar_terrain import column_terrain, no_bound
from sim.world.model import World


class FootprintGrid(NamedTuple):
    """CSR uniform grid over the objects' footprints: objects items[cell_start[c]:cell_start[c+1]] touch cell
    c = iy * nx + ix; cell_top[c] is the highest point of any of them (-inf if empty)."""

    cell_start: np.ndarray
    items: np.ndarray
    cell_top: np.ndarray
    x0: float
    y0: float
    cell: float
    nx: int
    ny: int


def footprint_grid(world: World, cell_m: float) -> FootprintGrid:
    """Cell (ix, iy) spans x in [x0 + ix*cell, ...), y in [y0 + iy*cell, ...) (y grows north; row-major by iy)."""
    o = world.objects
    k = len(o)
    if k == 0:
        return FootprintGrid(np.zeros(2, np.int64), np.zeros(0, np.int64), np.full(1, -np.inf), 0.0, 0.0,
                             float(cell_m), 1, 1)
    foot = np.maximum(o.crown_radius_m, o.trunk_radius_m).astype(np.float64)
    top = o.ground_z_m + np.maximum(o.trunk_height_m, o.crown_center_height_m + o.crown_half_height_m)
    x0 = float(np.min(o.xy_map_m[:, 0] - foot)) - 1e-3
    y0 = float(np.min(o.xy_map_m[:, 1] - foot)) - 1e-3
    x1 = float(np.max(o.xy_map_m[:, 0] + foot)) + 1e-3
    y1 = float(np.max(o.xy_map_m[:, 1] + foot)) + 1e-3
    nx = max(1, int(np.ceil((x1 - x0) / cell_m)))
    ny = max(1, int(np.ceil((y1 - y0) / cell_m)))
    ix0 = np.floor((o.xy_map_m[:, 0] - foot - x0) / cell_m).astype(np.int64).clip(0, nx - 1)
    ix1 = np.floor((o.xy_map_m[:, 0] + foot - x0) / cell_m).astype(np.int64).clip(0, nx - 1)
    iy0 = np.floor((o.xy_map_m[:, 1] - foot - y0) / cell_m).astype(np.int64).clip(0, ny - 1)
    iy1 = np.floor((o.xy_map_m[:, 1] + foot - y0) / cell_m).astype(np.int64).clip(0, ny - 1)
    cells, items = [], []
    for i in range(k):
        gx, gy = np.meshgrid(np.arange(ix0[i], ix1[i] + 1), np.arange(iy0[i], iy1[i] + 1))
        c = (gy * nx + gx).ravel()
        cells.append(c)
        items.append(np.full(c.shape, i, dtype=np.int64))
    cells_a = np.concatenate(cells)
    items_a = np.concatenate(items)
    order = np.argsort(cells_a, kind="stable")
    cells_a, items_a = cells_a[order], items_a[order]
    counts = np.bincount(cells_a, minlength=nx * ny)
    cell_start = np.zeros(nx * ny + 1, dtype=np.int64)
    np.cumsum(counts, out=cell_start[1:])
    cell_top = np.full(nx * ny, -np.inf)
    np.maximum.at(cell_top, cells_a, top[items_a])
    return FootprintGrid(cell_start, items_a, cell_top, x0, y0, float(cell_m), nx, ny)


@numba.njit(cache=True)
def hit_objects(ray, best, seed, grid, objs):
    """Nearest object hit closer than best = (s, kind, object): a 2D DDA through the footprint grid."""
    ox, oy, oz, dx, dy, dz = ray
    s_best = best[0]
    g_x0, g_y0, g_cell, g_nx, g_ny = grid.x0, grid.y0, grid.cell, grid.nx, grid.ny
    g_x1 = g_x0 + g_nx * g_cell
    g_y1 = g_y0 + g_ny * g_cell
    # Clip the ray's xy to the grid box: [t0, t1].
    t0 = 0.0
    t1 = s_best
    if abs(dx) < 1e-12:
        if ox < g_x0 or ox >= g_x1:
            return best
    else:
        ta = (g_x0 - ox) / dx
        tb = (g_x1 - ox) / dx
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    if abs(dy) < 1e-12:
        if oy < g_y0 or oy >= g_y1:
            return best
    else:
        ta = (g_y0 - oy) / dy
        tb = (g_y1 - oy) / dy
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    if t0 >= t1:
        return best
    px = ox + t0 * dx
    py = oy + t0 * dy
    ix = min(max(int((px - g_x0) / g_cell), 0), g_nx - 1)
    iy = min(max(int((py - g_y0) / g_cell), 0), g_ny - 1)
    step_x = 1 if dx > 0 else -1
    step_y = 1 if dy > 0 else -1
    if abs(dx) > 1e-12:
        nx_b = g_x0 + (ix + (1 if dx > 0 else 0)) * g_cell
        t_max_x = (nx_b - ox) / dx
        t_dx = g_cell / abs(dx)
    else:
        t_max_x = np.inf
        t_dx = np.inf
    if abs(dy) > 1e-12:
        ny_b = g_y0 + (iy + (1 if dy > 0 else 0)) * g_cell
        t_max_y = (ny_b - oy) / dy
        t_dy = g_cell / abs(dy)
    else:
        t_max_y = np.inf
        t_dy = np.inf
    t_in = t0
    while t_in < best[0] and t_in < t1:
        t_out = min(t_max_x, t_max_y, t1)
        cell = iy * g_nx + ix
        z_low = oz + min(t_in * dz, min(t_out, best[0]) * dz)
        if z_low <= grid.cell_top[cell]:
            for q in range(grid.cell_start[cell], grid.cell_start[cell + 1]):
                k = grid.items[q]
                if objs.trunk_r[k] > 0.0:
                    best = trunk_hit(ray, k, best, objs)
                if objs.crown_r[k] > 0.0 and objs.crown_hh[k] > 0.0:
                    best = ellipsoid_hit(ray, k, best, seed, objs, objs.x[k], objs.y[k],
                                         objs.ground_z[k] + objs.crown_cz[k])
        # next cell
        if t_max_x < t_max_y:
            ix += step_x
            t_in = t_max_x
            t_max_x += t_dx
        else:
            iy += step_y
            t_in = t_max_y
            t_max_y += t_dy
        if ix < 0 or ix >= g_nx or iy < 0 or iy >= g_ny:
            break
    return best


@numba.njit(cache=True, parallel=True)
def cast_scan_reference(poses, fan, scan_seed, s_max, terrain, bound, grid, objs, out):
    """As sim.sensors.lidar_kernels.cast_scan, objects by hit_objects (grid: FootprintGrid); `reference_cast`
    walks every column's terrain to the end (bound: no_bound())."""
    n_cols = poses.origins.shape[0]
    cos_el, sin_el = fan.cos_el, fan.sin_el
    n_beams = cos_el.shape[0]
    have_objects = grid.items.shape[0] > 0
    tan_el = sin_el / cos_el
    out_range, out_kind, out_obj = out  # plain arrays inside the prange loop (a parfor does not write through a tuple)
    for j in numba.prange(n_cols):
        col = column_frame(poses, fan, j)
        s_terr = column_terrain(col, cos_el, tan_el, s_max, terrain, bound)
        for b in range(n_beams):
            ray = (col.ox, col.oy, col.oz, cos_el[b] * col.ux + sin_el[b] * col.vx,
                   cos_el[b] * col.uy + sin_el[b] * col.vy, cos_el[b] * col.uz + sin_el[b] * col.vz)
            i = j * n_beams + b
            s = s_terr[b]
            kind = 1 if s <= s_max else 0
            obj = -1
            if have_objects:
                s, kind, obj = hit_objects(ray, (min(s, s_max), kind, obj),
                                           scan_seed + np.uint64(i) * np.uint64(0xD1B54A32D192ED03), grid, objs)
            out_range[i] = s if kind != 0 else np.inf
            out_kind[i] = kind
            out_obj[i] = obj


def reference_cast(
    sensor: LidarSensor, T_map_lidar_cols: np.ndarray, foliage_seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`sensor.cast` by the reference: (range_m (C,B), kind (C,B), object (C,B)) for T_map_lidar_cols (C,4,4)."""
    C, B = sensor.cfg.azimuth_steps, sensor.cfg.beams
    T = np.asarray(T_map_lidar_cols, dtype=np.float64)
    poses = ColumnPoses(np.ascontiguousarray(T[:, :3, 3]), np.ascontiguousarray(T[:, :3, :3]))
    out = Hits(np.empty(C * B), np.empty(C * B, dtype=np.int8), np.empty(C * B, dtype=np.int32))
    grid = footprint_grid(sensor.world, OBJ_GRID_CELL_M)
    cast_scan_reference(poses, sensor._fan, np.uint64(foliage_seed), float(sensor.cfg.max_range_m),
                        sensor._terrain, no_bound(), grid, sensor._objects, out)
    return out.range_m.reshape(C, B), out.kind.reshape(C, B), out.obj.reshape(C, B)
