"""Does the map agree better somewhere else? The health's wide check (issue 16 items 3-4).

The 8 probes of simimap.health look 3 m around the estimate; a filter locked on the wrong stretch of trail (a
kidnap, a bad start, a look-alike) sees a peak there too. The wide check looks further: every `every_s` it
scores the BEV (resampled to `m_per_px`) at every position within `radius_m` of the estimate, at the estimate's
yaw (one dense NCC surface, simimap.matching.ncc_dense: one FFT correlation), and keeps each surface on a grid of
map-frame offsets from the estimate. Map-frame offsets, because a displaced belief stays displaced by the same
map-frame vector while the vehicle and its odometry move on (the belief and the truth are both moved by the
same odometry); the surfaces of `window_s` are then averaged offset by offset, so that one BEV's look-alikes
(a straight trail matches itself shifted along it) average out over the changing scene, and a true place
metres away keeps beating the estimate frame after frame.

    gain = max over offsets of at least min_offset_m of mean NCC(estimate + offset)
           - max over offsets under min_offset_m of mean NCC(estimate + offset)

A positive gain means a place min_offset_m or more away has matched better over the window than the best place
near the estimate (the near peak, not the estimate itself: a filter a few metres off its peak, as a georegistration
error leaves it, is not locked on another place).
The rule that reads it is in simimap.health (`lost_wide_gain`); the best offset is also where the recovery's
search looks first (simimap.recovery).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from pydantic import Field

from simimap.config import Config
from simimap.geo import GeoRaster
from simimap.health import RouteDistance
from simimap.matching import ncc_dense
from simimap.recovery import coarser
from simimap.types import Pose2, compose_poses


class WideCheckConfig(Config):
    """Reach, rate and window of the wide check; radius 0 switches it off."""

    radius_m: float = Field(25.0, ge=0.0, le=100.0)  # the recovery's search radius (simimap.recovery)
    every_s: float = Field(0.5, gt=0.0)  # one dense surface per this long (of image updates)
    m_per_px: float = Field(0.4, gt=0.0)  # the surface's lattice (the recovery's search lattice)
    window_s: float = Field(15.0, gt=0.0)  # surfaces averaged over this long
    min_offset_m: float = Field(6.0, ge=0.0)  # twice the probes' 3 m: nearer places are the probes' business
    min_surfaces: int = Field(10, ge=1)  # fewer surfaces in the window: no gain (NaN)
    # places farther than this from the planned route are not candidates: the vehicle drives its route (the
    # recovery's corridor, simimap.recovery.RecoveryConfig); None: the whole disc
    route_corridor_m: float | None = Field(8.0, gt=0.0)


class WideCheck:
    """The window of dense NCC surfaces around the estimate, on a grid of map-frame offsets; candidates near the
    planned route only when given its `route_distance` (and cfg.route_corridor_m is set)."""

    def __init__(self, cfg: WideCheckConfig, route_distance: RouteDistance | None = None) -> None:
        self.cfg = cfg
        self._route_distance = route_distance if cfg.route_corridor_m is not None else None
        n = int(math.floor(cfg.radius_m / cfg.m_per_px))
        ij = np.arange(-n, n + 1) * cfg.m_per_px
        self._dx, self._dy = np.meshgrid(ij, ij)  # offsets (m, map frame): x along columns, y along rows
        self._n = n
        r = np.hypot(self._dx, self._dy)
        self._disc = r <= cfg.radius_m
        self._far = self._disc & (r >= cfg.min_offset_m)
        self._disc_offsets = np.column_stack([self._dx[self._disc], self._dy[self._disc]])  # (K,2) for the corridor
        self._size = 2 * n + 1
        self.reset()

    @property
    def enabled(self) -> bool:
        return self.cfg.radius_m > 0

    def reset(self) -> None:
        size = self._size
        self._surfaces: deque[tuple[float, np.ndarray]] = deque()
        self._sum = np.zeros((size, size))  # the window's sum and count of finite NCC per offset
        self._count = np.zeros((size, size), dtype=np.int64)
        self._t_last_s = -math.inf
        self._last = (math.nan, math.nan, math.nan)

    def due(self, t_s: float) -> bool:
        return self.enabled and t_s - self._t_last_s >= self.cfg.every_s

    def add(self, t_s: float, raster: GeoRaster, image: np.ndarray, observed: np.ndarray, bev_m_per_px: float,
            estimate_map: Pose2, rel: Pose2, zero_mean: bool) -> None:
        """Score `image` (vehicle-aligned, at bev_m_per_px; observed mask; its centre lies at vehicle ⊕ rel) with
        the vehicle at every offset of the grid from `estimate_map`, at the estimate's yaw."""
        self._t_last_s = float(t_s)
        centre_map = Pose2(*compose_poses(estimate_map.as_array()[None], rel)[0])
        small, seen, m = coarser(image, observed, bev_m_per_px, self.cfg.m_per_px)
        radius_px = int(math.ceil(self.cfg.radius_m / m))
        ncc, poses = ncc_dense(raster, small, seen, np.array([centre_map.x_m, centre_map.y_m]),
                               np.array([centre_map.yaw_rad]), radius_px, m, zero_mean)
        # each lattice cell (along the vehicle's axes) to its nearest map-frame offset cell; the mean where
        # several land on one, NaN where none does
        col = np.rint((poses[0, ..., 0] - centre_map.x_m) / self.cfg.m_per_px).astype(int) + self._n
        row = np.rint((poses[0, ..., 1] - centre_map.y_m) / self.cfg.m_per_px).astype(int) + self._n
        size = self._size
        inside = (col >= 0) & (col < size) & (row >= 0) & (row < size) & np.isfinite(ncc[0])
        flat = row[inside] * size + col[inside]
        total = np.bincount(flat, weights=ncc[0][inside], minlength=size * size)
        count = np.bincount(flat, minlength=size * size)
        with np.errstate(invalid="ignore", divide="ignore"):
            grid = np.where(count > 0, total / np.maximum(count, 1), np.nan).reshape(size, size)
        keep = self._disc.copy()
        if self._route_distance is not None:
            xy = self._disc_offsets + np.array([estimate_map.x_m, estimate_map.y_m])
            keep[self._disc] = self._route_distance.within(xy, self.cfg.route_corridor_m)
        keep[self._n, self._n] = True  # the estimate itself is always scored
        grid[~keep] = np.nan
        self._push(float(t_s), grid)
        self._last = self._best()

    def gain(self, t_s: float) -> tuple[float, float, float]:
        """(gain, dx_m, dy_m) of the window that ended with the last surface: the best far offset's mean NCC less
        the near peak's, and that offset (map frame). NaN with fewer than min_surfaces surfaces in the window, or
        when the last surface is older than window_s (no image updates since)."""
        return self._last if t_s - self._t_last_s <= self.cfg.window_s else (math.nan, math.nan, math.nan)

    def _push(self, t_s: float, grid: np.ndarray) -> None:
        finite = np.isfinite(grid)
        self._surfaces.append((t_s, grid))
        self._sum += np.where(finite, grid, 0.0)
        self._count += finite
        while self._surfaces[0][0] < t_s - self.cfg.window_s:
            _, old = self._surfaces.popleft()
            gone = np.isfinite(old)
            self._sum -= np.where(gone, old, 0.0)
            self._count -= gone

    def _best(self) -> tuple[float, float, float]:
        if len(self._surfaces) < self.cfg.min_surfaces:
            return math.nan, math.nan, math.nan
        enough = self._count >= self.cfg.min_surfaces
        mean = np.where(enough, self._sum / np.maximum(self._count, 1), np.nan)
        near = np.where(self._disc & ~self._far & enough, mean, -np.inf)
        far = np.where(self._far & enough, mean, -np.inf)
        k = int(np.argmax(far))
        here = float(near.max())
        if not math.isfinite(here) or not math.isfinite(far.flat[k]):
            return math.nan, math.nan, math.nan
        return float(far.flat[k] - here), float(self._dx.flat[k]), float(self._dy.flat[k])
