"""The LiDAR's numba kernels (see sim.sensors.lidar for the geometry, the foliage model and the speed notes).

The kernels take their inputs as a few grouped bundles (numba passes tuples of arrays and scalars by value, and
inlines the small ones, so the grouping costs nothing):

- `TerrainGrid`, `TerrainBound`: the world's north-up height grid, where it lies on the map, and the bound that
  ends a column's terrain walk early (both in sim.sensors.lidar_terrain, with the terrain walk);
- `ObjectArrays`: the objects' shapes, one array per attribute (K,), plus each one's foliage extinction;
- `CenterGrid`: a CSR uniform grid of object centres and the size bounds the per-column object pass needs;
- `Sway`: the wind's sway of each crown (sim.realism.wind), evaluated at each column's firing time;
- `RayFan`: the beams' elevations and the columns' azimuths (cos, sin);
- `ColumnPoses`: the LiDAR pose of each column in the map frame;
- `Column`: one column's origin o and plane (u, v), made per column inside `cast_scan`;
- `Hits`: the per-ray output (range, kind, object), ray i = column * B + beam.

What happens to the returns after the cast (ground vegetation, blind zone, noise) is in sim.sensors.lidar_returns.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from sim.sensors.lidar_terrain import column_terrain

# Hit kinds reported by `LidarSensor.cast` (for tests and debugging).
HIT_NONE, HIT_TERRAIN, HIT_TRUNK, HIT_FOLIAGE, HIT_ROCK = 0, 1, 2, 3, 4


class ObjectArrays(NamedTuple):
    """Objects (sim.world.model.Objects) as contiguous arrays (K,): kind int64 (ObjectKind), centre x/y, ground
    height, trunk radius/height, crown centre height above ground, crown radius / half height (m) float64, and
    the Beer-Lambert extinction of the crown (1/m; 0 = solid)."""

    kind: np.ndarray
    x: np.ndarray
    y: np.ndarray
    ground_z: np.ndarray
    trunk_r: np.ndarray
    trunk_h: np.ndarray
    crown_cz: np.ndarray
    crown_r: np.ndarray
    crown_hh: np.ndarray
    extinction: np.ndarray


class CenterGrid(NamedTuple):
    """CSR uniform grid of object centres: objects items[cell_start[c]:cell_start[c+1]] have their centre in
    cell c = iy * nx + ix (x0, y0 its south-west corner, cell its side, m); rh_max / rv_max bound the horizontal
    / vertical semi-axes of every crown, rock and trunk-bounding ellipsoid, [zc_lo, zc_hi] their centre
    heights."""

    cell_start: np.ndarray
    items: np.ndarray
    x0: float
    y0: float
    cell: float
    nx: int
    ny: int
    rh_max: float
    rv_max: float
    zc_lo: float
    zc_hi: float


class Sway(NamedTuple):
    """Crown k's centre is displaced by (ax[k], ay[k]) sin(omega[k] t + phase[k]) (m) at column time t (s); the
    same arithmetic as sim.realism.wind.CrownSway.offsets_m. Empty arrays (K = 0): nothing sways (the rigid
    scene; the pass then does no extra work). Trunks never move."""

    ax: np.ndarray
    ay: np.ndarray
    omega: np.ndarray
    phase: np.ndarray


class RayFan(NamedTuple):
    """cos / sin of the beam elevations (B,), lowest first, and of the column azimuths (C,)."""

    cos_el: np.ndarray
    sin_el: np.ndarray
    cos_az: np.ndarray
    sin_az: np.ndarray


class ColumnPoses(NamedTuple):
    """The LiDAR pose of each column in the map frame: origins (C,3), rotations (C,3,3)."""

    origins: np.ndarray
    rots: np.ndarray


class Column(NamedTuple):
    """One column: origin o, direction u at zero elevation, and v = the LiDAR's z axis (map frame)."""

    ox: float
    oy: float
    oz: float
    ux: float
    uy: float
    uz: float
    vx: float
    vy: float
    vz: float


class Hits(NamedTuple):
    """Per-ray output (C*B,): range (inf = miss) float64, kind int8 (HIT_*), object index int32 (-1 = none)."""

    range_m: np.ndarray
    kind: np.ndarray
    obj: np.ndarray


@numba.njit(cache=True, inline="always")
def column_frame(poses, fan, j):
    """Column j's origin and plane (Column) from its pose and azimuth."""
    origins, rots = poses
    return Column(
        origins[j, 0], origins[j, 1], origins[j, 2],
        rots[j, 0, 0] * fan.cos_az[j] + rots[j, 0, 1] * fan.sin_az[j],
        rots[j, 1, 0] * fan.cos_az[j] + rots[j, 1, 1] * fan.sin_az[j],
        rots[j, 2, 0] * fan.cos_az[j] + rots[j, 2, 1] * fan.sin_az[j],
        rots[j, 0, 2], rots[j, 1, 2], rots[j, 2, 2],
    )


