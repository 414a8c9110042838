"""Terrain: seed -> height grid of undulating mountainous terrain, with the trails cut into it (pure numpy).

Also home of the world's procedural noise (hashed value noise evaluated in *world coordinates*), which every
on-demand raster (land cover, ground texture, orthophoto) uses, so that any canvas or tiling gives the same
value at the same place.

Noise: lattice values are a hash of the integer lattice coordinates and a seed (splitmix64), interpolated with
smoothstep weights. On a north-up canvas the interpolation is separable (columns, then rows), so a (H,W) field
costs two passes over small arrays.
"""

from __future__ import annotations

import functools
import logging
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from sim.scenario import TerrainConfig
from simimap.geo import MapCanvas

log = logging.getLogger(__name__)

_M64 = 0xFFFFFFFFFFFFFFFF


def noise_seed(world_seed: int, tag: str) -> int:
    """A 64-bit noise seed for one named field of one world (deterministic, independent per tag)."""
    return ((world_seed * 0x9E3779B97F4A7C15) ^ (zlib.crc32(tag.encode()) * 0xC2B2AE3D27D4EB4F)) & _M64


def _hash_unit(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Hash integer lattice coordinates (broadcastable int64 arrays) to float32 values in [-1, 1)."""
    h = (ix.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ (
        iy.astype(np.uint64) * np.uint64(0xD1B54A32D192ED03)
    )
    h ^= np.uint64(seed & _M64)
    # splitmix64 finalizer (array ops only: numpy wraps uint64 silently for arrays)
    h ^= h >> np.uint64(30)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(27)
    h *= np.uint64(0x94D049BB133111EB)
    h ^= h >> np.uint64(31)
    return ((h >> np.uint64(40)).astype(np.float32) * np.float32(2.0**-23) - np.float32(1.0)).astype(
        np.float32
    )


def _axis(coords_m: np.ndarray, cell_m: float, offset_m: float) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Lattice index (relative to the first needed node), smoothstep weight, first node, node count."""
    u = (np.asarray(coords_m, dtype=np.float64) + offset_m) / cell_m
    i = np.floor(u)
    f = (u - i).astype(np.float32)
    i = i.astype(np.int64)
    lo, hi = int(i.min()), int(i.max()) + 1
    return (i - lo).astype(np.intp), f * f * (np.float32(3.0) - np.float32(2.0) * f), lo, hi - lo + 1


def value_noise_grid(xs_m: np.ndarray, ys_m: np.ndarray, cell_m: float, seed: int) -> np.ndarray:
    """Value noise in [-1,1] on the grid xs_m (W,) x ys_m (H,) (map metres; any order) -> (H,W) float32."""
    off = float(_hash_unit(np.array([seed & 0xFFFF]), np.array([7]), seed)[0] + 1.0) * 0.5 * cell_m
    ix, wx, x0, nx = _axis(xs_m, cell_m, off)
    iy, wy, y0, ny = _axis(ys_m, cell_m, off * 0.61)
    lat = _hash_unit(np.arange(x0, x0 + nx)[None, :], np.arange(y0, y0 + ny)[:, None], seed)  # (ny,nx)
    a = lat[:, ix] * (1 - wx) + lat[:, ix + 1] * wx  # (ny, W)
    return a[iy] * (1 - wy)[:, None] + a[iy + 1] * wy[:, None]


def value_noise_points(xy_m: np.ndarray, cell_m: float, seed: int) -> np.ndarray:
    """The same value noise as value_noise_grid at scattered points (N,2) map metres -> (N,) float32."""
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    off = float(_hash_unit(np.array([seed & 0xFFFF]), np.array([7]), seed)[0] + 1.0) * 0.5 * cell_m
    u = (xy[:, 0] + off) / cell_m
    v = (xy[:, 1] + off * 0.61) / cell_m
    i, j = np.floor(u), np.floor(v)
    fx, fy = (u - i).astype(np.float32), (v - j).astype(np.float32)
    wx, wy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    i, j = i.astype(np.int64), j.astype(np.int64)
    v00, v10 = _hash_unit(i, j, seed), _hash_unit(i + 1, j, seed)
    v01, v11 = _hash_unit(i, j + 1, seed), _hash_unit(i + 1, j + 1, seed)
    return ((v00 * (1 - wx) + v10 * wx) * (1 - wy) + (v01 * (1 - wx) + v11 * wx) * wy).astype(np.float32)


@dataclass(frozen=True)
class Fbm:
    """Fractal sum of value-noise octaves: cell_m of the coarsest octave, each next one `lacunarity` finer,
    amplitude x `gain`. Normalized so that the amplitudes sum to 1 (values within [-1,1], std about 0.3)."""

    cell_m: float
    octaves: int
    seed: int
    gain: float = 0.5
    lacunarity: float = 2.03  # not 2: keeps the octaves' lattices from lining up

    def _octaves(self) -> list[tuple[float, float, int]]:
        amps = [self.gain**k for k in range(self.octaves)]
        total = sum(amps)
        return [
            (self.cell_m / self.lacunarity**k, a / total, (self.seed + 0x632BE59BD9B4E019 * (k + 1)) & _M64)
            for k, a in enumerate(amps)
        ]

    def grid(self, xs_m: np.ndarray, ys_m: np.ndarray) -> np.ndarray:
        """(H,W) float32 on the grid xs_m (W,) x ys_m (H,)."""
        out = np.zeros((len(ys_m), len(xs_m)), np.float32)
        for cell, amp, seed in self._octaves():
            out += np.float32(amp) * value_noise_grid(xs_m, ys_m, cell, seed)
        return out

    def points(self, xy_m: np.ndarray) -> np.ndarray:
        """(N,) float32 at points (N,2)."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        out = np.zeros(len(xy), np.float32)
        for cell, amp, seed in self._octaves():
            out += np.float32(amp) * value_noise_points(xy, cell, seed)
        return out


def _lerp_axis(coords_m: np.ndarray, nodes0_m: float, step_m: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    t = (np.asarray(coords_m, dtype=np.float64) - nodes0_m) / step_m
    i = np.clip(np.floor(t).astype(np.intp), 0, n - 2)
    return i, (t - i).astype(np.float32)


def coarse_grid(
    xs_m: np.ndarray,
    ys_m: np.ndarray,
    node_m: float,
    fields: Callable[[np.ndarray, np.ndarray], np.ndarray],
    exact: bool = False,
) -> np.ndarray:
    """Evaluate smooth fields on world-aligned nodes (multiples of node_m) and interpolate bilinearly to the
    grid xs_m (W,) x ys_m (H,) (ys north to south). Tiling-invariant because the nodes are fixed in the world.

    fields(xn (w,), yn (h,)) -> (C,h,w) or (h,w) float32. Returns C (H,W) arrays (list or (C,H,W)) or (H,W)
    float32.
    exact=False interpolates with cv2.remap (weights quantized to 1/32 node: fine for appearance); exact=True
    in float32 numpy (for heights, where quantized weights would make terraces).
    """
    xn = node_m * np.arange(np.floor(xs_m.min() / node_m) - 1, np.ceil(xs_m.max() / node_m) + 2)
    yn = node_m * np.arange(np.ceil(ys_m.max() / node_m) + 1, np.floor(ys_m.min() / node_m) - 2, -1)
    f = np.asarray(fields(xn, yn), np.float32)
    if exact:
        ix, fx = _lerp_axis(xs_m, xn[0], node_m, len(xn))
        iy, fy = _lerp_axis(yn[0] - np.asarray(ys_m, dtype=np.float64), 0.0, node_m, len(yn))
        a = f[..., ix] * (1 - fx) + f[..., ix + 1] * fx
        return a[..., iy, :] * (1 - fy)[:, None] + a[..., iy + 1, :] * fy[:, None]
    # bilinear look-up with cv2.remap (node coordinates of every pixel centre; border nodes are included)
    mx = ((np.asarray(xs_m, dtype=np.float64) - xn[0]) / node_m).astype(np.float32)
    my = ((yn[0] - np.asarray(ys_m, dtype=np.float64)) / node_m).astype(np.float32)
    map_x = np.broadcast_to(mx[None, :], (len(ys_m), len(xs_m)))
    map_y = np.broadcast_to(my[:, None], (len(ys_m), len(xs_m)))
    map_x, map_y = cv2.convertMaps(np.ascontiguousarray(map_x), np.ascontiguousarray(map_y), cv2.CV_16SC2)

    def remap(a: np.ndarray) -> np.ndarray:
        return cv2.remap(a, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    if f.ndim == 2:
        return remap(f)
    # up to 4 fields per remap call (cv2 interpolates the channels together); the fields come back as views
    out: list[np.ndarray] = []
    for k in range(0, len(f), 4):
        chunk = np.ascontiguousarray(np.moveaxis(f[k : k + 4], 0, -1))
        r = remap(chunk)
        out += [r] if r.ndim == 2 else [r[..., i] for i in range(r.shape[-1])]
    return out


# ----------------------------------------------------------------------------------------------------------
# Height grid


def _hill_specs(cfg: TerrainConfig, seed: int) -> tuple[Fbm, Fbm]:
    base = Fbm(cfg.hill_wavelength_m * 0.55, 4, noise_seed(seed, "hills"), gain=0.42)
    ridge = Fbm(cfg.hill_wavelength_m * 0.8, 2, noise_seed(seed, "ridge"), gain=0.4)
    return base, ridge


@functools.lru_cache(maxsize=32)
def _hill_scale(cfg: TerrainConfig, seed: int) -> tuple[float, float]:
    """(offset, gain) mapping the raw hill field to metres: its 1-99 percentile range over a 40 x 40 hill
    wavelength area around the origin becomes relief_m. Fixed per world, independent of any canvas, so the
    route can be laid on the hills before the world's extent is known."""
    base, ridge = _hill_specs(cfg, seed)
    half = 20.0 * cfg.hill_wavelength_m
    g = np.linspace(-half, half, 240)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    z = base.points(xy) + 0.35 * (0.5 - np.abs(ridge.points(xy)))
    lo, hi = np.percentile(z, [1.0, 99.0])
    return float(0.5 * (lo + hi)), float(cfg.relief_m / max(hi - lo, 1e-6))


def hills_points(cfg: TerrainConfig, seed: int, xy_m: np.ndarray) -> np.ndarray:
    """Large-scale relief (N,) metres at points (N,2) (no trails, no roughness)."""
    base, ridge = _hill_specs(cfg, seed)
    off, gain = _hill_scale(cfg, seed)
    return (base.points(xy_m) + 0.35 * (0.5 - np.abs(ridge.points(xy_m))) - off) * gain


def _hills(cfg: TerrainConfig, xs: np.ndarray, ys: np.ndarray, seed: int) -> np.ndarray:
    """Large-scale relief (H,W) float32 metres: fBm hills plus a ridged octave for mountain crests."""
    base, ridge = _hill_specs(cfg, seed)
    off, gain = _hill_scale(cfg, seed)
    step = max(2.0, cfg.hill_wavelength_m / 80.0)
    z = coarse_grid(
        xs, ys, step, lambda xn, yn: base.grid(xn, yn) + 0.35 * (0.5 - np.abs(ridge.grid(xn, yn))), exact=True
    )
    return ((z - np.float32(off)) * np.float32(gain)).astype(np.float32)


def _roughness(cfg: TerrainConfig, xs: np.ndarray, ys: np.ndarray, seed: int) -> np.ndarray:
    """Small-scale bumps (H,W) float32 metres, std roughness_m, wavelengths about 0.5-5 m."""
    cell = max(2.5, 2.0 * cfg.grid_m_per_px)
    z = Fbm(cell, 3, noise_seed(seed, "rough"), gain=0.6).grid(xs, ys)
    return z * np.float32(cfg.roughness_m / 0.267)  # 0.267: measured std of this Fbm


def _lipschitz(z: np.ndarray, max_step: float) -> np.ndarray:
    """A profile close to z (N,) whose steps never exceed max_step: the mean of the lower and upper
    max_step-Lipschitz envelopes (both Lipschitz, so their mean is too)."""
    lo, hi = z.astype(np.float64).copy(), z.astype(np.float64).copy()
    n = len(z)
    for i in range(1, n):
        lo[i] = max(lo[i], lo[i - 1] - max_step)
        hi[i] = min(hi[i], hi[i - 1] + max_step)
    for i in range(n - 2, -1, -1):
        lo[i] = max(lo[i], lo[i + 1] - max_step)
        hi[i] = min(hi[i], hi[i + 1] + max_step)
    return 0.5 * (lo + hi)


def _bilinear(z: np.ndarray, canvas: MapCanvas, xy: np.ndarray) -> np.ndarray:
    cr = canvas.map_to_px(xy)
    h, w = z.shape
    c = np.clip(cr[..., 0], 0, w - 1.000001)
    r = np.clip(cr[..., 1], 0, h - 1.000001)
    c0, r0 = np.floor(c).astype(np.intp), np.floor(r).astype(np.intp)
    fc, fr = c - c0, r - r0
    top = z[r0, c0] * (1 - fc) + z[r0, c0 + 1] * fc
    bot = z[r0 + 1, c0] * (1 - fc) + z[r0 + 1, c0 + 1] * fc
    return top * (1 - fr) + bot * fr


def _densify(xy: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a polyline at step_m; returns points (M,2) and the source arc position (M,) metres."""
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, s[-1] + 1e-9, step_m)
    return np.stack([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1])], axis=1), t


MAX_TRAIL_GRADE = 0.12  # rise over run along a trail; UGVs drive 15-20 %: keep margin for the bumps


def road_profiles(
    base_m: np.ndarray, canvas: MapCanvas, trails: Sequence[tuple[np.ndarray, float]]
) -> list[np.ndarray]:
    """Height profile (N,) of each trail [(xy (N,2) map m, width m), route first]: the terrain under it,
    smoothed along the trail (sigma 15 m) and grade-limited to MAX_TRAIL_GRADE. A later trail is pulled onto
    the profile of earlier ones where it meets them (junctions), so trails join level."""
    profiles: list[np.ndarray] = []
    done_xy: list[np.ndarray] = []
    done_z: list[np.ndarray] = []
    for xy, width in trails:
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        ds = float(np.mean(seg)) if len(seg) else 1.0
        s = np.concatenate([[0.0], np.cumsum(seg)])
        z = ndimage.gaussian_filter1d(_bilinear(base_m, canvas, xy), sigma=15.0 / ds, mode="nearest")
        pins = np.zeros(0, np.intp)
        pin_z = np.zeros(0)
        if done_xy:
            pts, zs = np.concatenate(done_xy), np.concatenate(done_z)
            d, k = cKDTree(pts).query(xy)
            near = np.flatnonzero(d < width + 4.0)
            if len(near):
                # pinned where the trails meet; the correction decays with the distance along this trail
                pins = near[:: max(1, len(near) // 50)]
                pin_z = zs[k[pins]]
                w = np.exp(-np.abs(s[:, None] - s[pins][None, :]) / 40.0)  # (N, P)
                z = z + (w * (pin_z - z[pins])[None, :]).sum(axis=1) / np.maximum(w.sum(axis=1), 1.0)
        z = _lipschitz(z, MAX_TRAIL_GRADE * ds)
        if len(pins):
            # honour the pins exactly: clip into the grade cones around them (still grade-limited)
            cone = MAX_TRAIL_GRADE * np.abs(s[:, None] - s[pins][None, :])
            z = np.minimum(
                np.maximum(z, (pin_z[None, :] - cone).max(axis=1)), (pin_z[None, :] + cone).min(axis=1)
            )
        profiles.append(z.astype(np.float32))
        done_xy.append(xy)
        done_z.append(z)
    return profiles


def carve_trails(
    base_m: np.ndarray, canvas: MapCanvas, trails: Sequence[tuple[np.ndarray, float]]
) -> tuple[np.ndarray, np.ndarray]:
    """Cut/fill the trails into the terrain: flat across, grade-limited along, with earth shoulders of slope
    about 1:1.5 blending back into the hillside.

    base_m: (H,W) float32 heights over `canvas`; trails: [(xy (N,2), width_m)], route first.
    Returns (heights (H,W) float32, road weight (H,W) float32: 1 on the trail, 0 outside the earthworks).
    """
    profiles = road_profiles(base_m, canvas, trails)
    h, w = base_m.shape
    seed_z = np.zeros((h, w), np.float32)
    seed_hw = np.zeros((h, w), np.float32)
    is_seed = np.zeros((h, w), bool)
    for (xy, width), z in reversed(list(zip(trails, profiles, strict=True))):  # the route written last wins
        dense, t = _densify(xy, canvas.m_per_px * 0.5)
        seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        zd = np.interp(t, s, z)
        cr = np.rint(canvas.map_to_px(dense)).astype(np.intp)
        ok = (cr[:, 0] >= 0) & (cr[:, 0] < w) & (cr[:, 1] >= 0) & (cr[:, 1] < h)
        r, c = cr[ok, 1], cr[ok, 0]
        seed_z[r, c] = zd[ok]
        seed_hw[r, c] = 0.5 * width
        is_seed[r, c] = True
    if not is_seed.any():
        return base_m, np.zeros_like(base_m)
    dist_px, (ri, ci) = ndimage.distance_transform_edt(~is_seed, return_indices=True)
    road_z = seed_z[ri, ci]
    hw = seed_hw[ri, ci]
    del ri, ci
    sig = max(1.0, 1.5 / canvas.m_per_px)
    road_z = cv2.GaussianBlur(road_z, (0, 0), sig)  # smooth the seams where two trails' zones meet
    d_m = dist_px.astype(np.float32) * np.float32(canvas.m_per_px) - hw
    del dist_px
    shoulder = np.float32(2.0) + np.float32(1.5) * np.abs(road_z - base_m)
    t = np.clip((d_m - np.float32(0.6)) / shoulder, 0.0, 1.0)
    weight = np.float32(1.0) - t * t * (np.float32(3.0) - np.float32(2.0) * t)
    out = base_m + weight * (road_z - base_m)
    return out.astype(np.float32), weight.astype(np.float32)


POND_SHORE_MAX_M = 15.0
MIN_POND_M2 = 40.0


def flatten_ponds(base_m: np.ndarray, canvas: MapCanvas, water: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give every pond (connected component of water (H,W) bool) a flat surface at its mean terrain height,
    with shores blending back into the terrain over 4 m + 2 m per metre of cut/fill (at most 15 m).

    Returns (heights (H,W) float32, pond weight (H,W) float32: 1 on the water, 0 beyond the shore)."""
    out = base_m.copy()
    weight = np.zeros(base_m.shape, np.float32)
    labels, n = ndimage.label(water)
    if n == 0:
        return out, weight
    idx = np.arange(1, n + 1)
    area_m2 = ndimage.sum_labels(np.ones_like(base_m), labels, index=idx) * canvas.m_per_px**2
    levels = ndimage.mean(base_m, labels, index=idx)
    pad = int(np.ceil(POND_SHORE_MAX_M / canvas.m_per_px))
    h, w = base_m.shape
    for k, sl in enumerate(ndimage.find_objects(labels)):
        if area_m2[k] < MIN_POND_M2:
            continue  # a puddle: stays on the ground as it is
        r0, r1 = max(sl[0].start - pad, 0), min(sl[0].stop + pad, h)
        c0, c1 = max(sl[1].start - pad, 0), min(sl[1].stop + pad, w)
        mine = labels[r0:r1, c0:c1] == k + 1
        d = ndimage.distance_transform_edt(~mine).astype(np.float32) * np.float32(canvas.m_per_px)
        z = out[r0:r1, c0:c1]
        dz = np.float32(levels[k]) - z
        t = np.clip(
            d / np.minimum(np.float32(4.0) + 2.0 * np.abs(dz), np.float32(POND_SHORE_MAX_M)), 0.0, 1.0
        )
        wk = np.where(
            d <= POND_SHORE_MAX_M, np.float32(1.0) - t * t * (np.float32(3.0) - np.float32(2.0) * t), 0.0
        )
        out[r0:r1, c0:c1] = z + wk * dz  # blends of blends: continuous where shores of two ponds overlap
        weight[r0:r1, c0:c1] = np.maximum(wk, weight[r0:r1, c0:c1])
    return out, weight


def height_grid(
    cfg: TerrainConfig,
    canvas: MapCanvas,
    seed: int,
    trails: Sequence[tuple[np.ndarray, float]] = (),
    water: np.ndarray | None = None,
) -> np.ndarray:
    """Terrain heights (H,W) float32 metres over `canvas` (north-up, map frame), trails cut in.

    Hills: fBm of wavelength hill_wavelength_m scaled to relief_m peak-to-trough (1-99 percentile), plus a
    ridged octave; ponds (water (H,W) bool, optional) flattened; trails cut/filled (carve_trails); roughness:
    bumps of std roughness_m, damped to a quarter on the trails (compacted) and none on water."""
    xs, ys = canvas.pixel_centers_map_m()
    rough = np.empty(canvas.shape, np.float32)
    block = max(64, 4_000_000 // max(1, canvas.width_px))
    for r0 in range(0, canvas.height_px, block):
        rough[r0 : r0 + block] = _roughness(cfg, xs, ys[r0 : r0 + block], seed)
    base = _hills(cfg, xs, ys, seed)
    pond = None
    if water is not None and water.any():
        base, pond = flatten_ponds(base, canvas, water)
    heights, weight = carve_trails(base, canvas, trails)
    del base
    damp = np.float32(1.0) - np.float32(0.75) * weight
    if pond is not None:
        damp *= np.float32(1.0) - pond
    heights += rough * damp
    return heights
