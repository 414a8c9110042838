"""LiDAR return physics (`[realism.lidar_returns]`, issue 12 item 4): what the power of each return does to it.

Runs inside `sim.sensors.lidar.LidarSensor.scan` (the `returns` hook), after the exact cast and the
ground-vegetation layer, before the range noise and dropout. (Not to be confused with sim.sensors.lidar_returns,
the kernels of the ground-vegetation layer, the blind zone and the point assembly.) Per ray, in this order:

1. Reflectivity rho of what the ray hit, at the OS1's 865 nm (REFLECTIVITY_865NM): the terrain's land-cover class
   at the hit (a 1 m class grid, the ground-vegetation layer's), tree crowns and bushes, trunks (bark), rocks.
2. Incidence: cos(theta) = -d . n with n the surface normal at the hit (the terrain's, from central differences of
   its bilinear surface; a trunk's radial one; a rock's ellipsoid gradient). Foliage (crowns, bushes and returns
   from inside the ground-vegetation layer) is a volume of randomly oriented leaves, not a surface: its
   reflectivity is a canopy reflectance, taken at cos = 1, and it has no incidence bias.
3. Power: P = rho cos(theta) / r^2, the lidar equation for an extended Lambertian target that fills the beam
   (Kashani, Olsen, Parrish & Wilson, "A review of LIDAR radiometric processing: from ad hoc intensity correction
   to rigorous radiometric calibration", Sensors 15 (2015) 28099-28128). Its signal-to-threshold ratio is
   s = P / P_th with P_th = 0.1 / R10^2: a 10 % target seen head-on is at the threshold at R10 =
   `max_range_10pct_m` (the OS1 datasheet's 40 m at 10 %; the law then puts an 80 % target at
   40 sqrt(8) = 113 m, the datasheet says 120 m).
4. Beam footprint (`beam_divergence_deg` > 0): each beam is a disc of angular radius a = divergence / 2. Where a
   neighbouring ray (the next column or beam) hit another surface (another object, terrain vs object, or
   nothing), a depth edge lies between the two rays, at a uniformly random angle between them (drawn once per
   pair of rays, from a hash of the scan's foliage seed: no draw from the Generator); the part of the disc beyond
   it, f = (acos(x) - x sqrt(1 - x^2)) / pi at x = distance / a, lights the neighbour's surface. The sensor reports
   the part with the most energy (f P of each part): the strongest return, as an OS1 in single-return mode
   reports; its energy is that part's, so a disc half on the sky loses half its power. (Peaks closer than the
   pulse length merge into one blended range on a real sensor; not modelled: a blend needs the pulse shape.)
5. Detection (`max_range_10pct_m` > 0): returns with s < 1 are lost.
6. Range noise: std = max(`range_noise_floor_m`, `range_noise_at_threshold_m` / sqrt(s)) (shot-noise-limited
   timing: the std falls as 1/sqrt(signal); the datasheet's 10 / 3 / 1.5 cm bands lie on this law at s = 1, 11,
   44), replacing `sensors.lidar.range_noise_std_m`; a return below the threshold (kept only when the drop is
   off) gets the threshold's std. Same standard normals as before, scaled per return.
7. Incidence bias (`incidence_bias_max_m` > 0): a surface seen at incidence theta spans ranges r +- r a tan(theta)
   across the footprint; the detector fires on the leading edge of that stretched return, so the range reads
   short by min(r a tan(theta), max) (Laconte, Deschenes, Labussiere & Pomerleau, "Lidar measurement bias
   estimation via return waveform modelling in a context of 3D mapping", ICRA 2019: up to about 20 cm at
   grazing incidence; the sign, towards the sensor, is this model's, not re-checked against the paper). The
   footprint's a is the key's divergence, or the datasheet's 0.18 deg when the footprint effect is off.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from sim.realism.config import LidarReturnEffects
from sim.sensors.lidar_kernels import HIT_FOLIAGE, HIT_TERRAIN, HIT_TRUNK, uniform_hash
from sim.sensors.lidar_terrain import bilinear_height
from sim.world.model import LandCover

# Typical reflectance at 865 nm (the OS1's wavelength), read from the spectra of the ASTER spectral library
# (Baldridge et al., Remote Sensing of Environment 113 (2009) 711-715) and its successor, the ECOSTRESS library
# (Meerdink et al., RSE 230 (2019) 111196): green vegetation 0.4-0.5 on the near-infrared plateau, dry soils
# about 0.3, rock and gravel 0.2-0.3, water a few percent. Values from memory (not re-checked); the split of the
# classes is a judgement (scenes/README.md lists each).
REFLECTIVITY_865NM = {
    LandCover.TRAIL: 0.30,  # compacted dry soil / gravel track
    LandCover.GRASS: 0.45,  # green grass canopy
    LandCover.SHRUB: 0.45,  # green shrub canopy
    LandCover.FOREST: 0.35,  # forest floor: leaf litter and a sparse herb layer (judgement)
    LandCover.BARE_SOIL: 0.30,  # dry soil
    LandCover.ROCK: 0.25,  # rock outcrop
    LandCover.WATER: 0.02,  # clear water absorbs the near infrared
}
LEAF_REFLECTIVITY = 0.45  # tree crowns and bushes (green canopy)
BARK_REFLECTIVITY = 0.30  # trunks (judgement: bark spectra lie between dry soil and leaves)
ROCK_REFLECTIVITY = 0.25  # rock objects
# Ouster OS1 datasheet (as quoted in issue 12, not re-checked): a 10 % target is detected to 40 m; beam
# divergence 0.18 deg. Used for the SNR and the incidence bias when their own keys are off.
OS1_RANGE_10PCT_M = 40.0
OS1_DIVERGENCE_DEG = 0.18


class Reflectivity(NamedTuple):
    """What a ray hit, as reflectivity: the land-cover class grid (H,W) uint8 north-up (x of its west edge, y of
    its north edge, cell size m), the reflectivity of each class (n,) and of leaves, bark and rock."""

    cover: np.ndarray
    x_min_m: float
    y_max_m: float
    m_per_px: float
    by_cover: np.ndarray
    leaf: float
    bark: float
    rock: float


@numba.njit(cache=True, parallel=True)
def surface_power(r, r_cast, kind, obj, poses, dirs, n_beams, terrain, objs, refl):
    """(power (N,) = rho cos(theta) / r^2, 0 for misses; cos(theta) (N,), 1 for foliage) of every ray i = column *
    n_beams + beam, dirs[i] its direction in the LiDAR frame; r: ranges after the vegetation layer, r_cast: before
    (a terrain return nearer than its cast range came from inside the layer: foliage)."""
    origins, rots = poses
    z, tx_min, ty_max, t_m = terrain
    inv_t = 1.0 / t_m
    th, tw = z.shape
    cover = refl.cover
    ch, cw = cover.shape
    n = r.shape[0]
    power = np.zeros(n)
    cos_inc = np.ones(n)
    for c in numba.prange(n // n_beams):
        R = rots[c]
        ox, oy, oz = origins[c, 0], origins[c, 1], origins[c, 2]
        for b in range(n_beams):
            i = c * n_beams + b
            k = kind[i]
            ri = r[i]
            if k == 0 or not ri > 0.0:
                continue
            dx = R[0, 0] * dirs[i, 0] + R[0, 1] * dirs[i, 1] + R[0, 2] * dirs[i, 2]
            dy = R[1, 0] * dirs[i, 0] + R[1, 1] * dirs[i, 1] + R[1, 2] * dirs[i, 2]
            dz = R[2, 0] * dirs[i, 0] + R[2, 1] * dirs[i, 1] + R[2, 2] * dirs[i, 2]
            px, py, pz = ox + ri * dx, oy + ri * dy, oz + ri * dz
            nx, ny, nz = 0.0, 0.0, 0.0  # surface normal; stays 0 for a volume (cos = 1)
            if k == HIT_TERRAIN:
                col = int(np.rint((px - refl.x_min_m) / refl.m_per_px - 0.5))
                row = int(np.rint((refl.y_max_m - py) / refl.m_per_px - 0.5))
                col = min(max(col, 0), cw - 1)
                row = min(max(row, 0), ch - 1)
                rho = refl.by_cover[cover[row, col]]
                if ri >= r_cast[i]:  # the terrain's surface (not the vegetation layer above it)
                    h = 0.5 * t_m
                    gx = (bilinear_height(px + h, py, z, tx_min, ty_max, inv_t, th, tw)
                          - bilinear_height(px - h, py, z, tx_min, ty_max, inv_t, th, tw)) / (2.0 * h)
                    gy = (bilinear_height(px, py + h, z, tx_min, ty_max, inv_t, th, tw)
                          - bilinear_height(px, py - h, z, tx_min, ty_max, inv_t, th, tw)) / (2.0 * h)
                    nx, ny, nz = -gx, -gy, 1.0
            elif k == HIT_TRUNK:
                rho = refl.bark
                nx, ny = px - objs.x[obj[i]], py - objs.y[obj[i]]
            elif k == HIT_FOLIAGE:
                rho = refl.leaf
            else:  # a rock: the gradient of its ellipsoid
                j = obj[i]
                rh2 = objs.crown_r[j] * objs.crown_r[j]
                rv2 = objs.crown_hh[j] * objs.crown_hh[j]
                rho = refl.rock
                nx = (px - objs.x[j]) / rh2
                ny = (py - objs.y[j]) / rh2
                nz = (pz - objs.ground_z[j] - objs.crown_cz[j]) / rv2
            norm = np.sqrt(nx * nx + ny * ny + nz * nz)
            cs = 1.0
            if norm > 0.0:
                cs = min(max(-(dx * nx + dy * ny + dz * nz) / norm, 0.0), 1.0)
            cos_inc[i] = cs
            power[i] = rho * cs / (ri * ri)
    return power, cos_inc


@numba.njit(cache=True, inline="always")
def _beyond_edge(dist, a):
    """Fraction of a disc of radius a beyond a straight edge at distance dist from its centre."""
    if dist >= a:
        return 0.0
    x = dist / a
    return (np.arccos(x) - x * np.sqrt(1.0 - x * x)) / np.pi


@numba.njit(cache=True, parallel=True)
def footprint_mix(r, kind, obj, power, cos_inc, n_beams, el_gap_rad, az_gap_rad, a_rad, seed):
    """The strongest part of each ray's footprint (see the module docstring, step 4): returns new (range, kind,
    object, power, cos) arrays (N,). el_gap_rad: (n_beams - 1,) angle between beam b and b + 1; az_gap_rad: between
    columns (they wrap around); a_rad: the footprint's angular radius; seed: the depth edges' hash seed. The edge
    between rays i and j is at u * gap from the first ray of the pair (column c, or beam b) and (1 - u) * gap
    from the second, u = uniform_hash(seed, pair id): pair (c, b) -> (c + 1, b) has id 2 (c n_beams + b), pair
    (c, b) -> (c, b + 1) id 2 (c n_beams + b) + 1."""
    n = r.shape[0]
    n_cols = n // n_beams
    r2, kind2, obj2, power2, cos2 = r.copy(), kind.copy(), obj.copy(), power.copy(), cos_inc.copy()
    for c in numba.prange(n_cols):
        for b in range(n_beams):
            i = c * n_beams + b
            best_j = i
            fsum = 0.0
            best_e = -1.0
            for side in range(4):
                if side == 0:  # previous column: this ray is the pair's second
                    j = ((c - 1 + n_cols) % n_cols) * n_beams + b
                    pair, gap, first = 2 * j, az_gap_rad, False
                elif side == 1:  # next column
                    j = ((c + 1) % n_cols) * n_beams + b
                    pair, gap, first = 2 * i, az_gap_rad, True
                elif side == 2:  # beam below
                    if b == 0:
                        continue
                    j = i - 1
                    pair, gap, first = 2 * j + 1, el_gap_rad[b - 1], False
                else:  # beam above
                    if b == n_beams - 1:
                        continue
                    j = i + 1
                    pair, gap, first = 2 * i + 1, el_gap_rad[b], True
                if kind[j] == kind[i] and obj[j] == obj[i]:
                    continue  # the same surface: no depth edge between them
                u = uniform_hash(seed, pair)
                f = _beyond_edge((u if first else 1.0 - u) * gap, a_rad)
                if f <= 0.0:
                    continue
                fsum += f
                e = f * power[j]
                if e > best_e:
                    best_e, best_j = e, j
            if best_j == i:
                continue
            own = max(1.0 - fsum, 0.0) * power[i]
            if own >= best_e:
                power2[i] = own
            else:
                r2[i], kind2[i], obj2[i] = r[best_j], kind[best_j], obj[best_j]
                power2[i], cos2[i] = best_e, cos_inc[best_j]
    return r2, kind2, obj2, power2, cos2


@numba.njit(cache=True)
def snr_noise_bias(r, power, cos_inc, power_threshold, floor_m, at_threshold_m, bias_max_m, a_rad):
    """(SNR (N,), noise std (N,) m) of each return (module docstring, steps 3 and 6), and in place on r (N,) the
    incidence bias of step 7 (none when bias_max_m is 0): r -= min(r a_rad tan(theta), bias_max_m)."""
    n = r.shape[0]
    snr = np.empty(n)
    std = np.empty(n)
    for i in range(n):
        s = power[i] / power_threshold
        snr[i] = s
        std[i] = max(floor_m, at_threshold_m / np.sqrt(max(s, 1.0)))
        if bias_max_m > 0.0 and np.isfinite(r[i]):
            c = cos_inc[i]
            r[i] -= min(r[i] * a_rad * np.sqrt(1.0 - c * c) / max(c, 1e-12), bias_max_m)
    return snr, std


class ReturnPhysics:
    """The `[realism.lidar_returns]` effects on one LiDAR (see the module docstring).

    effects: the resolved section; cover: the world's land-cover classes (H,W) uint8 on `cover_canvas`
    (sim.world.ground_cover.cover_grid); el_rad: (beams,) the beams' nominal elevations; azimuth_steps: columns.
    """

    def __init__(self, effects: LidarReturnEffects, cover: np.ndarray, cover_canvas, el_rad: np.ndarray,
                 azimuth_steps: int) -> None:
        self.effects = effects
        by_cover = np.zeros(max(int(c) for c in LandCover) + 1)
        for c, rho in REFLECTIVITY_865NM.items():
            by_cover[int(c)] = rho
        self.reflectivity = Reflectivity(
            np.ascontiguousarray(cover, dtype=np.uint8), float(cover_canvas.x_min_m), float(cover_canvas.y_max_m),
            float(cover_canvas.m_per_px), by_cover, LEAF_REFLECTIVITY, BARK_REFLECTIVITY, ROCK_REFLECTIVITY)
        self.el_gap_rad = np.ascontiguousarray(np.diff(np.asarray(el_rad, dtype=np.float64)))
        self.az_gap_rad = 2.0 * np.pi / azimuth_steps
        v = effects.value
        self.divergence_rad = np.deg2rad(v("beam_divergence_deg"))
        self.r10_m = v("max_range_10pct_m") or OS1_RANGE_10PCT_M
        self.half_divergence_rad = 0.5 * (self.divergence_rad or np.deg2rad(OS1_DIVERGENCE_DEG))

    def apply(self, r_cast, r, kind, obj, poses, dirs, n_beams, terrain, objects, foliage_seed: int):
        """One scan's returns (N,) (ray i = column * n_beams + beam): exact cast ranges r_cast, ranges after the
        vegetation layer r, hit kinds, objects; poses (ColumnPoses), dirs (N,3) cast directions in the LiDAR
        frame, terrain (TerrainGrid), objects (ObjectArrays). Returns (range (N,) biased, kind (N,) int8, noise
        std (N,) m or None for the scenario's constant, detected (N,) bool)."""
        v = self.effects.value
        power, cos_inc = surface_power(r, r_cast, kind, obj, poses, dirs, n_beams, terrain, objects,
                                       self.reflectivity)
        if self.divergence_rad > 0.0:
            seed = np.uint64(foliage_seed) ^ np.uint64(0xA0761D6478BD642F)
            r, kind, obj, power, cos_inc = footprint_mix(r, kind, obj, power, cos_inc, n_beams, self.el_gap_rad,
                                                         self.az_gap_rad, self.half_divergence_rad, seed)
        r = r.copy()
        snr, std = snr_noise_bias(r, power, cos_inc, 0.1 / self.r10_m**2, v("range_noise_floor_m"),
                                  v("range_noise_at_threshold_m"), v("incidence_bias_max_m"), self.half_divergence_rad)
        detected = snr >= 1.0 if v("max_range_10pct_m") > 0 else np.ones(len(r), dtype=bool)
        if v("range_noise_floor_m") == 0 and v("range_noise_at_threshold_m") == 0:
            std = None
        return r, kind, std, detected
