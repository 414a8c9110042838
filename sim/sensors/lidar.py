"""Rolling 360-degree spinning LiDAR: numba ray casting against the World's terrain and objects.

Defaults follow the Ouster OS1-128 (OS1 datasheet, rev 7): 128 channels spread uniformly over a 45 deg
vertical field of view (+-22.5 deg), 512/1024/2048 columns per revolution at 10/20 Hz, about 1-3 cm range
precision, roughly 100 m range on dark (10 %) targets.

- Beam b (0 = lowest) has elevation el_b = linspace(fov_min, fov_max, beams)[b].
- Column j fires at azimuth az_j = 2*pi*j/C, counter-clockwise from the LiDAR +x axis (LiDAR frame: x
  forward, y left, z up), at time `t_cols_s[j]` from the pose `T_map_lidar_cols[j]`. A scan taken while
  driving is therefore motion-distorted exactly as a real rolling scan is: each point is expressed in the
  LiDAR frame *at its own column's pose* and carries that column's timestamp.
- A ray returns the nearest of: the terrain (bilinear heightmap, the same interpolation as
  `World.height_at`), tree trunks (vertical finite cylinders), rocks (solid axis-aligned ellipsoids) and
  foliage (tree crowns and bushes: axis-aligned ellipsoids that are *not* solid, see below). Returns nearer
  than `min_range_m` (the blind zone) or farther than `max_range_m`, sky, and dropped returns are absent
  from the scan, never zero points.
- Range noise: Gaussian along the ray, std `range_noise_std_m`. Dropout: each return is lost with
  probability `dropout`. The `returns` hook (sim.realism.lidar_returns, `[realism.lidar_returns]`) replaces the
  constant std by one from each return's SNR, loses the returns under the detection threshold, biases surface
  returns by their incidence and mixes surfaces at depth edges within the beam footprint.

Foliage (why crowns are not solid): a beam entering a tree crown or a bush meets leaves and twigs at a random
depth, and part of the beams pass through the gaps. The standard model is Beer-Lambert extinction: the
probability that a beam travels a distance d inside foliage without a return is exp(-k d), with
k = G * Omega * LAD (projection function G ~ 0.5, clumping Omega, leaf area density LAD in m^2/m^3); see
Morsdorf et al., "Estimation of LAI and fractional cover from small footprint airborne laser scanning data
based on gap fraction", Remote Sensing of Environment 104 (2006) 50-61; for ground robots, Lalonde et al.,
"Natural terrain classification using three-dimensional ladar data for ground robot mobility", J. Field
Robotics 23(10) (2006) describe vegetation as scattered, porous returns. Each foliage ellipsoid a ray crosses
draws its own exponential depth; the ray returns at entry + depth if that lies inside the ellipsoid, else it
passes on. Independent competing exponentials give exactly the Beer-Lambert law for overlapping crowns. Scans
in vegetation are thus noisy and partly see-through, which is what makes LiDAR odometry harder there.

Wind (sim.realism.wind): with a `sway`, each crown and bush ellipsoid is cast where the wind has it at its
column's firing time, so a swaying crown is also rolling-shutter distorted; trunks, rocks and terrain are fixed.

Speed: the terrain is cast one column at a time. All beams of a column lie in one plane through the origin;
one walk along the terrain's cross-section with that plane finds every beam's first crossing (occlusion
included), which is then refined on the beam's own ray (bisection + secant), so a column costs O(samples +
beams) instead of O(beams x steps), and it stops once every beam still unfound is above a coarse bound of the
terrain ahead (sim.sensors.lidar_terrain; 18.2 -> 14.9 ms a default scan's terrain on one core). Objects: a 2D
DDA through a uniform grid of object indices, with a per-cell top height to skip cells a ray passes above.
`prange` over columns; the thread count follows numba's configuration (NUMBA_NUM_THREADS, or
`numba.set_num_threads`). The kernels are in sim.sensors.lidar_kernels and sim.sensors.lidar_terrain.
"""

from __future__ import annotations

import logging
import os
from typing import TYPE_CHECKING

import numpy as np

