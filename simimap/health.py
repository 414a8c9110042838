"""A matching method's health (ok / degraded / lost per frame) from its own evidence (issue 16 item 3).

Health never reads the truth or a scenario's faults: only what the localizer itself computed. Two stages, so that
thresholds can be chosen offline on recorded evidence (the results' `estimate_health.csv`):

1. `HealthEvidence` (per frame, made by `EvidenceTracker`): the particle spread, the filter's effective particle
   count, the NCC at the estimate against the best particle's and against poses displaced from the estimate by
   a few metres (peak sharpness and uniqueness), the BEV's observed fraction, the time since the last image
   update, the disagreement between the filter's motion and the odometry's over a window (a filter walking away
   from the odometry) and the path-matching corrections of that window, and the estimate's distance from where
   the start and the odometry since then put the vehicle (`simimap.start_check`: a map misregistered beyond its
   stated accuracy). Per-frame NCC values are noisy, so the rules read their means over
   `HealthConfig.match_window_s`.
2. `raw_health(evidence, cfg)`: the worst level any rule gives this frame, with the rule's name; then
   `HealthStateMachine` adds hysteresis: a worse level is taken at once; DEGRADED clears to OK after
   `clear_s` of OK evidence; LOST stays LOST until the evidence has been OK for `recover_s`; DEGRADED evidence
   over `lost_after_degraded_m` of driving without a break is LOST (the filter coasts on the odometry, whose
   drift grows with distance, not with time; a metre the odometry itself calls not OK counts
   `degraded_odom_distance_factor` metres).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from simimap.config import Config
from simimap.path_matching import PathCorrection, densify_polyline
from simimap.start_check import StartCheck
from simimap.types import Health, Pose2

_RANK = {Health.OK: 0, Health.DEGRADED: 1, Health.LOST: 2}


class HealthConfig(Config):
    """Thresholds of the health rules and the windows of their evidence. A threshold of None switches its rule
    off. The spread rules (particle_filter.ParticleFilterConfig degraded_std_m / lost_std_m) and the no-image
    timer (MethodConfig.lost_after_s) keep their own keys. The defaults were chosen on four 60 s cuts of the fault
    suite (clean, lidar-dropout, frame-drop, map-offset; benchmarks/health_thresholds.py) with the filter before
    session 6's tuning: few runs, so treat them as a starting point, and re-choose them on the whole suite. The
    route rule's thresholds are derived from the route's stated error, not chosen on runs (see its comment)."""

    # -- evidence --
    # NCC probes: the estimate displaced by probe_offset_m forward, back, left, right and diagonally (8 poses),
    # scored against the BEV each frame with an image update (the peak's sharpness and uniqueness); 0 = no probes
    probe_offset_m: float = Field(3.0, ge=0.0, le=50.0)
    match_window_s: float = Field(5.0, gt=0.0)  # NCC and N_eff evidence averaged over this window
    motion_window_s: float = Field(15.0, gt=0.0)  # filter-vs-odometry motion and path corrections over this window
    # -- rules (each DEGRADED or LOST when its windowed evidence crosses the threshold) --
    # peak contrast: mean over the window of NCC(estimate) - mean NCC(probes); a flat correlation surface (no
    # road structure, or a BEV that matches everywhere alike) says nothing about where the vehicle is
    degraded_min_contrast: float | None = 0.01
    # peak uniqueness: mean of NCC(estimate) - max NCC(probes); negative: a pose metres away matches better
    degraded_min_uniqueness: float | None = -0.05
    # the estimate's NCC below the best particle's by more than this (window mean): the cloud is split
    degraded_max_ncc_deficit: float | None = 0.1
    # effective particle count over N (window mean, before resampling): a few particles carry all the weight
    degraded_min_neff_fraction: float | None = None
    # the BEV's observed fraction (window mean): too little of the ground seen to match
    degraded_min_observed: float | None = 0.05
    # the filter walking away from the odometry: |filter displacement - odometry displacement| over
    # motion_window_s, less odom_spread_k times the filter's own spread at the window's start (m). A filter that
    # converges from a wide start moves by up to a few of its sigmas; one that moves further, or while it claims
    # to be sure, is following something other than the odometry (another trail, a wrong map)
    odom_spread_k: float = Field(3.0, ge=0.0)
    # the spread that allowance scales: the covariance the method states ("stated": the cloud plus the match's and
    # the map's uncertainty, simimap.uncertainty; of the frame before) or the particle cloud's alone ("cloud": it
    # counts the same evidence a hundred times, so a converging filter looked like one walking away). Chosen on
    # tuning world 60000 (session 8: SimiMapPose LOST on 78 % of its frames, none over 5 m off, with "cloud"; 0 %
    # with "stated"); on the default winter drive ColorMapPose's 373 false LOST frames go, SimiMapPose's LOSTs
    # (precision 1.00, recall 0.60) stay
    odom_spread_source: Literal["cloud", "stated"] = "stated"
    degraded_odom_disagree_m: float | None = 2.0
    lost_odom_disagree_m: float | None = 3.5
    # path-matching corrections that keep being large: the second-largest translation among the corrections of
    # motion_window_s (m; a size reached twice). One large correction is a fix; repeated ones, a fight with the map
    degraded_path_corr_m: float | None = 2.0
    lost_path_corr_m: float | None = 5.0
    # the estimate's distance to the planned route (window mean, m): the vehicle drives its route, so an estimate
    # far from it is somewhere else. The field route lies 1.26 m RMS, 3.1 m at most, off the trail's centreline
    # (sim.realism.route; scenes/README.md) and a trail is about 3 m wide: a vehicle on its trail is within about
    # 4.6 m of the route, so an estimate over 8 m from it is more than 3.4 m off, one over 10 m more than 5 m off
    # (the "lost" of the scoring). None (or a run without a route) switches the rule off. A vehicle sent off its
    # route on purpose needs this rule off.
    degraded_route_distance_m: float | None = 8.0
    lost_route_distance_m: float | None = 10.0
    # the wide check (simimap.wide_check): a place 6-25 m from the estimate, near the route, has matched better
    # than the best place near the estimate by this much NCC, on average over 15 s: the filter is locked on the
    # wrong place. Chosen on tuning world 60000 (session 9; SimiMapPose, recorded with the rule off): on the
    # clean drive the gain reached 0.085 at most; after 20 m kidnaps east and north it passed 0.1 within 7.4 and
    # 6.6 s, pointing within 2.2 m of the truth; on 60001 (clean at most 0.023) within 14.1 s. One threshold for
    # both methods: ColorMapPose's clean gain stayed under 0.063; its kidnaps passed 0.1 on 60001 east only
    lost_wide_gain: float | None = 0.1
    # the odometry's own health (a gap, rejected ICP, IMU only): DEGRADED for this long after it last said not OK
    degraded_after_odom_fault_s: float | None = 3.0
    # a gap between frames longer than this (s; dropped frames, a hung driver): LOST, the pose is not known
    # until the matching has found the map again for recover_s
    lost_frame_gap_s: float | None = 2.0
    # -- hysteresis --
    clear_s: float = Field(1.0, ge=0.0)  # DEGRADED -> OK after the evidence has been OK this long
    recover_s: float = Field(20.0, ge=0.0)  # LOST -> OK only after the evidence has been OK this long
    # DEGRADED evidence (weak, absent or contradicting map evidence) without a break over this much driving (m,
    # the odometry's path) is LOST. The filter then coasts on the odometry, which drifts up to 1 % of distance in
    # the field (issue 12's band: 0.3-1.0 %): 3 m over 300 m, on top of the ~2 m a clean match carries (the
    # default route's ATE), past the 5 m that "lost" means. Derived from the drift band, not chosen on runs; it
    # replaces a 6 s timer (chosen on runs) that called 44 % of a clean summer drive LOST (session 8)
    lost_after_degraded_m: float | None = Field(300.0, gt=0.0)
    # a metre driven on frames the odometry itself calls not OK (a half-blocked scan, no IMU samples, a rejected
    # ICP) counts this many metres towards lost_after_degraded_m: the odometry states those increments with this
    # many times its nominal std (OdometryConfig.degraded_sigma_factor), so it may drift this many times faster,
    # and the 3 m allowance above comes after 300 / 5 = 60 m. Derived from the odometry's stated std, not chosen
    # on runs
    degraded_odom_distance_factor: float = Field(5.0, ge=1.0)
    # start consistency (simimap.start_check): the estimate further from where the start and the odometry put the
    # vehicle than the start's radius (ParticleFilterConfig.init_radius_m), the map's stated CE90 and
    # odometry_drift_fraction of the drift distance allow, by more than this (m): LOST. The only rule that sees a
    # map misregistered beyond its stated accuracy. Chosen on the fault suite and tuning worlds 60004 / 60005
    # (session 14, benchmarks/health_thresholds.py): the estimate's heading offset from the odometry averaged over
    # start_heading_window_s (10 s let the heading's jitter through, 30 s, 60 s and the whole drive scored alike);
    # margins of 0, 1 and 2 m scored alike (3 m lost ColorMapPose's map-offset frames): 1 m, the middle
    lost_start_excess_m: float | None = 1.0
    start_heading_window_s: float = Field(30.0, gt=0.0)
    # the odometry's drift per metre at the field band's upper end (issue 12: 0.3-1.0 %); lost_after_degraded_m is
    # the same band's 3 m over 300 m
    odometry_drift_fraction: float = Field(0.01, ge=0.0, le=1.0)


@dataclass(frozen=True)
class HealthEvidence:
    """One frame's evidence (NaN: not measured this frame or window). NCC values are those of the method's
    matcher (zero-mean NCC by default), in [-1, 1]."""

    t_s: float
    std_m: float  # 1-sigma position spread of the particles (largest eigenvalue of the xy covariance)
    since_image_s: float  # time since the last informative image update
    n_eff_fraction: float  # window mean of N_eff / N before resampling
    ncc_est: float  # window mean NCC at the estimate
    ncc_deficit: float  # window mean of max particle NCC - NCC at the estimate
    contrast: float  # window mean of NCC(estimate) - mean NCC(probes)
    uniqueness: float  # window mean of NCC(estimate) - max NCC(probes)
    observed_fraction: float  # window mean of the BEV's observed fraction
    # filter vs odometry displacement over motion_window_s, path-matching corrections excluded (they have their rule)
    odom_disagree_m: float
    odom_excess_m: float  # odom_disagree_m less odom_spread_k x the spread at the window's start
    path_corr_m: float  # second-largest path-matching translation of motion_window_s (0: fewer than two)
    since_odom_fault_s: float = math.inf  # time since the odometry last reported not OK (inf: never)
    frame_gap_s: float = 0.0  # time since the previous frame
    route_distance_m: float = math.nan  # window mean of the estimate's distance to the planned route
    # the NCC peak's curvature (NCC per m^2; vehicle frame, x forward, y left): minus the Hessian of the quadratic
    # through the window means of the NCC at the estimate and at its 8 probes (`peak_curvature`); NaN: no probes
    curvature_xx_per_m2: float = math.nan
    curvature_xy_per_m2: float = math.nan
    curvature_yy_per_m2: float = math.nan
    odom_distance_m: float = math.nan  # the odometry's path length since the start (m; NaN: no odometry yet)
    # the same, each metre of a frame the odometry called not OK counted degraded_odom_distance_factor times: the
    # drift the odometry may have gathered, in metres of healthy driving (lost_after_degraded_m reads this)
    drift_distance_m: float = math.nan
    # the wide check (simimap.wide_check): the best far place's window-mean NCC less the best near place's, and
    # the far place's map-frame offset from the estimate (m); NaN: no check this window
    wide_gain: float = math.nan
    wide_dx_m: float = math.nan
    wide_dy_m: float = math.nan
    # start consistency (simimap.start_check): the estimate's distance from where the start and the odometry put
    # it, and that less the allowance (start radius + map CE90 + drift); NaN: no odometry yet
    start_disagree_m: float = math.nan
    start_excess_m: float = math.nan

    def as_row(self) -> dict[str, float]:
        return dataclasses.asdict(self)


EVIDENCE_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(HealthEvidence))


class RouteDistance:
    """Distance (m) from map-frame positions to the planned route (N,2), through the route resampled every
    step_m (so at most step_m / 2 too long); NaN without a route."""

    def __init__(self, route_xy_map_m: np.ndarray, step_m: float = 0.5) -> None:
        xy = np.asarray(route_xy_map_m, float).reshape(-1, 2)
        dense = np.vstack([densify_polyline(xy, step_m), xy[-1:]])  # the route's end too
        self._tree = cKDTree(dense) if len(dense) else None

    def __call__(self, pose: Pose2) -> float:
        return float(self.of_xy(np.array([[pose.x_m, pose.y_m]]))[0])

    def of_xy(self, xy_map_m: np.ndarray) -> np.ndarray:
        """(N,) distances of the positions (N,2)."""
        xy = np.asarray(xy_map_m, float).reshape(-1, 2)
        if self._tree is None:
            return np.full(len(xy), math.nan)
        return self._tree.query(xy)[0]

    def within(self, xy_map_m: np.ndarray, limit_m: float) -> np.ndarray:
        """(N,) bool: which positions (N,2) lie within limit_m of the route (none without a route); faster than
        comparing of_xy, since the search stops at limit_m."""
        xy = np.asarray(xy_map_m, float).reshape(-1, 2)
        if self._tree is None:
            return np.zeros(len(xy), dtype=bool)
        return self._tree.query(xy, distance_upper_bound=limit_m)[0] <= limit_m


PROBE_ANGLES_RAD = np.arange(8) * (np.pi / 4.0)  # the probes' directions from the heading: forward, then every 45 deg


def largest_std_m(cov: np.ndarray) -> float:
    """The largest 1-sigma position spread (m) of a covariance whose top-left 2x2 block is x, y."""
    return float(np.sqrt(max(np.linalg.eigvalsh(np.asarray(cov)[:2, :2]).max(), 0.0)))


def probe_poses(pose: Pose2, offset_m: float) -> np.ndarray:
    """(8,3) map-frame poses: `pose` displaced by offset_m along its heading, across it and diagonally (the
    diagonals at offset_m too), same yaw."""
    a = pose.yaw_rad + PROBE_ANGLES_RAD
    return np.column_stack([pose.x_m + offset_m * np.cos(a), pose.y_m + offset_m * np.sin(a), np.full(8, pose.yaw_rad)])


@lru_cache(maxsize=8)
def _curvature_fit(offset_m: float) -> np.ndarray:
    """Least-squares map from the NCC at (estimate, 8 probes) to (c, gx, gy, hxx, hxy, hyy) of
    NCC(d) = c + g.d - 1/2 d' H d, d in the vehicle frame (probe_poses' order); one per offset, computed once."""
    d = np.vstack([[0.0, 0.0], offset_m * np.column_stack([np.cos(PROBE_ANGLES_RAD), np.sin(PROBE_ANGLES_RAD)])])
    x, y = d[:, 0], d[:, 1]
    fit = np.linalg.pinv(np.column_stack([np.ones(9), x, y, -0.5 * x * x, -x * y, -0.5 * y * y]))
    fit.flags.writeable = False  # shared by every caller of the cache
    return fit


def peak_curvature(ncc_est: float, ncc_probes: np.ndarray, offset_m: float) -> tuple[float, float, float]:
    """(hxx, hxy, hyy), NCC per m^2: the curvature of the NCC surface at the estimate from its value there and
    at the 8 probes offset_m around it (a quadratic fitted by least squares; positive: the NCC falls away)."""
    *_, hxx, hxy, hyy = _curvature_fit(offset_m) @ np.concatenate([[ncc_est], ncc_probes])
    return float(hxx), float(hxy), float(hyy)


@dataclass(frozen=True)
class MatchEvidence:
    """What one image update tells: the particles' NCC (N,), N_eff / N before resampling, the NCC at the
    estimate and at its probes (8,) (empty without probes), and the BEV's observed fraction."""

    ncc_particles: np.ndarray
    n_eff_fraction: float
    ncc_est: float
    ncc_probes: np.ndarray
    observed_fraction: float


