"""The covariance a matching method states for its position (issue 16 item 5): what the particle cloud knows,
plus the two errors the cloud cannot see.

- The match's own uncertainty (a Laplace approximation of the NCC surface, as correlative scan matching rates
  its match from the cost surface around the optimum: Olson, ICRA 2009). Consecutive BEVs overlap by ~99 %, so
  the filter counts the same evidence a hundred times and its cloud shrinks far below what one view of the map
  tells. The NCC at the estimate and at the 8 probes `probe_offset_m` around it (the health's evidence,
  simimap.health.probe_poses; their means over `window_s`) are fitted by a quadratic
  NCC(d) = c + g.d - 1/2 d' H d (d in the vehicle frame), and the match's covariance is T H^-1 with
  `match_temperature` T (NCC units: the likelihood exp(NCC / T)). A direction in which the surface does not
  fall within the probes (H <= T / offset^2: a straight trail seen along its length) gets offset^2: the probes
  say no more than that. No probes in the window: offset^2 in every direction.
- The map's stated georegistration error (its CE90, `GeoRaster.ce90_m`), per axis: a method that matches the
  map exactly carries it.

The belief itself is untouched: the filter, its health rules and path matching keep the cloud's covariance.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from pydantic import Field

from simimap.config import Config
from simimap.geo import ce90_variance_m2
from simimap.types import Pose2


class UncertaintyConfig(Config):
    """How the stated covariance adds the match's own uncertainty (0: the cloud and the map's error alone)."""

    match_temperature: float = Field(0.0, ge=0.0, le=10.0)  # T of the Laplace approximation (NCC units)
    window_s: float = Field(5.0, gt=0.0)  # the probes' NCC averaged over this window


def _design(offset_m: float) -> np.ndarray:
    """Least-squares map from (centre, 8 probes) NCC to (c, gx, gy, Hxx, Hxy, Hyy), vehicle frame."""
    a = np.arange(8) * (np.pi / 4.0)
    d = np.vstack([[0.0, 0.0], offset_m * np.column_stack([np.cos(a), np.sin(a)])])
    x, y = d[:, 0], d[:, 1]
    rows = np.column_stack([np.ones(9), x, y, -0.5 * x * x, -x * y, -0.5 * y * y])
    return np.linalg.pinv(rows)


def laplace_covariance(ncc_centre: float, ncc_probes: np.ndarray, offset_m: float, temperature: float) -> np.ndarray:
    """(2,2) vehicle-frame covariance T H^-1 of the quadratic through the NCC at the estimate and its 8 probes
    (probe_poses order: forward, then every 45 deg counter-clockwise), each direction's curvature floored at
    T / offset_m^2."""
    c, gx, gy, hxx, hxy, hyy = _design(offset_m) @ np.concatenate([[ncc_centre], ncc_probes])
    lam, vec = np.linalg.eigh(np.array([[hxx, hxy], [hxy, hyy]]))
    lam = np.maximum(lam, temperature / offset_m**2)
    return temperature * (vec / lam) @ vec.T


class StatedCovariance:
    """Per run: keeps the window of probe NCCs and states each frame's (3,3) covariance."""

    def __init__(self, cfg: UncertaintyConfig, probe_offset_m: float, map_ce90_m: float | None) -> None:
        self.cfg = cfg
        self.offset_m = probe_offset_m
        self.map_var_m2 = ce90_variance_m2(map_ce90_m)
        self._window: deque[tuple[float, np.ndarray]] = deque()

    def reset(self) -> None:
        self._window.clear()

    def add_match(self, t_s: float, ncc_est: float, ncc_probes: np.ndarray) -> None:
        if self.cfg.match_temperature > 0 and len(ncc_probes) == 8 and math.isfinite(ncc_est):
            self._window.append((float(t_s), np.concatenate([[ncc_est], ncc_probes])))

    def match_covariance(self, t_s: float, yaw_rad: float) -> np.ndarray:
        """(2,2) map-frame covariance of the match over the window ending at t_s."""
        while self._window and self._window[0][0] < t_s - self.cfg.window_s:
            self._window.popleft()
        if not self._window:
            return self.offset_m**2 * np.eye(2)
        mean = np.mean([v for _, v in self._window], axis=0)
        body = laplace_covariance(mean[0], mean[1:], self.offset_m, self.cfg.match_temperature)
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        rot = np.array([[c, -s], [s, c]])
        return rot @ body @ rot.T

    def __call__(self, t_s: float, pose: Pose2, cloud_cov: np.ndarray) -> np.ndarray:
        """The stated (3,3) covariance of (x_m, y_m, yaw_rad): the cloud's, plus the match's and the map's."""
        stated = np.array(cloud_cov, dtype=np.float64, copy=True)
        stated[:2, :2] += self.map_var_m2 * np.eye(2)
        if self.cfg.match_temperature > 0 and self.offset_m > 0:
            stated[:2, :2] += self.match_covariance(t_s, pose.yaw_rad)
        return stated
