"""Noise primitives shared by the sensor models. All randomness comes from a passed `numpy.random.Generator`.

Conventions (IEEE Std 952-1997 / Kalibr's IMU noise model, the one most VIO/LIO packages use):

- White noise of *density* sigma_c (unit/sqrt(Hz)) sampled at rate f has per-sample std sigma_c * sqrt(f).
- A bias random walk of density sigma_b (unit/s/sqrt(Hz) = unit/sqrt(s)) advanced by dt seconds gets an
  increment of std sigma_b * sqrt(dt).
"""

from __future__ import annotations

import numpy as np


def discrete_white_std(density_per_sqrt_hz: float, rate_hz: float) -> float:
    """Per-sample standard deviation of white noise with the given continuous density sampled at `rate_hz`."""
    if rate_hz <= 0.0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    return float(density_per_sqrt_hz) * float(np.sqrt(rate_hz))


def random_walk(
    start: np.ndarray, dt_s: np.ndarray, rw_density: float, rng: np.random.Generator
) -> np.ndarray:
    """A Wiener process sampled after each of M steps.

    start: (D,) value before the first step; dt_s: (M,) step lengths in seconds (>= 0); rw_density: std of
    the increment per sqrt(second). Returns (M,D), the value after step k:
    start + sum_{i<=k} rw_density * sqrt(dt_i) * N(0,1).
    """
    start = np.asarray(start, dtype=np.float64)
    dt_s = np.asarray(dt_s, dtype=np.float64)
    if np.any(dt_s < 0.0):
        raise ValueError("random_walk: time steps must be non-negative (are the timestamps increasing?)")
    steps = rng.standard_normal((len(dt_s), start.shape[0])) * (rw_density * np.sqrt(dt_s))[:, None]
    return start[None, :] + np.cumsum(steps, axis=0)


def dropout_mask(n: int, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """(n,) bool, True where a measurement is kept (each lost independently with probability `fraction`)."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"dropout fraction must lie in [0, 1], got {fraction}")
    return rng.random(n) >= fraction