def _window_mean(items: deque[tuple[float, float]]) -> float:
    vals = [v for _, v in items if math.isfinite(v)]
    return float(np.mean(vals)) if vals else math.nan


def _trim(items: deque, t_min_s: float) -> None:
    while items and items[0][0] < t_min_s:
        items.popleft()


class EvidenceTracker:
    """Keeps the windows of evidence of one run and makes each frame's `HealthEvidence`."""

    def __init__(self, cfg: HealthConfig, start_allowance_m: float | None = None) -> None:
        """`start_allowance_m`: the start's radius plus the map's stated CE90 (m), the fixed part of the start
        check's allowance (None: no start check)."""
        self.cfg = cfg
        self.start_allowance_m = start_allowance_m
        self.reset()

    def reset(self) -> None:
        self._start = StartCheck(self.cfg.start_heading_window_s, self.start_allowance_m or 0.0,
                                 self.cfg.odometry_drift_fraction)
        self._match: dict[str, deque[tuple[float, float]]] = {
            k: deque() for k in ("n_eff", "ncc_est", "deficit", "contrast", "uniqueness", "observed", "route")
        }
        self._probes: deque[tuple[float, np.ndarray]] = deque()  # (t_s, NCC at the estimate and its 8 probes)
        self._motion: deque[tuple[float, Pose2, Pose2, float]] = deque()  # (t_s, estimate, odometry pose, std_m)
        self._corr: deque[tuple[float, float]] = deque()
        self._t_prev_s: float | None = None
        self._t_odom_fault_s = -math.inf
        self._odom_last: Pose2 | None = None
        self._odom_distance_m = math.nan
        self._drift_distance_m = math.nan

    def add_match(self, t_s: float, m: MatchEvidence) -> None:
        """Record an image update's evidence at t_s."""
        probes = np.asarray(m.ncc_probes, dtype=np.float64)
        best = float(np.max(m.ncc_particles)) if len(m.ncc_particles) else math.nan
        values = {
            "n_eff": m.n_eff_fraction,
            "ncc_est": m.ncc_est,
            "deficit": best - m.ncc_est,
            "contrast": m.ncc_est - float(np.mean(probes)) if len(probes) else math.nan,
            "uniqueness": m.ncc_est - float(np.max(probes)) if len(probes) else math.nan,
            "observed": m.observed_fraction,
        }
        for k, v in values.items():
            self._match[k].append((float(t_s), float(v)))
        if len(probes) == 8 and math.isfinite(m.ncc_est):
            self._probes.append((float(t_s), np.concatenate([[m.ncc_est], probes])))

    def add_observed(self, t_s: float, observed_fraction: float) -> None:
        """A BEV too sparse for an image update still counts towards the observed fraction."""
        self._match["observed"].append((float(t_s), float(observed_fraction)))

    def add_correction(self, t_s: float, corr: PathCorrection) -> None:
        """A path-matching correction applied at t_s: its size counts for the path rule, and the window's earlier
        estimates move with it, so that the filter-vs-odometry disagreement measures the filter's own walk."""
        self._corr.append((float(t_s), float(np.hypot(*corr.t_xy_m))))
        self._move_motion(corr)  # the start stays: a correction is evidence against it, not a move of it

    def displace(self, move: PathCorrection) -> None:
        """A kidnap test's displaced belief: the window's earlier estimates and the start move with it."""
        self._move_motion(move)
        self._start.displace(move)

    def _move_motion(self, move: PathCorrection) -> None:
        self._motion = deque((t, move.apply_to_pose(est), odo, std) for t, est, odo, std in self._motion)

    def restart_motion(self) -> None:
        """Forget the window's estimates and the start (the filter was re-seeded: its motion starts again from
        there)."""
        self._motion.clear()
        self._start.reanchor()

    def evidence(self, t_s: float, pose: Pose2, cov: np.ndarray, odom_pose: Pose2 | None,
                 since_image_s: float, odom_health: Health = Health.OK,
                 route_distance_m: float = math.nan, stated_std_m: float = math.nan,
                 wide: tuple[float, float, float] = (math.nan,) * 3) -> HealthEvidence:
        """This frame's evidence, given the estimate `pose` with its (3,3) cloud covariance, the odometry-frame
        pose, the odometry's own health, the estimate's distance to the planned route (NaN: no route), the
        spread the method stated the frame before (odom_spread_source "stated"; NaN: none yet, the cloud's) and
        the wide check's (gain, dx_m, dy_m) (simimap.wide_check.WideCheck.gain)."""
        cfg = self.cfg
        self._match["route"].append((float(t_s), float(route_distance_m)))
        gap = 0.0 if self._t_prev_s is None else float(t_s) - self._t_prev_s
        self._t_prev_s = float(t_s)
        if odom_health is not Health.OK:
            self._t_odom_fault_s = float(t_s)
        for items in (*self._match.values(), self._probes):
            _trim(items, t_s - cfg.match_window_s)
        curvature = (math.nan,) * 3
        if self._probes:
            mean = np.mean([v for _, v in self._probes], axis=0)
            curvature = peak_curvature(mean[0], mean[1:], cfg.probe_offset_m)
        _trim(self._corr, t_s - cfg.motion_window_s)
        std = largest_std_m(cov)
        disagree = excess = start_disagree = start_excess = math.nan
        if odom_pose is not None:
            if self._odom_last is None:
                self._odom_distance_m = self._drift_distance_m = 0.0
            else:
                step_m = math.hypot(odom_pose.x_m - self._odom_last.x_m, odom_pose.y_m - self._odom_last.y_m)
                self._odom_distance_m += step_m
                self._drift_distance_m += step_m * (1.0 if odom_health is Health.OK
                                                    else cfg.degraded_odom_distance_factor)
            self._odom_last = odom_pose
            allow = stated_std_m if cfg.odom_spread_source == "stated" and math.isfinite(stated_std_m) else std
            self._motion.append((float(t_s), pose, odom_pose, allow))
            _trim(self._motion, t_s - cfg.motion_window_s)
            _, est0, odo0, std0 = self._motion[0]
            predicted = est0.compose(odo0.between(odom_pose))  # where the odometry alone would have taken est0
            disagree = float(np.hypot(pose.x_m - predicted.x_m, pose.y_m - predicted.y_m))
            excess = disagree - cfg.odom_spread_k * std0
            if self.start_allowance_m is not None:
                start_disagree = self._start.disagreement_m(t_s, pose, odom_pose)
                start_excess = self._start.excess_m(start_disagree, self._drift_distance_m)
        w = {k: _window_mean(v) for k, v in self._match.items()}
        return HealthEvidence(
            t_s=float(t_s), std_m=std, since_image_s=float(since_image_s), n_eff_fraction=w["n_eff"],
            ncc_est=w["ncc_est"], ncc_deficit=w["deficit"], contrast=w["contrast"], uniqueness=w["uniqueness"],
            observed_fraction=w["observed"], odom_disagree_m=disagree, odom_excess_m=excess,
            path_corr_m=float(sorted(v for _, v in self._corr)[-2]) if len(self._corr) >= 2 else 0.0,
            since_odom_fault_s=float(t_s) - self._t_odom_fault_s, frame_gap_s=gap, route_distance_m=w["route"],
            curvature_xx_per_m2=curvature[0], curvature_xy_per_m2=curvature[1], curvature_yy_per_m2=curvature[2],
            odom_distance_m=self._odom_distance_m, drift_distance_m=self._drift_distance_m,
            wide_gain=wide[0], wide_dx_m=wide[1], wide_dy_m=wide[2], start_disagree_m=start_disagree,
            start_excess_m=start_excess,
        )


