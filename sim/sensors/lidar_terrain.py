"""The LiDAR's terrain cast: the bilinear height grid, one column's walk along its cross-section, and the bound
that ends a walk once every beam still unfound is above all the terrain ahead (sim.sensors.lidar_kernels casts
the objects; sim.sensors.lidar has the geometry and the speed notes).

The early exit (`TerrainBound`): a column's walk runs to the maximum range unless every beam finds the ground, and a
beam above the horizon rarely does, so most walks went on to 100 m though the last ground return of a column lay at
about 53 m (default). Every WALK_CHECK_STEPS steps the lowest unfound beam's ray is tested against a coarse grid of
the terrain's maximum height (blocks of BOUND_BLOCK_CELLS cells, dilated by BOUND_DILATION blocks so that it bounds
every point of the corridor the remaining beams' rays sweep): where that ray is above the bound all the way to the
end of the walk, so is every higher beam (their rays lie above it at every abscissa), no remaining beam can meet
the terrain and the walk stops. The result is what the whole walk gives, bit for bit: a beam whose ray never goes
under the ground is never refined to a hit (tests/test_lidar.py checks this on tilted, moving poses over hills).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from scipy.ndimage import maximum_filter

# The bound's blocks (cells of the height grid a side) and its dilation (blocks): with 0.5 m cells a block is 4 m
# and the bound holds within 7.5 m of a sample, the corridor a LiDAR tilted by up to ~9 deg sweeps with its
# +-22.5 deg beams over 100 m (a column tilted more walks to the end, as without the bound).
BOUND_BLOCK_CELLS = 8
BOUND_DILATION = 2
# Abscissa (m) between two samples of the exit test, and steps of the walk between two tests.
BOUND_SEGMENT_M = 2.0
WALK_CHECK_STEPS = 8


class TerrainGrid(NamedTuple):
    """Bilinear height grid (World.height_m): z (H,W) float64 north-up, x of its west edge, y of its north edge,
    cell size (m)."""

    z: np.ndarray
    x_min_m: float
    y_max_m: float
    m_per_px: float


@numba.njit(cache=True, inline="always")
def grid_coords(x, y, x_min, y_max, inv_m, h, w):
    """Map (x, y) as fractional (column, row) of the height grid's cell centres, edge-clamped."""
    c = (x - x_min) * inv_m - 0.5
    r = (y_max - y) * inv_m - 0.5
    return min(max(c, 0.0), w - 1.000001), min(max(r, 0.0), h - 1.000001)


@numba.njit(cache=True, inline="always")
def bilinear_height(x, y, z, x_min, y_max, inv_m, h, w):
    """Bilinear height at map (x, y); identical to World.height_at (edge-clamped)."""
    c, r = grid_coords(x, y, x_min, y_max, inv_m, h, w)
    c0 = int(c)
    r0 = int(r)
    fc = c - c0
    fr = r - r0
    top = z[r0, c0] * (1.0 - fc) + z[r0, c0 + 1] * fc
    bot = z[r0 + 1, c0] * (1.0 - fc) + z[r0 + 1, c0 + 1] * fc
    return top * (1.0 - fr) + bot * fr


class TerrainBound(NamedTuple):
    """zmax (h,w): at least the bilinear height of every point within reach_m (horizontally) of any point whose
    grid cell lies in block (i, j) (blocks of `block` cells a side; block of a point = its bilinear cell // block).
    zmax of +inf: no exit (the whole walk, for the tests)."""

    zmax: np.ndarray
    block: int
    reach_m: float