@numba.njit(cache=True, inline="always")
def uniform_hash(seed, k):
    """A uniform in (0, 1) from (ray seed, object index) by splitmix64: reproducible, independent draws."""
    x = seed + np.uint64(k + 1) * np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    x = x ^ (x >> np.uint64(31))
    return (float(x >> np.uint64(11)) + 0.5) * (1.0 / 9007199254740992.0)


@numba.njit(cache=True, inline="always")
def trunk_hit(ray, k, best, objs):
    """Ray (ox, oy, oz, dx, dy, dz) vs object k's trunk (vertical cylinder from the ground to trunk height);
    returns the nearer of that hit and best = (s, kind, object)."""
    ox, oy, oz, dx, dy, dz = ray
    s_best = best[0]
    ex = ox - objs.x[k]
    ey = oy - objs.y[k]
    r = objs.trunk_r[k]
    a = dx * dx + dy * dy
    if a > 1e-12:
        b = ex * dx + ey * dy
        c = ex * ex + ey * ey - r * r
        disc = b * b - a * c
        if disc >= 0.0:
            s0 = (-b - math.sqrt(disc)) / a
            if 0.0 <= s0 < s_best:
                zh = oz + s0 * dz
                if objs.ground_z[k] <= zh <= objs.ground_z[k] + objs.trunk_h[k]:
                    return s0, 2, k
    return best


@numba.njit(cache=True, inline="always")
def ellipsoid_hit(ray, k, best, seed, objs, cx, cy, cz):
    """Ray vs object k's ellipsoid, centred at (cx, cy, cz) now: solid (rocks, or foliage with k_ext = 0) or
    Beer-Lambert foliage; returns the nearer of that hit and best = (s, kind, object)."""
    ox, oy, oz, dx, dy, dz = ray
    s_best = best[0]
    rh = objs.crown_r[k]
    rv = objs.crown_hh[k]
    qx = (ox - cx) / rh
    qy = (oy - cy) / rh
    qz = (oz - cz) / rv
    ux = dx / rh
    uy = dy / rh
    uz = dz / rv
    a = ux * ux + uy * uy + uz * uz
    b = qx * ux + qy * uy + qz * uz
    c = qx * qx + qy * qy + qz * qz - 1.0
    disc = b * b - a * c
    if disc >= 0.0:
        sq = math.sqrt(disc)
        s0 = (-b - sq) / a
        s1 = (-b + sq) / a
        if s1 > 0.0 and s0 < s_best:
            entry = max(s0, 0.0)
            ext = objs.extinction[k]
            if ext <= 0.0:  # solid: a rock, or foliage made opaque
                return entry, (4 if objs.kind[k] == 2 else 3), k
            depth = -math.log(uniform_hash(seed, k)) / ext  # foliage: Beer-Lambert depth
            s_hit = entry + depth
            if s_hit < s1 and s_hit < s_best:
                return s_hit, 3, k
    return best


@numba.njit(cache=True, inline="always")
def ellipsoid_beams(col, cx, cy, cz, rh, rv, tan_el):
    """Beams of a column whose lines meet an axis-aligned ellipsoid, as two index ranges [b0,b1), [b2,b3).

    In the column's plane, direction w = (1, tau) (tau = tan(el)) along u + tau v meets the ellipsoid
    (p-c)^T D (p-c) = 1 iff the ray quadratic t^2 w'Mw + 2t g'w + f = 0 has real roots, i.e.
    Q(tau) = w'(g g' - f M)w >= 0 -- a quadratic inequality in tau solved once for all beams. (Whether the
    hit is in front of the sensor is left to the exact per-beam test.) The ranges are widened slightly so
    that round-off never drops a beam at an edge.
    """
    ox, oy, oz, ux, uy, uz, vx, vy, vz = col
    n = tan_el.shape[0]
    ih = 1.0 / (rh * rh)
    iv = 1.0 / (rv * rv)
    qx = ox - cx
    qy = oy - cy
    qz = oz - cz
    m00 = (ux * ux + uy * uy) * ih + uz * uz * iv
    m01 = (ux * vx + uy * vy) * ih + uz * vz * iv
    m11 = (vx * vx + vy * vy) * ih + vz * vz * iv
    g0 = (ux * qx + uy * qy) * ih + uz * qz * iv
    g1 = (vx * qx + vy * qy) * ih + vz * qz * iv
    f = (qx * qx + qy * qy) * ih + qz * qz * iv - 1.0
    if f <= 0.0:  # the origin is inside: every beam
        return 0, n, n, n
    p00 = g0 * g0 - f * m00
    p01 = g0 * g1 - f * m01
    p11 = g1 * g1 - f * m11
    disc = p01 * p01 - p00 * p11
    eps = 1e-6
    if p11 < 0.0:
        if disc < 0.0:
            return 0, 0, 0, 0
        sq = math.sqrt(disc)
        r1 = (-p01 + sq) / p11
        r2 = (-p01 - sq) / p11
        lo = min(r1, r2) - eps
        hi = max(r1, r2) + eps
        return np.searchsorted(tan_el, lo), np.searchsorted(tan_el, hi, side="right"), n, n
    if disc <= 0.0 or p11 < 1e-300:
        return 0, n, n, n  # Q >= 0 (almost) everywhere: let the exact tests decide
    sq = math.sqrt(disc)
    r1 = (-p01 - sq) / p11
    r2 = (-p01 + sq) / p11
    return (0, np.searchsorted(tan_el, r1 + eps, side="right"), np.searchsorted(tan_el, r2 - eps), n)


