"""Recovery when lost (issue 16 item 4): a coarse global search over the map around the dead-reckoned position,
then the particle filter re-seeded around the best distinct peaks.

    LOST ─► centre = last OK estimate ⊕ odometry since then ─► dense NCC within radius(t lost), ± yaw, near the
         route ─► the `hypotheses` best peaks, `min_separation_m` apart ─► if the best beats the estimate by
         `min_gain`: half the cloud kept, the other half split among the peaks

Where it sits: `methods._MatchingMethod` tracks the anchor (`DeadReckoning`) every frame and, while its health
is LOST and the frame's own evidence is still bad, calls `search_map` at most every `retry_s` (off by default:
see `RecoveryConfig.enabled`). The same dense search (`dense_peaks`) is the start's coarse scan (§III-D-1, one
peak).

Why several peaks, not the best one: a single BEV's NCC over a 25 m disc has along-track twins on straight
trails (the road-similarity image of a straight is nearly shift-invariant along it); seeding each of the best
few lets the following frames' evidence choose, as AMCL's random-particle injection does over the whole map.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from pydantic import Field

from simimap.config import Config
from simimap.geo import GeoRaster
from simimap.health import RouteDistance
from simimap.matching import ncc_dense
from simimap.particle_filter import ParticleFilterConfig, ParticleSet, Resampling, init_particles, resample_indices
from simimap.path_matching import PathCorrection
from simimap.types import Pose2, compose_poses


class RecoveryConfig(Config):
    """The search's reach and the re-seeding. The radius covers the 20 m kidnap and 20 m / 20 deg bad start of
    issue 16 with 5 m to spare (the search cannot know the size of a kidnap; a larger radius costs (r / m_per_px)^2
    per yaw and admits more look-alike peaks); it grows with the time lost by the odometry's drift plus the
    estimate's own walk while lost (0.5 m/s, a tenth of the 5 m/s drive speed), to at most max_radius_m."""

    # off by default: the health still calls clean runs lost far too often (on the default winter drive, recorded
    # at b2c6588, SimiMapPose was "lost" on 765 of 2037 frames while 9 were over 5 m off), and a search on a false
    # alarm can only hurt: with it on, SimiMapPose 2.01 -> 4.28 m ATE there, ColorMapPose 1.81 -> 104.8 m at a9e1388
    # (`benchmarks/bench_variants.py --variants no_recovery,recovery`). Turn it on where a kidnap or a bad start is
    # expected (benchmarks/suites/recovery.toml does), and by default once the health's false alarms are fixed
    enabled: bool = False
    radius_m: float = Field(25.0, gt=0.0, le=200.0)
    growth_m_per_s: float = Field(0.5, ge=0.0)
    max_radius_m: float = Field(60.0, gt=0.0, le=200.0)
    yaw_deg: float = Field(25.0, ge=0.0, le=180.0)  # +- around the dead-reckoned heading
    yaw_step_deg: float = Field(1.0, gt=0.0)
    search_m_per_px: float = Field(0.4, gt=0.0)  # the search lattice (coarser than the BEV: 4x cheaper at 0.4)
    hypotheses: int = Field(5, ge=1, le=50)
    # the share of the particles that stay where the filter had them (resampled by weight): a search on a false
    # alarm must not throw away a right belief, and the following frames' evidence chooses between it and the peaks
    # (AMCL injects random particles beside its cloud the same way)
    keep_fraction: float = Field(0.5, ge=0.0, lt=1.0)
    min_separation_m: float = Field(4.0, ge=0.0)
    seed_radius_m: float = Field(1.0, ge=0.0)  # each hypothesis' particles: uniform in this disc
    seed_yaw_deg: float = Field(1.0, ge=0.0)  # and +- this
    # while still lost, search again after this long: the health's recover_s (HealthConfig, 20 s), the time a
    # re-seeded filter needs to show OK evidence before the health can call it recovered; a search sooner moved a
    # recovered filter (0.8 m) to a look-alike 40 m off on the default kidnap run
    retry_s: float = Field(20.0, gt=0.0)
    # re-seed only when the best peak's NCC beats the current estimate's (same image, same lattice) by this much:
    # the health's uniqueness scale (HealthConfig.degraded_min_uniqueness, 0.05: a pose metres away matching
    # better by that much). A search on evidence that prefers nothing (a false alarm, a featureless stretch, a
    # map of another season) then leaves the filter alone
    min_gain: float = Field(0.05, ge=0.0)
    # peaks farther than this from the planned route are not candidates (the vehicle drives its route: the same
    # 8 m as the health's degraded route distance, simimap.health.HealthConfig); None: the whole disc. A
    # single BEV's NCC has look-alikes off the route; measured on the default winter drive (ColorMapPose, a
    # search on a false alarm), the whole disc let one 16 m off the route take the filter
    route_corridor_m: float | None = Field(8.0, gt=0.0)