@dataclass(frozen=True)
class SpreadLimits:
    """The rules that live in other configs: the spread limits (ParticleFilterConfig) and the no-image timer."""

    degraded_std_m: float
    lost_std_m: float
    lost_after_s: float
    degraded_after_s: float = 1.0  # no informative image update for this long: DEGRADED


def _below(value: float, limit: float | None) -> bool:
    return limit is not None and math.isfinite(value) and value < limit


def _above(value: float, limit: float | None) -> bool:
    return limit is not None and math.isfinite(value) and value > limit


def rule_levels(ev: HealthEvidence, cfg: HealthConfig, limits: SpreadLimits) -> dict[str, Health]:
    """Every rule that fires on `ev`, with its level (rules that do not fire are absent)."""
    out: dict[str, Health] = {}

    def fire(name: str, lost: bool, degraded: bool) -> None:
        if lost:
            out[name] = Health.LOST
        elif degraded:
            out[name] = Health.DEGRADED

    fire("spread", ev.std_m > limits.lost_std_m, ev.std_m > limits.degraded_std_m)
    fire("no_image", ev.since_image_s > limits.lost_after_s, ev.since_image_s > limits.degraded_after_s)
    fire("contrast", False, _below(ev.contrast, cfg.degraded_min_contrast))
    fire("uniqueness", False, _below(ev.uniqueness, cfg.degraded_min_uniqueness))
    fire("ncc_deficit", False, _above(ev.ncc_deficit, cfg.degraded_max_ncc_deficit))
    fire("n_eff", False, _below(ev.n_eff_fraction, cfg.degraded_min_neff_fraction))
    fire("observed", False, _below(ev.observed_fraction, cfg.degraded_min_observed))
    fire("odom_disagree", _above(ev.odom_excess_m, cfg.lost_odom_disagree_m),
         _above(ev.odom_excess_m, cfg.degraded_odom_disagree_m))
    fire("path_corr", _above(ev.path_corr_m, cfg.lost_path_corr_m), _above(ev.path_corr_m, cfg.degraded_path_corr_m))
    fire("odom_fault", False, cfg.degraded_after_odom_fault_s is not None
         and ev.since_odom_fault_s <= cfg.degraded_after_odom_fault_s)
    fire("frame_gap", _above(ev.frame_gap_s, cfg.lost_frame_gap_s), False)
    fire("route", _above(ev.route_distance_m, cfg.lost_route_distance_m),
         _above(ev.route_distance_m, cfg.degraded_route_distance_m))
    fire("wide", _above(ev.wide_gain, cfg.lost_wide_gain), False)
    fire("start", _above(ev.start_excess_m, cfg.lost_start_excess_m), False)
    return out