@numba.njit(cache=True)
def objects_column(col, beams, s_max, best, ray0, scan_seed, grid, objs, sway, t_s):
    """Objects seen by one column, updating the per-beam nearest hits best = (s, kind, object) arrays (B,).

    beams = (cos_el, sin_el, tan_el) (B,); ray0: the ray index of the column's first beam (foliage seeds);
    sway, t_s: the crowns' sway (Sway) and the column's firing time (s).
    Candidates: objects whose centre lies in the band of the object grid (registered by centre cell) that the
    column's plane can reach: along its horizontal direction up to the farthest terrain hit, and across it
    as far as an object of the largest size at any height can still cut the (possibly tilted) plane. For each
    candidate, `ellipsoid_beams` gives the beams whose lines meet its crown/rock ellipsoid or the bounding
    ellipsoid of its trunk, and only those get the exact ray tests.
    """
    ox, oy, oz, ux, uy, uz, vx, vy, vz = col
    cos_el, sin_el, tan_el = beams
    best_s, best_kind, best_obj = best
    n_beams = tan_el.shape[0]
    have_sway = sway.ax.shape[0] > 0
    # plane normal n = u x v
    nx = uy * vz - uz * vy
    ny = uz * vx - ux * vz
    nz = ux * vy - uy * vx
    nxy = math.sqrt(nx * nx + ny * ny)
    uxy = math.sqrt(ux * ux + uy * uy)
    vxy = math.sqrt(vx * vx + vy * vy)
    if nxy < 0.2 or uxy < 0.2:
        return  # LiDAR lying on its side (rolled-over vehicle): objects are not modelled
    wx = ux / uxy  # horizontal direction of the column
    wy = uy / uxy
    lam_end = 0.0
    for b in range(n_beams):
        sb = min(best_s[b], s_max)
        lam_end = max(lam_end, sb * (cos_el[b] * uxy + abs(sin_el[b]) * vxy))
    dzc = max(abs(grid.zc_hi - oz), abs(grid.zc_lo - oz))
    half_w = (grid.rh_max * nxy + (grid.rv_max + dzc) * abs(nz)) / nxy
    lam0 = -grid.rh_max - half_w
    lam1 = lam_end + grid.rh_max + half_w
    x_a = ox + lam0 * wx
    x_b = ox + lam1 * wx
    y_a = oy + lam0 * wy
    y_b = oy + lam1 * wy
    g_x0, g_y0, g_cell, g_nx, g_ny = grid.x0, grid.y0, grid.cell, grid.nx, grid.ny
    major_x = abs(wx) >= abs(wy)
    if major_x:
        i_lo = int(math.floor((min(x_a, x_b) - g_x0) / g_cell))
        i_hi = int(math.floor((max(x_a, x_b) - g_x0) / g_cell))
        i_lo = max(i_lo, 0)
        i_hi = min(i_hi, g_nx - 1)
        widen = half_w / abs(wx)
    else:
        i_lo = int(math.floor((min(y_a, y_b) - g_y0) / g_cell))
        i_hi = int(math.floor((max(y_a, y_b) - g_y0) / g_cell))
        i_lo = max(i_lo, 0)
        i_hi = min(i_hi, g_ny - 1)
        widen = half_w / abs(wy)
    for i in range(i_lo, i_hi + 1):
        # the band's extent across the major axis within this slab of cells
        if major_x:
            s0 = max(g_x0 + i * g_cell, min(x_a, x_b))
            s1 = min(g_x0 + (i + 1) * g_cell, max(x_a, x_b))
            c0 = oy + (s0 - ox) * wy / wx
            c1 = oy + (s1 - ox) * wy / wx
            j_lo = max(int(math.floor((min(c0, c1) - widen - g_y0) / g_cell)), 0)
            j_hi = min(int(math.floor((max(c0, c1) + widen - g_y0) / g_cell)), g_ny - 1)
        else:
            s0 = max(g_y0 + i * g_cell, min(y_a, y_b))
            s1 = min(g_y0 + (i + 1) * g_cell, max(y_a, y_b))
            c0 = ox + (s0 - oy) * wx / wy
            c1 = ox + (s1 - oy) * wx / wy
            j_lo = max(int(math.floor((min(c0, c1) - widen - g_x0) / g_cell)), 0)
            j_hi = min(int(math.floor((max(c0, c1) + widen - g_x0) / g_cell)), g_nx - 1)
        for j in range(j_lo, j_hi + 1):
            cell = (j * g_nx + i) if major_x else (i * g_nx + j)
            for q in range(grid.cell_start[cell], grid.cell_start[cell + 1]):
                k = grid.items[q]
                for part in range(2):
                    cx = objs.x[k]
                    cy = objs.y[k]
                    if part == 0:  # crown / bush / rock ellipsoid, where the wind has it now
                        rh = objs.crown_r[k]
                        rv = objs.crown_hh[k]
                        cz = objs.ground_z[k] + objs.crown_cz[k]
                        if have_sway:
                            w = math.sin(sway.omega[k] * t_s + sway.phase[k])
                            cx += sway.ax[k] * w
                            cy += sway.ay[k] * w
                    else:  # trunk: its bounding ellipsoid (semi-axes sqrt(2) r and sqrt(2) h/2)
                        rh = objs.trunk_r[k] * 1.4142135623730951
                        rv = objs.trunk_h[k] * 0.7071067811865476
                        cz = objs.ground_z[k] + 0.5 * objs.trunk_h[k]
                    if rh <= 0.0 or rv <= 0.0:
                        continue
                    b0, b1, b2, b3 = ellipsoid_beams(col, cx, cy, cz, rh, rv, tan_el)
                    for rng_i in range(2):
                        lo = b0 if rng_i == 0 else b2
                        hi = b1 if rng_i == 0 else b3
                        for b in range(lo, hi):
                            ray = (ox, oy, oz, cos_el[b] * ux + sin_el[b] * vx, cos_el[b] * uy + sin_el[b] * vy,
                                   cos_el[b] * uz + sin_el[b] * vz)
                            hit = (best_s[b], best_kind[b], best_obj[b])
                            if part == 0:
                                seed = scan_seed + np.uint64(ray0 + b) * np.uint64(0xD1B54A32D192ED03)
                                best_s[b], best_kind[b], best_obj[b] = ellipsoid_hit(ray, k, hit, seed, objs, cx, cy,
                                                                                     cz)
                            else:
                                best_s[b], best_kind[b], best_obj[b] = trunk_hit(ray, k, hit, objs)


