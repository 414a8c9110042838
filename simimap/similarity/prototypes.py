"""Traversability vectors, online prototype clustering and road similarity (paper §III-C, Fig. 7).

Traversability vectors are the per-pixel features at the pixels the vehicle drove over (the past trajectory
in the BEV, or the planned route in a satellite patch). They are clustered online into at most
`max_prototypes` unit-length prototype vectors; the road similarity of a pixel is the largest cosine
similarity between its feature vector and any prototype, clipped to [0, 1]:

    s(u) = max(0, max_k <f(u), p_k> / (|f(u)| |p_k|))

Pure numpy (no torch): features come in as arrays from `features.py`.
"""

from __future__ import annotations

import logging
from typing import Literal

import numpy as np
from pydantic import Field

from simimap.config import Config

log = logging.getLogger(__name__)

_EPS = 1e-6


class PrototypeConfig(Config):
    """Online clustering of traversability vectors (sequential k-means with spawning and merging)."""

    max_prototypes: int = Field(8, ge=1, le=64)
    # a vector with cosine below this to every prototype starts a new one
    spawn_below_cos: float = Field(0.9, ge=-1.0, le=1.0)
    merge_above_cos: float = Field(0.97, ge=-1.0, le=1.0)  # two prototypes this close become one
    max_weight: float = Field(100.0, gt=0.0)  # cap on a prototype's sample count: old road looks fade out
    # prototypes holding less than this share of the total weight are not used for similarity (outliers:
    # a tree crown or shadow over the route, a BEV artefact under the trajectory)
    min_weight_fraction: float = Field(0.0, ge=0.0, lt=1.0)
    # traversability vectors used per update (an evenly spaced subset, no RNG)
    vectors_per_update: int = Field(96, ge=1, le=10000)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / (np.linalg.norm(v, axis=-1, keepdims=True) + _EPS)