from sim.scenario import LidarConfig
from sim.sensors.lidar_kernels import (
    HIT_FOLIAGE,
    HIT_NONE,
    HIT_ROCK,
    HIT_TERRAIN,
    HIT_TRUNK,
    CenterGrid,
    ColumnPoses,
    Hits,
    ObjectArrays,
    RayFan,
    Sway,
    cast_scan,
)
from sim.sensors.lidar_returns import VegetationGrid, assemble_points, count_returns, vegetation_returns
from sim.sensors.lidar_terrain import TerrainGrid, terrain_bound
from sim.sensors.noise import dropout_mask
from sim.world.ground_cover import GroundVegetation
from sim.world.model import ObjectKind, World
from simimap.types import LidarModel, LidarScan

if TYPE_CHECKING:
    from sim.realism.lidar_returns import ReturnPhysics
    from sim.realism.wind import CrownSway

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_BUSH_EXTINCTION_PER_M", "DEFAULT_CROWN_EXTINCTION_PER_M", "HIT_FOLIAGE", "HIT_NONE", "HIT_ROCK",
    "HIT_TERRAIN", "HIT_TRUNK", "LidarSensor", "beam_elevations_rad", "column_azimuths_rad", "range_image",
]

# Beer-Lambert extinction coefficients k (1/m) for foliage: k = G * Omega * LAD with G = 0.5 and LAD about
# 0.8-1.5 m^2/m^3 in tree crowns (Morsdorf et al. 2006 report effective LAI 1-5 over crowns a few metres
# deep) and denser shrubs. A beam through the centre of a 3 m-radius crown (6 m of foliage) passes with
# probability exp(-0.4 * 6) ~ 9 %.
DEFAULT_CROWN_EXTINCTION_PER_M = 0.4
DEFAULT_BUSH_EXTINCTION_PER_M = 0.9

OBJ_GRID_CELL_M = 4.0  # side of the uniform object grid cells (m)


def beam_elevations_rad(cfg: LidarConfig) -> np.ndarray:
    """(beams,) elevation of each beam in radians, lowest first (uniform spacing as on the OS1-128)."""
    lo, hi = cfg.vertical_fov_deg
    if hi <= lo:
        raise ValueError(f"vertical_fov_deg must be (min, max) with min < max, got {cfg.vertical_fov_deg}")
    return np.deg2rad(np.linspace(lo, hi, cfg.beams))


def column_azimuths_rad(cfg: LidarConfig) -> np.ndarray:
    """(azimuth_steps,) azimuth of each column, counter-clockwise from the LiDAR +x axis, starting at 0."""
    return 2.0 * np.pi * np.arange(cfg.azimuth_steps) / cfg.azimuth_steps


def range_image(scan: LidarScan, model: LidarModel) -> tuple[np.ndarray, np.ndarray]:
    """Organise a scan as a (beams, azimuth_steps) range image.

    Each point lies on its column's ray in its own LiDAR frame, so the column is recovered exactly from its
    azimuth. Returns (range_m (B,C) float32, 0 where no return; valid (B,C) bool). Row 0 is the lowest beam.
    """
    rng_img = np.zeros((model.beams, model.azimuth_steps), dtype=np.float32)
    valid = np.zeros((model.beams, model.azimuth_steps), dtype=bool)
    if len(scan.ring) == 0:
        return rng_img, valid
    p = scan.points_lidar_m
    az = np.arctan2(p[:, 1], p[:, 0]) % (2.0 * np.pi)
    col = np.rint(az * model.azimuth_steps / (2.0 * np.pi)).astype(np.intp) % model.azimuth_steps
    ring = scan.ring.astype(np.intp)
    rng_img[ring, col] = np.linalg.norm(p, axis=1)
    valid[ring, col] = True
    return rng_img, valid