def terrain_bound(terrain: TerrainGrid, block: int = BOUND_BLOCK_CELLS, dilation: int = BOUND_DILATION
                  ) -> TerrainBound:
    """The early exit's bound of a height grid (see the module docstring)."""
    z = terrain.z
    h, w = z.shape
    nb_r, nb_c = -(-(h - 1) // block), -(-(w - 1) // block)
    # a point in cell (r0, c0) interpolates rows r0..r0+1 and columns c0..c0+1: a block's maximum takes its
    # cells and the row and column after them (edge-padded)
    zp = np.pad(z, ((0, nb_r * block + 1 - h), (0, nb_c * block + 1 - w)), mode="edge")
    zmax = np.full((nb_r, nb_c), -np.inf)
    for dr in range(block + 1):
        for dc in range(block + 1):
            zmax = np.maximum(zmax, zp[dr:dr + nb_r * block:block, dc:dc + nb_c * block:block])
    zmax = maximum_filter(zmax, size=2 * dilation + 1, mode="nearest")
    # a point within reach of another has its cell within dilation * block - 1 cells of the other's
    return TerrainBound(np.ascontiguousarray(zmax), int(block), (dilation * block - 1) * terrain.m_per_px)


def no_bound() -> TerrainBound:
    """A bound that never ends a walk early (the whole walk)."""
    return TerrainBound(np.full((1, 1), np.inf), 1 << 30, 0.0)


@numba.njit(cache=True, inline="always")
def bound_height(x, y, bound, x_min, y_max, inv_m, h, w):
    """The bound at map (x, y): its block's zmax (the block of the cell bilinear_height would use)."""
    c, r = grid_coords(x, y, x_min, y_max, inv_m, h, w)
    zmax = bound.zmax
    return zmax[min(int(r) // bound.block, zmax.shape[0] - 1), min(int(c) // bound.block, zmax.shape[1] - 1)]


@numba.njit(cache=True)
def clear_to(col, tan_b, a0, a_end, bound, terrain):
    """Where the ray of elevation tangent tan_b first may be under the bound at or after abscissa a0 (the start of
    the first segment it is not above; inf: above it over [a0, a_end]). The ray's point at abscissa a is
    o + a u + a tan_b v; each segment of BOUND_SEGMENT_M is tested at its midpoint's block against the lower of the
    ray's heights at its ends."""
    ox, oy, oz, ux, uy, uz, vx, vy, vz = col
    z, x_min, y_max, m_per_px = terrain
    inv_m = 1.0 / m_per_px
    h, w = z.shape
    slope = uz + tan_b * vz
    a = a0
    while a < a_end:
        a1 = min(a + BOUND_SEGMENT_M, a_end)
        am = 0.5 * (a + a1)
        z_low = oz + min(a * slope, a1 * slope)
        if z_low <= bound_height(ox + am * ux, oy + am * uy, bound, x_min, y_max, inv_m, h, w):
            return a
        a = a1
    return np.inf


@numba.njit(cache=True)
def terrain_column(col, cos_el, tan_el, s_max, terrain, bound, out_s):
    """Terrain ranges of all beams of one column (out_s[b] = inf where a beam meets no terrain within s_max).

    The beams of a column lie in one plane through the LiDAR origin o, spanned by u (the column's direction at
    zero elevation) and v (the LiDAR's z axis): beam b is d_b = cos(el_b) u + sin(el_b) v. Walk the terrain's
    cross-section with that plane once, in steps of half a height cell along u: at abscissa a the section's
    ordinate is b(a) (one Newton step along v from the previous sample). Beam b is under the
    terrain at a iff b(a) >= a tan(el_b), so, beams being sorted by elevation, a single pass finds each beam's
    first crossing (occlusion included) in O(samples + beams). Each crossing is then bracketed and refined on
    the beam's own ray (Illinois regula falsi on f(s) = z_ray(s) - h(xy_ray(s))). Known approximation: a beam
    that grazes a crest between two samples by a few millimetres (measured: < 1 cm, ~0.1 % of the beams on
    rough ground) passes it; far below the range noise.
    """
    ox, oy, oz, ux, uy, uz, vx, vy, vz = col
    z, x_min, y_max, m_per_px = terrain
    inv_m = 1.0 / m_per_px
    h, w = z.shape
    n_beams = tan_el.shape[0]
    for q in range(n_beams):
        out_s[q] = np.inf
    f0 = oz - bilinear_height(ox, oy, z, x_min, y_max, inv_m, h, w)
    if f0 <= 0.0:  # origin under the ground: every beam is blind
        for q in range(n_beams):
            out_s[q] = 0.0
        return
    step = 0.5 * m_per_px
    n_steps = int(math.ceil(s_max / step))
    bb = -f0 / vz  # ordinate of the section under the origin
    beam = 0
    a_prev = 0.0
    # the early exit (module docstring) tests the rays to a_end: a refinement's forward walk on a beam's own ray
    # stops before range s_max + step / cos(el), abscissa s_max cos(el) + step <= n_steps step + step. The corridor
    # the rays still unfound sweep beside the line o + a u is a_end * max |tan| * |v_xy| wide; the bound holds
    # within reach_m of a segment's midpoint.
    a_end = (n_steps + 1) * step
    v_xy = math.sqrt(vx * vx + vy * vy)
    exit_ok = a_end * max(abs(tan_el[0]), abs(tan_el[n_beams - 1])) * v_xy + 0.5 * BOUND_SEGMENT_M <= bound.reach_m
    tested_beam = -1
    next_test_a = 0.0
    for k in range(1, n_steps + 1):
        a = k * step
        if exit_ok and k % WALK_CHECK_STEPS == 1 and (beam != tested_beam or a_prev >= next_test_a):
            # the beams >= beam did not cross the section up to a_prev: done if beam's ray is above the bound on
            # to the end (then so is every higher one); else test again past the failing segment, or for a new beam
            fail_a = clear_to(col, tan_el[beam], a_prev, a_end, bound, terrain)
            if fail_a == np.inf:
                return
            tested_beam = beam
            next_test_a = fail_a + BOUND_SEGMENT_M
        # One Newton step along v from the previous sample's ordinate (exact when v is vertical; the residual
        # is tiny for a tilted LiDAR, and the crossing is bracketed again on each beam's exact ray below).
        g = oz + a * uz + bb * vz - bilinear_height(ox + a * ux + bb * vx, oy + a * uy + bb * vy, z, x_min, y_max,
                                                    inv_m, h, w)
        bb -= g / vz
        while beam < n_beams and bb >= a * tan_el[beam]:
            ce = cos_el[beam]
            se = tan_el[beam] * ce
            dx = ce * ux + se * vx
            dy = ce * uy + se * vy
            dz = ce * uz + se * vz
            ds = step / ce
            lo = a_prev / ce
            hi = a / ce
            flo = oz + lo * dz - bilinear_height(ox + lo * dx, oy + lo * dy, z, x_min, y_max, inv_m, h, w)
            fhi = oz + hi * dz - bilinear_height(ox + hi * dx, oy + hi * dy, z, x_min, y_max, inv_m, h, w)
            while flo <= 0.0:  # crossed earlier than the section says: walk back (f(0) > 0 stops this)
                hi, fhi = lo, flo
                lo = max(lo - ds, 0.0)
                flo = oz + lo * dz - bilinear_height(ox + lo * dx, oy + lo * dy, z, x_min, y_max, inv_m, h, w)
            while fhi > 0.0 and hi < s_max:  # crosses later: walk forward on the exact ray
                lo, flo = hi, fhi
                hi = hi + ds
                fhi = oz + hi * dz - bilinear_height(ox + hi * dx, oy + hi * dy, z, x_min, y_max, inv_m, h, w)
            if fhi <= 0.0:
                # Illinois (modified regula falsi) on the bracket: f is piecewise quadratic along the ray (the
                # bilinear surface), so a few steps reach ~1e-5 m; the bracket is kept throughout.
                side = 0
                wlo, whi = flo, fhi  # Illinois-weighted end values
                s_hit = hi
                for _ in range(12):
                    mid = (lo * whi - hi * wlo) / (whi - wlo)
                    fm = oz + mid * dz - bilinear_height(ox + mid * dx, oy + mid * dy, z, x_min, y_max, inv_m, h,
                                                         w)
                    s_hit = mid
                    if abs(fm) < 1e-6 or hi - lo < 1e-6:
                        break
                    if fm > 0.0:
                        lo, wlo = mid, fm
                        whi = whi * 0.5 if side == 1 else whi
                        side = 1
                    else:
                        hi, whi = mid, fm
                        wlo = wlo * 0.5 if side == -1 else wlo
                        side = -1
                out_s[beam] = s_hit
            beam += 1
        if beam == n_beams:
            return
        a_prev = a


@numba.njit(cache=True, inline="always")
def column_terrain(col, cos_el, tan_el, s_max, terrain, bound):
    """(B,) terrain range of each beam of a column (inf = none within s_max)."""
    s = np.empty(cos_el.shape[0])
    if col.vz > 0.2:
        terrain_column(col, cos_el, tan_el, s_max, terrain, bound, s)
    else:  # LiDAR on its side (vehicle rolled over): no terrain model for that
        s[:] = np.inf
    return s
