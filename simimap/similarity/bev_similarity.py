"""BEV road similarity, updated as the vehicle drives (paper §III-C, Fig. 7).

Each update: (1) U-Net features of the BEV image (at `feature_scale` of its resolution), (2) traversability
vectors = features at the BEV pixels under the past trajectory (odometry frame -> pixels with
`BevImage.odom_to_px`, swept by the vehicle's footprint, observed pixels only), (3) online clustering into
prototypes, (4) per-pixel max cosine similarity to the prototypes, upsampled to the BEV size; unobserved
pixels get 0.

Cost schedule: with `feature_every_n_frames = n > 1` the network runs on every n-th frame only; in between the
last similarity image is warped (rigid 2D transform between the two BEV centre poses) into the current BEV and
multiplied by the current observed mask. Pixels first observed since the last network run then read 0 until
the next run (at most n-1 frames).
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from simimap.similarity.config import BevSimilarityConfig
from simimap.similarity.features import FeatureExtractor, fill_unobserved, resize_mask
from simimap.similarity.prototypes import (
    OnlinePrototypes,
    normalize_features,
    polyline_pixels,
    sample_features,
)
from simimap.types import BevImage, Pose2, bev_odom_to_px

log = logging.getLogger(__name__)


def trajectory_pixels(
    bev: BevImage, trajectory_odom_xy: np.ndarray, footprint_half_width_m: float, min_age_m: float = 0.0
) -> np.ndarray:
    """(N,2) odometry-frame trajectory (oldest first) -> (M,2) float [col,row] BEV pixels under the footprint.

    The newest `min_age_m` metres of trajectory are dropped (that ground may not be in the BEV yet)."""
    traj = np.asarray(trajectory_odom_xy, dtype=np.float64).reshape(-1, 2)
    if min_age_m > 0 and len(traj) > 1:
        back = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(traj[::-1], axis=0), axis=1))])[::-1]
        traj = traj[back >= min_age_m]
    if len(traj) == 0:
        return np.zeros((0, 2))
    px = bev.odom_to_px(traj)
    return polyline_pixels(px, footprint_half_width_m / bev.m_per_px, step_px=1.0)


class BevSimilarity:
    """Stateful BEV road-similarity image maker: `update(bev, trajectory_odom_xy) -> (H,W) float32 in [0,1]`.

    The prototypes persist across frames (they follow the road's appearance along the drive).
    """

    def __init__(
        self, cfg: BevSimilarityConfig | None = None, extractor: FeatureExtractor | None = None
    ) -> None:
        self.cfg = cfg or BevSimilarityConfig()
        self.extractor = extractor or FeatureExtractor(self.cfg.weights_path)
        self.prototypes = OnlinePrototypes(self.cfg.prototypes, self.extractor.feature_channels)
        self._frame = 0
        self._last_sim: np.ndarray | None = None  # (H,W) float32 similarity of the last network run
        self._last_center: Pose2 | None = None
        self._last_shape: tuple[int, int] | None = None
        self._last_m_per_px: float | None = None
        self.last_ran_network = False

    def reset(self) -> None:
        self.prototypes = OnlinePrototypes(self.cfg.prototypes, self.extractor.feature_channels)
        self._frame = 0
        self._last_sim = None
        self._last_center = None

    def update(self, bev: BevImage, trajectory_odom_xy: np.ndarray) -> np.ndarray:
        """BEV image + past trajectory (N,2) in the odometry frame (oldest first) -> (H,W) float32 road
        similarity in [0,1], 0 where `bev.observed` is False."""
        h, w = bev.observed.shape
        same_geometry = self._last_shape == (h, w) and self._last_m_per_px == bev.m_per_px
        run = (
            self._last_sim is None or not same_geometry or self._frame % self.cfg.feature_every_n_frames == 0
        )
        self._frame += 1
        self.last_ran_network = run
        if run:
            sim = self._compute(bev, trajectory_odom_xy)
            self._last_sim, self._last_center = sim, bev.center_odom
            self._last_shape, self._last_m_per_px = (h, w), bev.m_per_px
            return sim * bev.observed
        return self._warp_last(bev) * bev.observed

    def _compute(self, bev: BevImage, trajectory_odom_xy: np.ndarray) -> np.ndarray:
        h, w = bev.observed.shape
        pixels, seen = fill_unobserved(bev.pixels, bev.observed, self.cfg.fill_holes_px)
        feats = self.extractor.features(pixels, seen, scale=self.cfg.feature_scale)  # (F,h',w')
        fh, fw = feats.shape[1:]
        valid = resize_mask(seen, (fh, fw))
        feats = normalize_features(feats, valid, self.cfg.feature_norm)
        px = trajectory_pixels(
            bev, trajectory_odom_xy, self.cfg.footprint_half_width_m, self.cfg.min_trajectory_age_m
        )
        px_s = (px + 0.5) * np.array([fw / w, fh / h]) - 0.5  # full-res pixel centres -> reduced-res ones
        samples = sample_features(feats, px_s, valid)
        if len(samples):
            self.prototypes.update(samples)
        else:
            log.debug("BEV at t=%.2f s: no observed trajectory pixels, prototypes unchanged", bev.t_s)
        sim = self.prototypes.similarity(feats)
        if (fh, fw) != (h, w):
            sim = cv2.resize(sim, (w, h), interpolation=cv2.INTER_LINEAR)
        return sim.astype(np.float32)

    def _warp_last(self, bev: BevImage) -> np.ndarray:
        """Last similarity image resampled into the current BEV (rigid transform between centre poses)."""
        h, w = bev.observed.shape
        src_new = np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0]])
        xy = bev.px_to_odom(src_new)
        dst_old = bev_odom_to_px(xy, self._last_center, self._last_m_per_px, self._last_shape)
        # M maps new-image pixels to old-image pixels: dst(x) = src(M x) with WARP_INVERSE_MAP
        M = cv2.getAffineTransform(src_new.astype(np.float32), dst_old.astype(np.float32))
        return cv2.warpAffine(
            self._last_sim,
            M,
            (w, h),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
