"""The covariance a matching method states for its position (issue 16 item 5): what the particle cloud knows,
plus the two errors the cloud cannot see.

- The match's own uncertainty: a Laplace approximation of the NCC surface, as correlative scan matching rates its
  match from the cost surface around the optimum (Olson, ICRA 2009). Consecutive BEVs overlap by ~99 %, so the
  filter counts the same evidence a hundred times and its cloud shrinks far below what one view of the map
  tells. The health's evidence holds the peak's curvature H (simimap.health.peak_curvature: a quadratic through
  the NCC at the estimate and at its 8 probes, window means); the match's covariance is T H^-1 for the
  likelihood exp(NCC / T) (`match_temperature`, NCC units; each method's own, chosen on tuning worlds). A
  direction in which the surface does not fall within the probes (H <= T / offset^2: a straight trail seen along
  its length) gets offset^2, all the probes can say; so does every direction when the window holds no probes.
- The map's stated georegistration error (its CE90, `GeoRaster.ce90_m`), per axis: a method that matches the
  map exactly carries it.

The belief itself is untouched: the filter, its health rules and path matching keep the cloud's covariance.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from simimap.config import Config
from simimap.health import HealthEvidence
from simimap.types import Pose2


class UncertaintyConfig(Config):
    """How the stated covariance adds the match's own uncertainty (T = 0: the cloud and the map's error alone)."""

    # T of the Laplace approximation (NCC units); None: the method's own (MATCH_TEMPERATURE below)
    match_temperature: float | None = Field(None, ge=0.0, le=10.0)


# Each method's T, chosen on the tuning worlds (session 15: 60000, 60001, 60004, 60005 replayed with the session-14
# defaults, the diverged runs left out) with benchmarks/covariance_calibration.py --skip-diverged --choose: the
# pooled 95 % ellipse coverage nearest 0.95 is at 0.015 for both methods (SimiMapPose 0.949, ColorMapPose 0.950;
# session 8's 0.01 and 0.0001, chosen with path matching on past estimates, gave 0.937 and 0.903), never on the
# default scene. One value for both is what the runs chose, not a rule: the NCC spaces differ.
MATCH_TEMPERATURE = {"simimappose": 0.015, "colormappose": 0.015}


def match_covariance(ev: HealthEvidence, yaw_rad: float, temperature: float, offset_m: float) -> np.ndarray:
    """(2,2) map-frame covariance T H^-1 of the match from the evidence's peak curvature (vehicle frame), each
    direction's curvature floored at T / offset_m^2 (no curvature measured: offset_m^2 in every direction)."""
    h = np.array([[ev.curvature_xx_per_m2, ev.curvature_xy_per_m2], [ev.curvature_xy_per_m2, ev.curvature_yy_per_m2]])
    if not np.isfinite(h).all():
        return offset_m**2 * np.eye(2)
    lam, vec = np.linalg.eigh(h)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    vec = np.array([[c, -s], [s, c]]) @ vec  # the eigenvectors into the map frame
    return temperature * (vec / np.maximum(lam, temperature / offset_m**2)) @ vec.T


def stated_covariance(cloud_cov: np.ndarray, ev: HealthEvidence, pose: Pose2, temperature: float,
                      probe_offset_m: float, map_var_m2: float) -> np.ndarray:
    """The stated (3,3) covariance of (x_m, y_m, yaw_rad): the cloud's, plus the map's stated error (per-axis
    variance map_var_m2) and, with a temperature > 0 and probes, the match's."""
    stated = np.array(cloud_cov, dtype=np.float64, copy=True)
    stated[:2, :2] += map_var_m2 * np.eye(2)
    if temperature > 0 and probe_offset_m > 0:
        stated[:2, :2] += match_covariance(ev, pose.yaw_rad, temperature, probe_offset_m)
    return stated