def raw_health(ev: HealthEvidence, cfg: HealthConfig, limits: SpreadLimits) -> tuple[Health, str]:
    """The worst level of any rule this frame, and the first rule giving it ("" when OK)."""
    fired = rule_levels(ev, cfg, limits)
    if not fired:
        return Health.OK, ""
    worst = max(fired.values(), key=_RANK.__getitem__)
    return worst, next(k for k, v in fired.items() if v is worst)


class HealthStateMachine:
    """Hysteresis over the per-frame raw levels (see the module's docstring)."""

    def __init__(self, cfg: HealthConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self.state = Health.OK
        self._ok_since_s: float | None = None
        self._bad_since_m: float | None = None

    def step(self, t_s: float, raw: Health, drift_distance_m: float = math.nan) -> Health:
        """The health at t_s given this frame's raw level and the odometry's drift distance so far
        (`HealthEvidence.drift_distance_m`)."""
        if raw is not Health.OK:
            self._ok_since_s = None
            if self._bad_since_m is None:
                self._bad_since_m = drift_distance_m
            limit = self.cfg.lost_after_degraded_m
            if limit is not None and drift_distance_m - self._bad_since_m >= limit:  # NaN (no odometry): never
                raw = Health.LOST
            if _RANK[raw] > _RANK[self.state]:
                self.state = raw
            return self.state
        self._bad_since_m = None
        if self._ok_since_s is None:
            self._ok_since_s = float(t_s)
        calm_s = float(t_s) - self._ok_since_s
        if self.state is Health.LOST and calm_s >= self.cfg.recover_s:
            self.state = Health.OK
        elif self.state is Health.DEGRADED and calm_s >= self.cfg.clear_s:
            self.state = Health.OK
        return self.state


def classify(evidence: list[HealthEvidence], cfg: HealthConfig, limits: SpreadLimits) -> list[Health]:
    """The health sequence a run with this evidence gets (the same rules and hysteresis the method runs; for
    choosing thresholds offline on recorded evidence)."""
    machine = HealthStateMachine(cfg)
    return [machine.step(ev.t_s, raw_health(ev, cfg, limits)[0], ev.drift_distance_m) for ev in evidence]