class DeadReckoning:
    """Where the odometry says the vehicle is, from the last estimate the health called OK: anchor ⊕
    (odometry at the anchor)^-1 ⊕ odometry now. Before any OK frame the anchor is the start."""

    def __init__(self, start_map: Pose2, t_s: float) -> None:
        self._anchor_map = start_map
        self._anchor_odom: Pose2 | None = None
        self.t_anchor_s = float(t_s)

    def update(self, t_s: float, estimate_map: Pose2, odom_pose: Pose2, ok: bool) -> None:
        """One frame: re-anchor at the estimate when the health is OK (and on the first frame, at the start)."""
        if ok:
            self.reanchor(t_s, estimate_map, odom_pose)
        elif self._anchor_odom is None:
            self._anchor_odom = odom_pose

    def reanchor(self, t_s: float, estimate_map: Pose2, odom_pose: Pose2) -> None:
        """Anchor at a re-seeded filter's estimate: a later search centres on where the last one moved it."""
        self._anchor_map, self._anchor_odom, self.t_anchor_s = estimate_map, odom_pose, float(t_s)

    def displace(self, move: PathCorrection) -> None:
        """Move the anchor rigidly with the belief (a kidnap test displaces everything the method believes)."""
        self._anchor_map = move.apply_to_pose(self._anchor_map)

    def pose(self, odom_pose: Pose2) -> Pose2:
        """The dead-reckoned pose (map frame) for the current odometry pose."""
        if self._anchor_odom is None:
            return self._anchor_map
        return self._anchor_map.compose(self._anchor_odom.between(odom_pose))

    def radius_m(self, t_s: float, cfg: RecoveryConfig) -> float:
        """The search radius at t_s: cfg.radius_m, grown with the time since the anchor, capped."""
        return min(cfg.radius_m + cfg.growth_m_per_s * max(float(t_s) - self.t_anchor_s, 0.0), cfg.max_radius_m)


