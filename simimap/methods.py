"""Localization methods behind one interface (`LocalizationMethod`):

- `SimiMapPose` (the paper): BEV road-similarity image (simimap.similarity.BevSimilarity) matched by NCC (eq.
  3) against the global satellite road-similarity map inside a particle filter (eqs. 4-6), refined by path
  matching against the planned route (§III-D-2). Each frame it rates its own health (simimap.health) and, when
  lost, searches the map around its dead-reckoned pose (simimap.recovery; not in the paper).
- `ColorMapPose` (the paper's ablation, §IV-C): the same filter, but the raw RGB BEV against the RGB
  orthophoto.
- `OdometryOnly` (the paper's FastLio column): the initial pose composed with the odometry increments.

A method sees only sensor-derived inputs: the frame (never `frame.truth`), the shared odometry output and BEV
image, and the map prior (satellite map, planned route, optional precomputed similarity map).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from pydantic import Field

from simimap.config import Config
from simimap.geo import GeoRaster, ce90_variance_m2, gnss_pose_map
from simimap.health import (
    EvidenceTracker,
    HealthConfig,
    HealthStateMachine,
    MatchEvidence,
    RouteDistance,
    SpreadLimits,
    largest_std_m,
    probe_poses,
)
from simimap.health import raw_health as health_rules
from simimap.matching import NccMatcher
from simimap.odometry_only import OdometryOnly, rigid_offset
from simimap.particle_filter import PF_CONFIGS, ParticleFilter, ParticleFilterConfig
from simimap.path_matching import PathMatcher, PathMatchingConfig, fused_with_filter
from simimap.recovery import DeadReckoning, RecoveryConfig, dense_peaks, search_map, seed_particles
from simimap.similarity.config import BevSimilarityConfig, SatSimilarityConfig  # torch-free
from simimap.timing import StageTimer
from simimap.types import (
    BevImage,
    Estimate,
    Frame,
    Health,
    OdometryOutput,
    Pose2,
    compose_poses,
    pose2_from_matrix,
)
from simimap.uncertainty import MATCH_TEMPERATURE, UncertaintyConfig, stated_covariance
from simimap.wide_check import WideCheck, WideCheckConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MapPrior:
    """What a method may know before driving: the satellite orthophoto (H,W,3) uint8, the planned route (N,2)
    in map metres, and optionally the precomputed satellite road-similarity map (H,W) float32 on the same
    canvas."""

    satellite: GeoRaster
    route_xy_map_m: np.ndarray
    satellite_similarity: GeoRaster | None = None


class NccConfig(Config):
    method: Literal["fast", "reference"] = "fast"
    yaw_bin_deg: float = Field(0.2, gt=0.0, le=5.0)  # fast NCC's yaw discretization
    # ZNCC (per-channel means over observed pixels removed) instead of eq. 3: not the paper's; measured better
    zero_mean: bool = True
    min_observed_fraction: float = Field(0.02, ge=0.0, le=1.0)  # skip the image update below this coverage


class MethodConfig(Config):
    """Configuration of the matching-based methods (shared by SimiMapPose and ColorMapPose).

    The defaults are the measured-best "tuned" settings (sharpened likelihood, systematic resampling,
    zero-mean NCC, path matching on the odometry's path, searched wider when 5 m off the route);
    `METHOD_PRESETS["paper"]` is the paper exactly (eq. 3 NCC, w * NCC weights, multinomial resampling, path
    matching on the past estimates).
    """

    seed: int = Field(0, ge=0)  # the particle filter's Generator
    # a named ParticleFilterConfig (particle_filter.PF_CONFIGS)
    pf_preset: Literal["paper", "sharp", "adaptive"] = "sharp"
    pf: ParticleFilterConfig | None = None  # explicit filter parameters (overrides pf_preset)
    ncc: NccConfig = NccConfig()
    path_matching: PathMatchingConfig = PathMatchingConfig()
    init_from_gnss: bool = False  # on the first frame with a fix, start from it instead of the given pose
    # coarse initial scan of the BEV against the map around the initial pose (0 = off: start from the pose)
    init_scan_radius_m: float = Field(0.0, ge=0.0, le=200.0)
    init_scan_yaw_deg: float = Field(2.0, ge=0.0, le=180.0)
    init_scan_yaw_step_deg: float = Field(0.5, gt=0.0)
    trajectory_window_m: float = Field(80.0, gt=0.0)  # odometry trajectory handed to BevSimilarity
    # no informative image update: DEGRADED after 1 s (so LOST after health.lost_after_degraded_m of driving), and
    # LOST after this long even standing still (dead sensors: the odometry is then on its IMU alone)
    lost_after_s: float = Field(60.0, gt=0.0)
    health: HealthConfig = HealthConfig()  # the other health rules (simimap.health)
    wide_check: WideCheckConfig = WideCheckConfig()  # does the map agree better metres away (simimap.wide_check)
    recovery: RecoveryConfig = RecoveryConfig()  # the global search when lost (simimap.recovery)
    uncertainty: UncertaintyConfig = UncertaintyConfig()  # the stated covariance (simimap.uncertainty)
    satellite_cache_dir: str | None = None  # cache for the satellite similarity map when the prior lacks it
    bev_similarity: BevSimilarityConfig = BevSimilarityConfig()  # SimiMapPose's BEV road similarity
    sat_similarity: SatSimilarityConfig = SatSimilarityConfig()  # used only when the prior has no map

    def particle_filter(self) -> ParticleFilterConfig:
        return self.pf if self.pf is not None else PF_CONFIGS[self.pf_preset]


METHOD_PRESETS: dict[str, MethodConfig] = {
    "paper": MethodConfig(pf_preset="paper", ncc=NccConfig(zero_mean=False), path_matching=PathMatchingConfig(
        trajectory_source="estimate", reanchor_route_distance_m=0.0)),
    "tuned": MethodConfig(pf_preset="sharp", ncc=NccConfig(zero_mean=True)),
}


class LocalizationMethod(Protocol):
    """One localization method. reset once, then step once per frame, in time order."""

    name: str

    def reset(self, init_pose_map: Pose2, t_s: float) -> None:
        """Start from `init_pose_map` (map frame) at time t_s; the next step's odometry increment is applied
        only if its stamp is later than t_s."""

    def step(self, frame: Frame, odom: OdometryOutput, bev: BevImage | None) -> Estimate:
        """Advance to frame.t_s with this frame's odometry and (optionally) BEV image."""

    def pop_stage_seconds(self) -> dict[str, float]:
        """Wall seconds spent per stage since the last call (and reset the counters)."""

    def displace(self, dx_m: float, dy_m: float, dyaw_rad: float) -> None:
        """Move the current belief rigidly: turned by dyaw_rad about the current estimate, shifted by (dx_m, dy_m)
        in the map frame (a kidnapped-robot test: the testbed displaces the estimate; the method is not told,
        and must find out from its own evidence)."""


class _MatchingMethod:
    """Particle filter + NCC image matching + path matching; subclasses choose the image pair."""

    name = "matching"

    def __init__(self, prior: MapPrior, cfg: MethodConfig | None = None) -> None:
        self.prior = prior
        self.cfg = cfg or MethodConfig()
        self.pf_cfg = self.cfg.particle_filter()
        self._timer = StageTimer()
        self._matcher: NccMatcher | None = None
        self.path_matcher = PathMatcher(np.asarray(prior.route_xy_map_m, float), self.cfg.path_matching)
        self._route_distance = RouteDistance(prior.route_xy_map_m)
        self._map_var_m2 = ce90_variance_m2(prior.satellite.ce90_m)  # the map's stated error (simimap.uncertainty)
        t = self.cfg.uncertainty.match_temperature
        self._temperature = MATCH_TEMPERATURE.get(self.name, 0.0) if t is None else t
        self.pf: ParticleFilter | None = None

    # -- subclass hooks --
    def _map(self) -> GeoRaster:
        raise NotImplementedError

    def _image(self, bev: BevImage) -> np.ndarray:
        """The BEV image to match, (H,W) or (H,W,C), vehicle-aligned like `bev`."""
        raise NotImplementedError

    # -- interface --
    def reset(self, init_pose_map: Pose2, t_s: float) -> None:
        self.pf = ParticleFilter(self.pf_cfg, np.random.default_rng(self.cfg.seed))
        self.pf.reset(init_pose_map)
        self._t_s = float(t_s)
        self._t_last_image = float(t_s)
        self._first = True
        self._scanned = self.cfg.init_scan_radius_m <= 0
        self._traj_odom: list[np.ndarray] = []
        self._odom_pose: Pose2 | None = None
        self.path_matcher.reset()
        start_allowance_m = self.pf_cfg.init_radius_m + (self.prior.satellite.ce90_m or 0.0)  # simimap.start_check
        self._evidence = EvidenceTracker(self.cfg.health, start_allowance_m)
        self._wide = WideCheck(self.cfg.wide_check, self._route_distance if len(self.prior.route_xy_map_m) else None)
        self._health = HealthStateMachine(self.cfg.health)
        self._stated_std_m = float("nan")  # the largest 1-sigma of the last stated covariance (m)
        self._relative_cov: np.ndarray | None = None  # the last stated covariance less the map's error (3,3)
        self._raw_health = Health.OK
        self._dead_reckoning = DeadReckoning(init_pose_map, t_s)
        self._t_search_s = -np.inf
        # every global search: (t_s, peaks found, whether the filter was re-seeded)
        self.recoveries: list[tuple[float, int, bool]] = []
        self._reset_extra()

    def _reset_extra(self) -> None:
        pass

    def step(self, frame: Frame, odom: OdometryOutput, bev: BevImage | None) -> Estimate:
        if self.pf is None:
            raise RuntimeError(f"{type(self).__name__}.step before reset(init_pose_map, t_s)")
        with self._timer.stage("predict"):
            self._predict(frame, odom)
        if bev is not None:
            self._correct(bev)
        with self._timer.stage("path_matching"):
            pose, cov = self._path_matching(frame.t_s)
        with self._timer.stage("health"):  # the rules of simimap.health on this frame's evidence, hysteresis
            ev = self._evidence.evidence(frame.t_s, pose, cov, self._odom_pose, frame.t_s - self._t_last_image,
                                         odom.health, self._route_distance(pose), self._stated_std_m,
                                         self._wide.gain(frame.t_s))
            limits = SpreadLimits(self.pf_cfg.degraded_std_m, self.pf_cfg.lost_std_m, self.cfg.lost_after_s)
            raw, reason = health_rules(ev, self.cfg.health, limits)
            health = self._health.step(frame.t_s, raw, ev.drift_distance_m)
        self._raw_health = raw
        if self._odom_pose is not None:
            self._dead_reckoning.update(frame.t_s, pose, self._odom_pose, health is Health.OK)
        off = self.cfg.health.probe_offset_m
        if self.cfg.path_matching.route_error_std_m > 0:  # the fusion weighs the route against the map-relative one
            self._relative_cov = stated_covariance(cov, ev, pose, self._temperature, off, 0.0)
        stated = stated_covariance(cov, ev, pose, self._temperature, off, self._map_var_m2)
        self._stated_std_m = largest_std_m(stated)
        return Estimate(frame.t_s, pose, stated, health, evidence={**ev.as_row(), "reason": reason})

    def pop_stage_seconds(self) -> dict[str, float]:
        return self._timer.pop()

    def displace(self, dx_m: float, dy_m: float, dyaw_rad: float) -> None:
        if self.pf is None:
            raise RuntimeError(f"{type(self).__name__}.displace before reset(init_pose_map, t_s)")
        offset = rigid_offset(self.pf.estimate()[0], dx_m, dy_m, dyaw_rad)
        self.pf.set_particles(offset.apply_to_particles(self.pf.state.particles), self.pf.state.weights)
        self.path_matcher.apply_to_history(offset)
        self._evidence.displace(offset)
        self._dead_reckoning.displace(offset)

    # -- internals --
    def _predict(self, frame: Frame, odom: OdometryOutput) -> None:
        """Eq. 4 with the odometry increment (and, once, the start from a GNSS fix when so configured)."""
        if self._first and self.cfg.init_from_gnss and frame.gnss is not None:
            start = gnss_pose_map(frame.gnss, self.prior.satellite.geo)
            self.pf.reset(start)
            log.info("%s: initialized from GNSS at (%.1f, %.1f)", self.name, start.x_m, start.y_m)
        self._first = False
        if odom.t_s > self._t_s:
            self.pf.predict(odom.delta, odom.delta_cov)  # eq. 4
            self._t_s = odom.t_s
        self._odom_pose = pose2_from_matrix(odom.T_odom_base)
        self._push_trajectory(np.asarray(odom.T_odom_base[:2, 3], float))

    def _path_matching(self, t_s: float) -> tuple[Pose2, np.ndarray]:
        """The filter's estimate, after a path-matching correction when one is due (§III-D-2)."""
        pose, cov = self.pf.estimate()
        if self.cfg.path_matching.enabled:
            std = largest_std_m(cov)
            corr = self.path_matcher.update(t_s, pose, trusted=std <= self.cfg.path_matching.max_std_m,
                                            odom_pose=self._odom_pose, route_distance_m=self._route_distance(pose))
            if corr is not None:
                corr = fused_with_filter(corr, pose, cov if self._relative_cov is None else self._relative_cov)
                self.pf.set_particles(corr.apply_to_particles(self.pf.state.particles), self.pf.state.weights)
                self.path_matcher.apply_to_history(corr)
                self._evidence.add_correction(t_s, corr)
                pose, cov = self.pf.estimate()
        return pose, cov

    def _push_trajectory(self, xy: np.ndarray) -> None:
        self._traj_odom.append(xy)
        # keep the last trajectory_window_m of odometry path
        if len(self._traj_odom) > 2:
            pts = np.asarray(self._traj_odom)
            seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            tail = np.cumsum(seg[::-1])
            keep = int(np.searchsorted(tail, self.cfg.trajectory_window_m)) + 2
            if keep < len(self._traj_odom):
                self._traj_odom = self._traj_odom[-keep:]

    @property
    def matcher(self) -> NccMatcher:
        if self._matcher is None:
            self._matcher = NccMatcher(
                self._map(), self.cfg.ncc.method, self.cfg.ncc.yaw_bin_deg, self.cfg.ncc.zero_mean
            )
        return self._matcher

    def _correct(self, bev: BevImage) -> None:
        with self._timer.stage("similarity"):
            image = self._image(bev)
        # the coverage check stays outside "ncc_pf": a frame without an image update adds no ncc_pf stage
        observed = np.asarray(bev.observed, bool)
        if observed.mean() < self.cfg.ncc.min_observed_fraction:
            log.debug("%s: BEV at t=%.2f only %.1f%% observed, no image update", self.name, bev.t_s,
                      100 * observed.mean())
            self._evidence.add_observed(bev.t_s, float(observed.mean()))
            return
        with self._timer.stage("ncc_pf"):
            probe_ncc = self._update_filter(image, observed, bev)
        if probe_ncc is not None:
            self._evidence.add_match(bev.t_s, MatchEvidence(self.pf.last_ncc, self.pf.last_n_eff_fraction,
                                                            float(probe_ncc[0]), probe_ncc[1:], float(observed.mean())))

    def _update_filter(self, image: np.ndarray, observed: np.ndarray, bev: BevImage) -> np.ndarray | None:
        """Eqs. 5-6: weight the particles by the NCC of their map patch with the BEV image. Returns, when the
        update was informative, the NCC at the predicted estimate and at 8 probes around it (the health's
        evidence, scored in the same call as the particles: same yaw bin, a few more poses), else None."""
        # The BEV is centred on bev.center_odom; the particles are at the current odometry pose. Evaluate each
        # particle's patch at particle ⊕ (current -> BEV centre), which is the identity when both coincide.
        rel = self._odom_pose.between(bev.center_odom) if self._odom_pose is not None else Pose2(0, 0, 0)
        matcher = self.matcher
        if not self._scanned:
            self._coarse_scan(image, observed, bev, rel)
            self._scanned = True
        elif self._recovery_due(bev.t_s):
            self._recover(image, observed, bev, rel)

        est = self.pf.estimate()[0]
        off = self.cfg.health.probe_offset_m
        extra = np.vstack([est.as_array()[None], probe_poses(est, off)[: 8 if off > 0 else 0]])
        probe_ncc = np.zeros(0)

        def score(p: np.ndarray) -> np.ndarray:
            nonlocal probe_ncc
            ncc = matcher.score(image, observed, compose_poses(np.vstack([p, extra]), rel), bev.m_per_px)
            probe_ncc = ncc[len(p):]
            return ncc[: len(p)]

        if self.pf.correct(score):  # eqs. 5-6
            self._t_last_image = bev.t_s
            if self._wide.due(bev.t_s):
                self._wide.add(bev.t_s, self._map(), image, observed, bev.m_per_px, self.pf.estimate()[0], rel,
                               self.cfg.ncc.zero_mean)
            return probe_ncc
        return None

    def _coarse_scan(self, image: np.ndarray, observed: np.ndarray, bev: BevImage, rel: Pose2) -> None:
        """Initialization without GNSS (§III-D-1): dense NCC around the prior, restart the filter at the
        best."""
        pose, _ = self.pf.estimate()
        centre = Pose2(*compose_poses(pose.as_array()[None], rel)[0])
        peaks, ncc = dense_peaks(self._map(), image, observed, centre, self.cfg.init_scan_radius_m,
                                 self.cfg.init_scan_yaw_deg, self.cfg.init_scan_yaw_step_deg, bev.m_per_px,
                                 self.cfg.ncc.zero_mean, 1, 0.0)
        best_base = Pose2(*peaks[0]).compose(rel.inverse())
        log.info("%s: coarse scan moved the initial pose by %.1f m to (%.1f, %.1f), NCC %.3f", self.name,
                 np.hypot(best_base.x_m - pose.x_m, best_base.y_m - pose.y_m), best_base.x_m, best_base.y_m,
                 float(ncc[0]))
        self.pf.reset(best_base)

    def _recovery_due(self, t_s: float) -> bool:
        """Lost (the health's state) and the last frame's own evidence still not OK, and no search for retry_s."""
        rc = self.cfg.recovery
        return (rc.enabled and self._health.state is Health.LOST and self._raw_health is not Health.OK
                and t_s - self._t_search_s >= rc.retry_s)

    def _recover(self, image: np.ndarray, observed: np.ndarray, bev: BevImage, rel: Pose2) -> None:
        """The global search of simimap.recovery around the dead-reckoned pose; when its best peak beats the
        estimate, re-seed the filter around the peaks (beside half of the current cloud) and forget the
        path-matching history (it holds the lost estimate's trail)."""
        rc = self.cfg.recovery
        self._t_search_s = bev.t_s
        dead = self._dead_reckoning.pose(self._odom_pose)
        radius = self._dead_reckoning.radius_m(bev.t_s, rc)
        est = self.pf.estimate()[0]
        found = search_map(self._map(), image, observed, bev.m_per_px, rel, dead, radius, est,
                           self._route_distance, rc, self.cfg.ncc.zero_mean)
        peaks, moved = found.peaks_map, found.gain >= rc.min_gain
        # the wide check's best place, when it is what made the health LOST: a window's evidence, not one BEV's
        wide_gain, dx_m, dy_m = self._wide.gain(bev.t_s)
        lost_wide = self.cfg.health.lost_wide_gain
        if lost_wide is not None and wide_gain > lost_wide:
            peaks, moved = np.vstack([[est.x_m + dx_m, est.y_m + dy_m, est.yaw_rad], peaks]), True
        self.recoveries.append((bev.t_s, len(peaks), moved))
        log.info("%s: lost at t=%.1f s; searched %.0f m around the dead-reckoned (%.1f, %.1f): %d peaks, the best "
                 "gains %.3f NCC on the estimate, the wide check %.3f: %s", self.name, bev.t_s, radius, dead.x_m,
                 dead.y_m, len(found.peaks_map), found.gain, wide_gain,
                 "re-seeded" if moved else f"kept (< {rc.min_gain:.2f})")
        if moved:
            self.pf.set_particles(seed_particles(peaks, len(self.pf.state.particles), rc, self.pf_cfg,
                                                 self.pf.rng, self.pf.state))
            self.path_matcher.reset()
            self._evidence.restart_motion()  # the jump to the peaks is not the filter walking away from the odometry
            self._wide.reset()  # its offsets were from the estimate before the jump
            self._dead_reckoning.reanchor(bev.t_s, Pose2.from_array(peaks[0]), self._odom_pose)


class BevSimilarityLike(Protocol):
    """What SimiMapPose needs of simimap.similarity.BevSimilarity."""

    def update(self, bev: BevImage, trajectory_odom_xy: np.ndarray) -> np.ndarray:
        """(H,W) float32 road similarity of the BEV, given the past trajectory (N,2) in the odometry frame."""

    def reset(self) -> None:
        """Forget the prototypes (a new run)."""


class SimiMapPose(_MatchingMethod):
    """The paper's method: BEV road similarity vs the satellite road-similarity map.

    `bev_similarity`: an object with `update(bev, trajectory_odom_xy (N,2)) -> (H,W) float32`; default: a
    simimap.similarity.BevSimilarity(cfg.bev_similarity), imported here, lazily, so that `import
    simimap.methods` stays torch-free. Without `prior.satellite_similarity` the map is computed (and cached
    in cfg.satellite_cache_dir) on first use.
    """

    name = "simimappose"

    def __init__(
        self,
        prior: MapPrior,
        cfg: MethodConfig | None = None,
        bev_similarity: BevSimilarityLike | None = None,
    ) -> None:
        super().__init__(prior, cfg)
        self._bev_similarity = bev_similarity
        self._sat_sim = prior.satellite_similarity

    @property
    def bev_similarity(self) -> BevSimilarityLike:
        if self._bev_similarity is None:
            from simimap.similarity import BevSimilarity  # torch only when this method runs

            self._bev_similarity = BevSimilarity(self.cfg.bev_similarity)
        return self._bev_similarity

    def _reset_extra(self) -> None:
        if self._bev_similarity is not None:
            self._bev_similarity.reset()

    def _map(self) -> GeoRaster:
        if self._sat_sim is None:
            from simimap.similarity import satellite_similarity

            log.info("simimappose: computing the satellite similarity map (the prior had none)")
            self._sat_sim = satellite_similarity(
                self.prior.satellite,
                self.prior.route_xy_map_m,
                self.cfg.sat_similarity,
                self.cfg.satellite_cache_dir,
            )
        return self._sat_sim

    def _image(self, bev: BevImage) -> np.ndarray:
        traj = np.asarray(self._traj_odom, dtype=np.float64).reshape(-1, 2)
        return np.asarray(self.bev_similarity.update(bev, traj), dtype=np.float32)


class ColorMapPose(_MatchingMethod):
    """The paper's ablation: raw colour BEV (H,W,3) against the RGB satellite orthophoto, same filter."""

    name = "colormappose"

    def _map(self) -> GeoRaster:
        return self.prior.satellite

    def _image(self, bev: BevImage) -> np.ndarray:
        return bev.pixels


@dataclass(frozen=True)
class MethodSpec:
    """A method as the registry knows it: how to make one, and what it needs beyond the odometry, so that the
    Localizer builds the BEV only for methods that match images and the prior holds the satellite
    road-similarity map only for methods that match in that space."""

    name: str
    make: Callable[[MapPrior, MethodConfig], LocalizationMethod]
    needs_bev: bool
    needs_satellite_similarity: bool
    dead_reckoning: bool = False  # cannot correct its start: starts at the first GNSS fix (pipeline.StartPose)


# The one list of methods; its order is the order of results, tables and `--method all`.
METHODS: dict[str, MethodSpec] = {
    spec.name: spec
    for spec in (
        MethodSpec(SimiMapPose.name, SimiMapPose, needs_bev=True, needs_satellite_similarity=True),
        MethodSpec(ColorMapPose.name, ColorMapPose, needs_bev=True, needs_satellite_similarity=False),
        MethodSpec(OdometryOnly.name, OdometryOnly, needs_bev=False, needs_satellite_similarity=False,
                   dead_reckoning=True),
    )
}
METHOD_NAMES: tuple[str, ...] = tuple(METHODS)
ALL_METHODS = "all"  # a selection meaning every method of METHOD_NAMES


def method_spec(name: str) -> MethodSpec:
    """The registry entry of method `name`."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown localization method {name!r}; choose one of {sorted(METHODS)}") from None


def select_methods(selection: str) -> tuple[str, ...]:
    """The method names a selection means: one method's name, or ALL_METHODS for every method."""
    return METHOD_NAMES if selection == ALL_METHODS else (method_spec(selection).name,)


def make_method(name: str, prior: MapPrior, cfg: MethodConfig | None = None) -> LocalizationMethod:
    """The method called `name` (one of METHODS) over `prior`."""
    return method_spec(name).make(prior, cfg or MethodConfig())
