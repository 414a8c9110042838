"""Start consistency: is the estimate where the start and the odometry since then allow it to be?

A map misregistered beyond its stated accuracy (an offset of metres, a stale map georeferenced by hand) is
followed by the filter as consistently as a true map: every frame's own evidence (NCC peak, particle spread,
filter-vs-odometry motion over seconds) looks healthy. The only absolute reference a localizer without GNSS
has is its start: the first estimate, which the start fix or the prior placed, with the spread the filter was
told (`ParticleFilterConfig.init_radius_m`). The odometry carries that start forward:

    reckoned(t) = start_xy + R(dpsi) (odom_xy(t) - odom_xy(start))

with dpsi the heading of the estimate less the odometry's, averaged over `window_s` (the start's heading is
known only to a few degrees, so the rotation comes from the estimate; averaging keeps its frame-to-frame jitter,
a degree times hundreds of metres, out). An estimate further from `reckoned` than the start's radius, the map's
stated CE90 and the odometry's drift allow is not where this drive can be: "lost" (`HealthConfig.lost_start_excess_m`).

What it cannot see: a map rotated about the start (the averaged heading follows the map; a start 1.5 deg off
would look the same) and anything within the allowance, which grows with the distance driven.
A global search that re-seeds the filter re-anchors it at the new estimate; a kidnap test's displacement of the
belief moves it with the belief; a path-matching correction leaves it where it is (the correction is evidence).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from simimap.path_matching import PathCorrection
from simimap.types import Pose2, wrap_angle


class StartCheck:
    """Distance (m) of each estimate from where the start and the odometry since then put the vehicle."""

    def __init__(self, window_s: float, allowance_m: float = 0.0, drift_fraction: float = 0.0) -> None:
        """`allowance_m`: the start's radius plus the map's stated CE90 (m); `drift_fraction`: the odometry's drift
        per metre of drift distance (HealthConfig.odometry_drift_fraction). Together the allowance of excess_m."""
        self.window_s = float(window_s)
        self.allowance_m = float(allowance_m)
        self.drift_fraction = float(drift_fraction)
        self._start: tuple[Pose2, Pose2] | None = None  # (estimate, odometry pose) at the anchor
        self._heading: deque[tuple[float, float, float]] = deque()  # (t_s, cos, sin) of estimate - odometry yaw

    def disagreement_m(self, t_s: float, pose_map: Pose2, odom_pose: Pose2) -> float:
        """|estimate - reckoned| for this frame's estimate (map frame) and odometry pose (odometry frame); 0 on the
        frame that anchors (the first, or the first after `reanchor`)."""
        if self._start is None:
            self._start = (pose_map, odom_pose)
        d = wrap_angle(pose_map.yaw_rad - odom_pose.yaw_rad)
        self._heading.append((float(t_s), math.cos(d), math.sin(d)))
        while self._heading and self._heading[0][0] < t_s - self.window_s:
            self._heading.popleft()
        c, s = np.mean([(c, s) for _, c, s in self._heading], axis=0)
        dpsi = math.atan2(s, c)
        start, odom0 = self._start
        ux, uy = odom_pose.x_m - odom0.x_m, odom_pose.y_m - odom0.y_m
        rx = start.x_m + math.cos(dpsi) * ux - math.sin(dpsi) * uy
        ry = start.y_m + math.sin(dpsi) * ux + math.cos(dpsi) * uy
        return math.hypot(pose_map.x_m - rx, pose_map.y_m - ry)

    def excess_m(self, disagreement_m: float, drift_distance_m: float) -> float:
        """The disagreement less the allowance: allowance_m + drift_fraction x the drift distance (m)."""
        return disagreement_m - self.allowance_m - self.drift_fraction * drift_distance_m

    def reanchor(self) -> None:
        """Start again from the next frame's estimate (a global search re-seeded the filter)."""
        self._start = None
        self._heading.clear()

    def displace(self, move: PathCorrection) -> None:
        """Move the anchor with the belief (a kidnap test displaces everything the method believes)."""
        if self._start is not None:
            self._start = (move.apply_to_pose(self._start[0]), self._start[1])
        c, s = math.cos(move.dyaw_rad), math.sin(move.dyaw_rad)
        self._heading = deque((t, c * hc - s * hs, s * hc + c * hs) for t, hc, hs in self._heading)