def dense_peaks(
    raster: GeoRaster,
    image: np.ndarray,
    observed: np.ndarray,
    centre: Pose2,
    radius_m: float,
    yaw_half_deg: float,
    yaw_step_deg: float,
    m_per_px: float,
    zero_mean: bool,
    n_peaks: int,
    min_separation_m: float,
    allowed: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The n_peaks best poses of the dense NCC (simimap.matching.ncc_dense) of `image` (at m_per_px) within
    radius_m of centre and yaw ± yaw_half_deg, each at least min_separation_m from the better ones (greedy
    non-maximum suppression over positions, each at its best yaw), among the positions `allowed` (positions (N,2)
    -> (N,) bool; None: all). Returns (poses (K,3), ncc (K,)), best first, K <= n_peaks (0 when nothing is
    allowed). An image coarser than the BEV's own resolution is the caller's to resample."""
    half, step = np.deg2rad(yaw_half_deg), np.deg2rad(yaw_step_deg)
    yaws = centre.yaw_rad + np.arange(-half, half + 1e-12, step)
    radius_px = int(np.ceil(radius_m / m_per_px))
    ncc, poses = ncc_dense(raster, image, observed, np.array([centre.x_m, centre.y_m]), yaws, radius_px, m_per_px,
                           zero_mean)
    # candidates: each yaw slice's local maxima (3x3), inside the disc; then greedy suppression over their own
    # positions (a lattice cell is a different place at each yaw: the lattice runs along the vehicle's axes)
    cand_ncc, cand_pose = [], []
    for k in range(len(yaws)):
        sl = np.where(np.isfinite(ncc[k]), ncc[k], -np.inf).astype(np.float32)
        local = (sl >= cv2.dilate(sl, np.ones((3, 3), np.uint8))) & np.isfinite(sl)
        local &= np.hypot(poses[k, ..., 0] - centre.x_m, poses[k, ..., 1] - centre.y_m) <= radius_m
        cand_ncc.append(ncc[k][local])
        cand_pose.append(poses[k][local])
    score, cands = np.concatenate(cand_ncc), np.concatenate(cand_pose).reshape(-1, 3)
    if allowed is not None:
        keep = allowed(cands[:, :2])
        score, cands = score[keep], cands[keep]
    picked: list[int] = []
    for i in np.argsort(-score, kind="stable"):
        if len(picked) == n_peaks:
            break
        if all(np.hypot(*(cands[i, :2] - cands[j, :2])) >= min_separation_m for j in picked):
            picked.append(int(i))
    idx = np.array(picked, dtype=int)
    return cands[idx].reshape(-1, 3), score[idx]


@dataclass(frozen=True)
class SearchResult:
    """What a search found: the peaks as vehicle poses in the map frame (K,3), best first, their NCC (K,), and
    how much the best beats the estimate's own NCC on the same image and lattice (NaN: no peak)."""

    peaks_map: np.ndarray
    ncc: np.ndarray
    gain: float


def search_map(
    raster: GeoRaster,
    image: np.ndarray,
    observed: np.ndarray,
    bev_m_per_px: float,
    rel: Pose2,
    dead_map: Pose2,
    radius_m: float,
    estimate_map: Pose2,
    route_distance: RouteDistance | None,
    cfg: RecoveryConfig,
    zero_mean: bool,
) -> SearchResult:
    """The search when lost: `image` (the BEV, vehicle-aligned, at bev_m_per_px; its centre lies at vehicle ⊕ rel)
    resampled to cfg.search_m_per_px, dense_peaks within radius_m of the dead-reckoned vehicle pose, among the
    positions within cfg.route_corridor_m of the planned route (None, or no route_distance: the whole disc), and
    the estimate scored alike."""
    small, seen, m_per_px = coarser(image, observed, bev_m_per_px, cfg.search_m_per_px)
    centre = Pose2.from_array(compose_poses(dead_map.as_array()[None], rel)[0])
    inv = rel.inverse()
    allowed = None
    if route_distance is not None and cfg.route_corridor_m is not None:
        def allowed(xy_bev: np.ndarray) -> np.ndarray:  # BEV-centre positions -> the vehicle's, near the route
            base = compose_poses(np.column_stack([xy_bev, np.full(len(xy_bev), centre.yaw_rad)]), inv)
            return route_distance.within(base[:, :2], cfg.route_corridor_m)
    peaks, ncc = dense_peaks(raster, small, seen, centre, radius_m, cfg.yaw_deg, cfg.yaw_step_deg, m_per_px,
                             zero_mean, cfg.hypotheses, cfg.min_separation_m, allowed)
    if len(peaks) == 0:
        return SearchResult(np.zeros((0, 3)), ncc, float("nan"))
    est = compose_poses(estimate_map.as_array()[None], rel)[0]
    ncc_here = ncc_dense(raster, small, seen, est[:2], est[2:], 0, m_per_px, zero_mean)[0][0, 0, 0]
    return SearchResult(compose_poses(peaks, inv), ncc, float(ncc[0] - ncc_here))


def coarser(image: np.ndarray, observed: np.ndarray, m_per_px: float,
             target_m_per_px: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The image and its observed mask resampled (area average) to target_m_per_px when that is coarser; the
    pixel size they then have."""
    f = m_per_px / target_m_per_px
    if f >= 1.0:
        return image, observed, m_per_px
    small = cv2.resize(image, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
    seen = cv2.resize(observed.astype(np.float32), None, fx=f, fy=f, interpolation=cv2.INTER_AREA) > 0.5
    return small, seen, m_per_px * observed.shape[1] / seen.shape[1]


def seed_particles(
    peaks_map: np.ndarray, n_particles: int, cfg: RecoveryConfig, pf_cfg: ParticleFilterConfig,
    rng: np.random.Generator, current: ParticleSet | None = None,
) -> np.ndarray:
    """n_particles (n,3): cfg.keep_fraction of them drawn from the `current` cloud by weight (systematic; none
    without one), the rest split as evenly as possible among the peaks (K,3), each share uniform in a disc of
    cfg.seed_radius_m and ± cfg.seed_yaw_deg around its peak."""
    k = len(peaks_map)
    if k == 0:
        raise ValueError("seed_particles needs at least one peak")
    n_keep = int(round(cfg.keep_fraction * n_particles)) if current is not None else 0
    kept = current.particles[resample_indices(current.weights, Resampling.SYSTEMATIC, rng, n_keep)] if n_keep else \
        np.zeros((0, 3))
    n_particles -= n_keep
    counts = np.full(k, n_particles // k)
    counts[: n_particles % k] += 1
    share_cfg = pf_cfg.model_copy(update={"init_radius_m": cfg.seed_radius_m, "init_yaw_deg": cfg.seed_yaw_deg})
    parts = [init_particles(Pose2.from_array(p), share_cfg.model_copy(update={"n_particles": int(c)}), rng).particles
             for p, c in zip(peaks_map, counts, strict=True) if c > 0]
    return np.vstack([kept, *parts])