def center_grid(world: World, cell_m: float, sway_m: np.ndarray | None = None) -> CenterGrid:
    """CSR uniform grid of object *centres* (each object in exactly one cell) and the size bounds the
    per-column object pass needs (see CenterGrid); sway_m (K,): how far each crown can move from its centre
    (the wind), added to its horizontal reach."""
    o = world.objects
    if len(o) == 0:
        return CenterGrid(np.zeros(2, np.int64), np.zeros(0, np.int64), 0.0, 0.0, float(cell_m), 1, 1, 0.0, 0.0, 0.0,
                          0.0)
    xy = o.xy_map_m
    x0 = float(xy[:, 0].min()) - 1e-3
    y0 = float(xy[:, 1].min()) - 1e-3
    nx = max(1, int(np.ceil((float(xy[:, 0].max()) + 1e-3 - x0) / cell_m)))
    ny = max(1, int(np.ceil((float(xy[:, 1].max()) + 1e-3 - y0) / cell_m)))
    ix = np.floor((xy[:, 0] - x0) / cell_m).astype(np.int64).clip(0, nx - 1)
    iy = np.floor((xy[:, 1] - y0) / cell_m).astype(np.int64).clip(0, ny - 1)
    cell = iy * nx + ix
    items = np.argsort(cell, kind="stable").astype(np.int64)
    cell_start = np.zeros(nx * ny + 1, dtype=np.int64)
    np.cumsum(np.bincount(cell, minlength=nx * ny), out=cell_start[1:])
    trunk = (o.trunk_radius_m > 0) & (o.trunk_height_m > 0)
    crown_reach = o.crown_radius_m if sway_m is None else o.crown_radius_m + sway_m
    rh = np.concatenate([crown_reach, np.sqrt(2.0) * o.trunk_radius_m[trunk]])
    rv = np.concatenate([o.crown_half_height_m, np.sqrt(0.5) * o.trunk_height_m[trunk]])
    zc = np.concatenate([o.ground_z_m + o.crown_center_height_m,
                         (o.ground_z_m + 0.5 * o.trunk_height_m)[trunk]])
    return CenterGrid(cell_start, items, float(x0), float(y0), float(cell_m), int(nx), int(ny), float(rh.max()),
                      float(rv.max()), float(zc.min()), float(zc.max()))



def _directions(el_rad: np.ndarray, az_rad: np.ndarray) -> np.ndarray:
    """(C*B,3) unit ray directions in the LiDAR frame for (B,) beam elevations and (C,) column azimuths; ray i =
    column*B + beam."""
    cos_el, sin_el = np.cos(el_rad), np.sin(el_rad)
    return np.ascontiguousarray(np.stack(
        [np.outer(np.cos(az_rad), cos_el), np.outer(np.sin(az_rad), cos_el),
         np.broadcast_to(sin_el, (len(az_rad), len(el_rad)))], axis=-1).reshape(-1, 3))