@numba.njit(cache=True, parallel=True)
def cast_scan(poses, fan, scan_seed, s_max, terrain, bound, grid, objs, sway, t_cols, out):
    """Cast C*B rays into out (Hits); ray i = j*B + b is column j, beam b, fired at t_cols[j] (s; the crowns'
    sway is evaluated then). Writes range (inf = miss), hit kind and object."""
    n_cols = poses.origins.shape[0]
    cos_el, sin_el = fan.cos_el, fan.sin_el
    n_beams = cos_el.shape[0]
    have_objects = grid.items.shape[0] > 0
    tan_el = sin_el / cos_el
    out_range, out_kind, out_obj = out  # plain arrays inside the prange loop (a parfor does not write through a tuple)
    for j in numba.prange(n_cols):
        col = column_frame(poses, fan, j)
        best_s = column_terrain(col, cos_el, tan_el, s_max, terrain, bound)
        best_kind = np.zeros(n_beams, dtype=np.int8)
        best_obj = np.full(n_beams, -1, dtype=np.int32)
        for b in range(n_beams):
            if best_s[b] <= s_max:
                best_kind[b] = 1
            else:
                best_s[b] = s_max
        if have_objects:
            objects_column(col, (cos_el, sin_el, tan_el), s_max, (best_s, best_kind, best_obj), j * n_beams,
                           scan_seed, grid, objs, sway, t_cols[j])
        for b in range(n_beams):
            i = j * n_beams + b
            out_range[i] = best_s[b] if best_kind[b] != 0 else np.inf
            out_kind[i] = best_kind[b]
            out_obj[i] = best_obj[b]