class OnlinePrototypes:
    """Road prototype vectors clustered online. State: `vectors` (K,F) unit float32, `weights` (K,) counts."""

    def __init__(self, cfg: PrototypeConfig, feature_dim: int) -> None:
        self.cfg = cfg
        self.feature_dim = int(feature_dim)
        self.vectors = np.zeros((0, self.feature_dim), np.float32)
        self.weights = np.zeros(0, np.float64)

    def __len__(self) -> int:
        return len(self.vectors)

    def copy(self) -> OnlinePrototypes:
        c = OnlinePrototypes(self.cfg, self.feature_dim)
        c.vectors, c.weights = self.vectors.copy(), self.weights.copy()
        return c

    def update(self, samples: np.ndarray) -> None:
        """Add (M,F) traversability vectors, in order (sequential k-means: each goes to its nearest prototype,
        whose mean moves toward it with step 1/weight; a vector with cosine < spawn_below_cos to all
        prototypes starts a new prototype; when there are too many, the two closest are merged)."""
        samples = np.asarray(samples, dtype=np.float32)
        if samples.ndim != 2 or samples.shape[1] != self.feature_dim:
            raise ValueError(f"expected (M,{self.feature_dim}) vectors, got {samples.shape}")
        m = len(samples)
        if m == 0:
            return
        if m > self.cfg.vectors_per_update:  # evenly spaced subset keeps the trajectory's coverage, no RNG
            samples = samples[np.linspace(0, m - 1, self.cfg.vectors_per_update).round().astype(np.intp)]
        units = _unit(samples)
        units = units[np.linalg.norm(samples, axis=1) > _EPS]  # an all-zero feature carries no direction
        # Running means are kept unnormalized (sum of unit vectors / weight); prototypes are their directions.
        means = self.vectors * 1.0
        weights = self.weights.copy()
        for u in units:
            if len(means):
                cos = _unit(means) @ u
                k = int(np.argmax(cos))
            if not len(means) or cos[k] < self.cfg.spawn_below_cos:
                means = np.vstack([means, u[None]])
                weights = np.append(weights, 1.0)
                if len(means) > self.cfg.max_prototypes:
                    means, weights = self._merge_closest(means, weights)
            else:
                w = min(weights[k] + 1.0, self.cfg.max_weight)
                means[k] += (u - means[k]) / w
                weights[k] = w
        means, weights = self._merge_close(means, weights)
        self.vectors = _unit(means).astype(np.float32)
        self.weights = weights

    @staticmethod
    def _merge_closest(means: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = _unit(means)
        cos = u @ u.T
        np.fill_diagonal(cos, -np.inf)
        i, j = np.unravel_index(int(np.argmax(cos)), cos.shape)
        wi, wj = weights[i], weights[j]
        merged = (means[i] * wi + means[j] * wj) / (wi + wj)
        keep = [k for k in range(len(means)) if k not in (i, j)]
        return np.vstack([means[keep], merged[None]]), np.append(weights[keep], wi + wj)

    def _merge_close(self, means: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        while len(means) > 1:
            u = _unit(means)
            cos = u @ u.T
            np.fill_diagonal(cos, -np.inf)
            if cos.max() < self.cfg.merge_above_cos:
                break
            means, weights = self._merge_closest(means, weights)
        return means, weights

    def similarity(self, features: np.ndarray) -> np.ndarray:
        """(F,H,W) features -> (H,W) float32 road similarity in [0,1] (max cosine over prototypes, clipped).
        Zero everywhere while there is no prototype yet."""
        return road_similarity(features, self.active_vectors())

    def active_vectors(self) -> np.ndarray:
        """(K',F) the prototypes used for similarity: those with >= min_weight_fraction of the weight."""
        if len(self.vectors) == 0:
            return self.vectors
        keep = self.weights >= self.cfg.min_weight_fraction * self.weights.sum()
        return self.vectors[keep]


def road_similarity(features: np.ndarray, prototypes: np.ndarray) -> np.ndarray:
    """(F,H,W) features, (K,F) prototypes -> (H,W) float32 max_k cos(f(u), p_k), clipped to [0,1]."""
    f, h, w = features.shape
    if len(prototypes) == 0:
        return np.zeros((h, w), np.float32)
    flat = features.reshape(f, h * w)
    # einsum's own loop, not BLAS: OpenBLAS's sgemm for a (K,F) x (F,HW) product splits its work by the thread
    # count, so `@` gave features whose last bits (and metrics at 1e-9 m) differ at 1 and at 2 threads
    dots = np.einsum("kf,fp->kp", _unit(prototypes).astype(np.float32), flat)  # (K, HW)
    norms = np.sqrt(np.einsum("ij,ij->j", flat, flat)) + _EPS
    return np.clip(dots.max(axis=0) / norms, 0.0, 1.0).reshape(h, w).astype(np.float32)


FeatureNorm = Literal["none", "center", "standardize"]


def normalize_features(
    features: np.ndarray, valid: np.ndarray | None = None, mode: FeatureNorm = "standardize"
) -> np.ndarray:
    """Per-image normalization of a (F,H,W) feature map before cosine similarity, statistics over `valid`
    (H,W) bool pixels (all when None): "center" subtracts the mean feature; "standardize" also divides each
    channel by its standard deviation (a diagonal whitening: without it, the few high-variance channels,
    mostly brightness, dominate the cosine). Returns a new float32 array ("none": the input)."""
    if mode == "none":
        return features
    f = features.shape[0]
    flat = features.reshape(f, -1).astype(np.float32, copy=False)
    # statistics as matrix-vector products with the 0/1 valid vector (no masked copy of the F x HW map;
    # float32 BLAS accumulation, relative error ~1e-5 on 250k pixels): 5x faster than masked numpy means
    w = np.ones(flat.shape[1], np.float32) if valid is None else valid.reshape(-1).astype(np.float32)
    n = float(w.sum())
    if n == 0:
        return np.zeros_like(features)
    mu = (flat @ w) / n
    out = flat - mu[:, None]
    if mode == "standardize":
        sd = np.sqrt(np.maximum(((out * out) @ w) / n, 0.0))
        out /= (sd + 1e-3)[:, None]  # absolute floor: a (nearly) dead ReLU channel is not blown up to noise
    elif mode != "center":
        raise ValueError(f"feature norm {mode!r}: use 'none', 'center' or 'standardize'")
    return out.reshape(features.shape)


def polyline_pixels(colrow_px: np.ndarray, half_width_px: float, step_px: float = 1.0) -> np.ndarray:
    """Pixels covered by a polyline swept with a half width.

    (N,2) [col,row] vertices -> (M,2) float [col,row].

    The polyline is resampled every `step_px` along its length; at each sample, points at lateral offsets
    -half_width..+half_width (every step_px) are added. Degenerate (N<2) input gives the points themselves.
    """
    p = np.asarray(colrow_px, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return p.copy()
    seg = np.diff(p, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    keep = seg_len > 1e-9
    if not keep.any():
        return p[:1].copy()
    a, seg, seg_len = p[:-1][keep], seg[keep], seg_len[keep]
    s0 = np.concatenate([[0.0], np.cumsum(seg_len)])
    t = np.append(np.arange(0.0, s0[-1], step_px), s0[-1])  # arc length of the samples
    k = np.clip(np.searchsorted(s0, t, side="right") - 1, 0, len(seg) - 1)  # segment of each sample
    d = seg[k] / seg_len[k, None]
    c = a[k] + d * (t - s0[k])[:, None]
    normal = d[:, ::-1] * np.array([-1.0, 1.0])
    n = int(np.floor(half_width_px / step_px))
    offsets = np.arange(-n, n + 1) * step_px
    return (c[:, None, :] + offsets[None, :, None] * normal[:, None, :]).reshape(-1, 2)


def sample_features(
    features: np.ndarray, colrow_px: np.ndarray, valid: np.ndarray | None = None
) -> np.ndarray:
    """Nearest-pixel feature vectors: (F,H,W), (M,2) [col,row] -> (M',F), dropping points outside the image
    or where `valid` (H,W) bool is False. Duplicate pixels are kept once (first occurrence order)."""
    f, h, w = features.shape
    cr = np.rint(np.asarray(colrow_px, dtype=np.float64).reshape(-1, 2)).astype(np.intp)
    inside = (cr[:, 0] >= 0) & (cr[:, 0] < w) & (cr[:, 1] >= 0) & (cr[:, 1] < h)
    cr = cr[inside]
    if valid is not None:
        cr = cr[valid[cr[:, 1], cr[:, 0]]]
    lin = cr[:, 1] * w + cr[:, 0]
    _, first = np.unique(lin, return_index=True)
    lin = lin[np.sort(first)]
    return features.reshape(f, h * w)[:, lin].T.copy()