class LidarSensor:
    """A rolling spinning LiDAR over a World (see the module docstring for geometry, noise and foliage).

    world: the terrain and objects to cast against; cfg: beams, columns, rate, ranges, noise, dropout;
    T_base_lidar: (4,4) pose of the LiDAR frame in the vehicle base frame (calibration, reported in `.model`).
    crown_extinction_per_m / bush_extinction_per_m: Beer-Lambert k of tree crowns and bushes (0 = solid).
    vegetation: the ground-vegetation layer used when cfg.ground_vegetation (None: from the world's land cover).
    true_elevations_rad: (beams,) increasing elevations the beams really have (None: the nominal table); points
    are still reported along the nominal ones (sim.realism.calibration).
    returns: the return physics (sim.realism.lidar_returns.ReturnPhysics: power, footprint, detection, noise by
    SNR, incidence bias), applied after the cast and the vegetation layer; None: exact returns, constant noise.
    sway: the wind's sway of the crowns and bushes (sim.realism.wind.CrownSway; None: a rigid scene).
    """

    def __init__(
        self,
        world: World,
        cfg: LidarConfig,
        T_base_lidar: np.ndarray,
        crown_extinction_per_m: float = DEFAULT_CROWN_EXTINCTION_PER_M,
        bush_extinction_per_m: float = DEFAULT_BUSH_EXTINCTION_PER_M,
        vegetation: GroundVegetation | None = None,
        true_elevations_rad: np.ndarray | None = None,
        returns: ReturnPhysics | None = None,
        sway: CrownSway | None = None,
    ) -> None:
        T = np.asarray(T_base_lidar, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_base_lidar must be a (4,4) homogeneous transform, got shape {T.shape}")
        # numba's OpenMP threads spin after each parallel region by default, taking a core from the physics
        # and renderer that run between scans (and from other processes): measured on 2 busy cores, a scan
        # took 97 ms with spinning and 50 ms without. Read once, when the OpenMP runtime starts (the first
        # parallel call); a value the user set is kept.
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        if crown_extinction_per_m < 0 or bush_extinction_per_m < 0:
            raise ValueError("foliage extinction coefficients must be >= 0 (0 makes foliage solid)")
        self.cfg = cfg
        self.world = world
        self._model = LidarModel(
            T_base_lidar=T.copy(), beams=cfg.beams, azimuth_steps=cfg.azimuth_steps, rate_hz=cfg.rate_hz,
            max_range_m=cfg.max_range_m, min_range_m=cfg.min_range_m,
        )
        el = beam_elevations_rad(cfg)
        az = column_azimuths_rad(cfg)
        # Unit directions in the LiDAR frame, (C*B,3), ray i = column*B + beam: a point is range * direction.
        self._dirs_flat = _directions(el, az)
        # realism hook (sim.realism.calibration): the beams are cast at their true elevations and reported along
        # the nominal ones (the believed intrinsics), so an elevation error bends the reported cloud
        if true_elevations_rad is not None:
            el = np.asarray(true_elevations_rad, dtype=np.float64)
            if el.shape != (cfg.beams,) or np.any(np.diff(el) <= 0):
                raise ValueError(f"true_elevations_rad must be ({cfg.beams},) increasing, got shape {el.shape}")
        self._dirs_cast = self._dirs_flat if true_elevations_rad is None else _directions(el, az)
        self._fan = RayFan(np.cos(el), np.sin(el), np.cos(az), np.sin(az))

        z = np.ascontiguousarray(world.height_m, dtype=np.float64)
        if z.ndim != 2 or min(z.shape) < 2:
            raise ValueError(f"world.height_m must be a (H,W) grid with H,W >= 2, got shape {z.shape}")
        c = world.canvas
        self._terrain = TerrainGrid(z, float(c.x_min_m), float(c.y_max_m), float(c.m_per_px))
        self._terrain_bound = terrain_bound(self._terrain)  # ends a column's terrain walk early (lidar_terrain)

        o = world.objects
        f8 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        if sway is None:
            self._sway = Sway(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))
            self._grid = center_grid(world, OBJ_GRID_CELL_M)
        else:
            a = np.asarray(sway.amplitude_xy_m, dtype=np.float64)
            if a.shape != (len(o), 2):
                raise ValueError(f"sway must hold one crown per object ({len(o)}), got amplitudes {a.shape}")
            self._sway = Sway(f8(a[:, 0]), f8(a[:, 1]), f8(sway.omega_rad_s), f8(sway.phase_rad))
            self._grid = center_grid(world, OBJ_GRID_CELL_M, np.hypot(a[:, 0], a[:, 1]))
        ext = np.zeros(len(o), dtype=np.float64)
        kinds = np.asarray(o.kind, dtype=np.int64)
        ext[kinds == int(ObjectKind.TREE)] = crown_extinction_per_m
        ext[kinds == int(ObjectKind.BUSH)] = bush_extinction_per_m
        self._objects = ObjectArrays(
            kinds, f8(o.xy_map_m.reshape(-1, 2)[:, 0]), f8(o.xy_map_m.reshape(-1, 2)[:, 1]),
            f8(o.ground_z_m), f8(o.trunk_radius_m), f8(o.trunk_height_m), f8(o.crown_center_height_m),
            f8(o.crown_radius_m), f8(o.crown_half_height_m), ext,
        )
        log.debug("LidarSensor: %d objects in a %dx%d object grid", len(o), self._grid.nx, self._grid.ny)
        self.returns = returns
        self.vegetation = None
        if cfg.ground_vegetation:
            self.vegetation = vegetation if vegetation is not None else GroundVegetation.of_world(world)

    @property
    def model(self) -> LidarModel:
        """Calibration and geometry (what a log stores and the odometry reads)."""
        return self._model

    def cast(self, T_map_lidar_cols: np.ndarray, foliage_seed: int = 0, t_cols_s: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact (noise-free) ray cast of one revolution.

        T_map_lidar_cols: (C,4,4) LiDAR pose per column; foliage_seed: seed of the foliage depths (each ray
        and object gets its own uniform from a splitmix64 hash of (seed, ray, object)); t_cols_s: (C,) firing
        times (s), where the crowns' sway is evaluated (None: t = 0; nothing else depends on them).
        Returns (range_m (C,B) float64, inf = no surface within max range; kind (C,B) int8, HIT_*;
        object (C,B) int32 index into world.objects, -1 for terrain/none). The tests' helpers hold a simple per-ray
        reference cast (tests/lidar_reference.py), the oracle for this one.
        """
        C, B = self.cfg.azimuth_steps, self.cfg.beams
        T = np.asarray(T_map_lidar_cols, dtype=np.float64)
        if T.shape != (C, 4, 4):
            raise ValueError(
                f"T_map_lidar_cols must have shape ({C}, 4, 4) (one pose per column), got {T.shape}")
        t = np.zeros(C) if t_cols_s is None else np.ascontiguousarray(t_cols_s, dtype=np.float64)
        if t.shape != (C,):
            raise ValueError(f"t_cols_s must have shape ({C},) (one time per column), got {t.shape}")
        poses = ColumnPoses(np.ascontiguousarray(T[:, :3, 3]), np.ascontiguousarray(T[:, :3, :3]))
        out = Hits(np.empty(C * B), np.empty(C * B, dtype=np.int8), np.empty(C * B, dtype=np.int32))
        cast_scan(poses, self._fan, np.uint64(foliage_seed), float(self.cfg.max_range_m), self._terrain,
                  self._terrain_bound, self._grid, self._objects, self._sway, t, out)
        return out.range_m.reshape(C, B), out.kind.reshape(C, B), out.obj.reshape(C, B)

    def scan(self, T_map_lidar_cols: np.ndarray, t_cols_s: np.ndarray, rng: np.random.Generator) -> LidarScan:
        """One rolling revolution.

        T_map_lidar_cols: (C,4,4) pose of the LiDAR in the map frame when column j fires (C = azimuth_steps);
        t_cols_s: (C,) increasing firing times (s); rng: all noise (range noise, dropout, foliage depths).
        Returns a LidarScan: points (N,3) in the LiDAR frame of their own column, t_point_s (N,) their
        column's time, ring (N,) beam index; ordered by column then beam; t_s = t_cols_s[-1] (end of the
        revolution).
        """
        C = self.cfg.azimuth_steps
        t = np.asarray(t_cols_s, dtype=np.float64)
        if t.shape != (C,):
            raise ValueError(f"t_cols_s must have shape ({C},) (one time per column), got {t.shape}")
        if C > 1 and np.any(np.diff(t) < 0):
            raise ValueError("t_cols_s must be non-decreasing (columns fire in order during the revolution)")
        # Random numbers are drawn in a fixed order (foliage seed, then noise and dropout per surface hit in
        # ray order), so the same Generator state gives the same scan.
        foliage_seed = int(rng.integers(0, 2**63))
        true_range, kind, obj = self.cast(T_map_lidar_cols, foliage_seed, t)
        r_flat, k_flat = true_range.reshape(-1), kind.reshape(-1)
        T = np.asarray(T_map_lidar_cols, dtype=np.float64)
        poses = ColumnPoses(np.ascontiguousarray(T[:, :3, 3]), np.ascontiguousarray(T[:, :3, :3]))
        if self.vegetation is not None:
            n_ground = int(np.count_nonzero((k_flat == HIT_TERRAIN) & np.isfinite(r_flat)))
            v = self.vegetation
            r_flat = r_flat.copy()
            layer = VegetationGrid(v.height_m, v.extinction_per_m, float(v.canvas.x_min_m), float(v.canvas.y_max_m),
                                   float(v.canvas.m_per_px))
            vegetation_returns(r_flat, k_flat, poses, self._dirs_cast, self.cfg.beams, layer, self._terrain,
                               rng.standard_exponential(n_ground))
        min_r = float(self.cfg.min_range_m)
        std, detected = self.cfg.range_noise_std_m, None
        if self.returns is not None:  # realism hook: power, footprint, detection, noise std, incidence bias
            r_flat, k_flat, std_ray, detected = self.returns.apply(
                true_range.reshape(-1), r_flat, k_flat, obj.reshape(-1), poses, self._dirs_cast, self.cfg.beams,
                self._terrain, self._objects, foliage_seed)
            ret = (k_flat != HIT_NONE) & (r_flat >= min_r)  # the returns count_returns counts, in its order
            std = std if std_ray is None else std_ray[ret]
            detected = detected[ret]
        n = count_returns(r_flat, k_flat, min_r)  # nearer: blind zone, no return
        noise = rng.standard_normal(n) * std
        lost = ~dropout_mask(n, self.cfg.dropout, rng)
        if detected is not None:
            lost |= ~detected
        pts, t_point, ring = assemble_points(
            r_flat, k_flat, min_r, float(self.cfg.max_range_m), noise, lost, self._dirs_flat, t, self.cfg.beams)
        return LidarScan(t_s=float(t[-1]), points_lidar_m=pts, t_point_s=t_point, ring=ring)
