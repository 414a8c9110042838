"""ImuModel: known-answer specific force, and noise/bias statistics against the configuration."""

from __future__ import annotations

import numpy as np
import pytest

from sim.scenario import ImuConfig
from sim.sensors.imu import ImuModel

QUIET = ImuConfig(
    gyro_noise_density_rad_s_sqrt_hz=0.0, gyro_bias_random_walk_rad_s2_sqrt_hz=0.0,
    accel_noise_density_m_s2_sqrt_hz=0.0, accel_bias_random_walk_m_s3_sqrt_hz=0.0,
    gyro_bias_initial_std_rad_s=0.0, accel_bias_initial_std_m_s2=0.0,
)


def _still(m: int, rate_hz: float, t0: float = 0.0):
    t = t0 + np.arange(m) / rate_hz
    return t, np.tile(np.eye(3), (m, 1, 1)), np.zeros((m, 3)), np.zeros((m, 3))


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def allan_deviation(x: np.ndarray, rate_hz: float, tau_s: float) -> float:
    """Overlapping Allan deviation of a rate signal x (N,) at averaging time tau (IEEE Std 952)."""
    m = int(round(tau_s * rate_hz))
    theta = np.concatenate([[0.0], np.cumsum(x)]) / rate_hz
    d = theta[2 * m:] - 2 * theta[m:-m] + theta[: -2 * m]
    return float(np.sqrt(np.mean(d**2) / (2 * tau_s**2)))


def test_specific_force_known_answers():
    imu = ImuModel(QUIET, np.random.default_rng(0))
    t = np.array([0.0, 0.005, 0.010])
    R = np.stack([np.eye(3), _rot_x(np.pi / 2), np.eye(3)])
    a = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    w = np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    s = imu.measure(t, R, w, a)
    np.testing.assert_allclose(s.accel_m_s2[0], [0, 0, 9.81])  # level at rest: +g up
    np.testing.assert_allclose(s.accel_m_s2[1], [0, 9.81, 0], atol=1e-12)  # rolled 90 deg: up is IMU +y
    np.testing.assert_allclose(s.accel_m_s2[2], [2.0, 0, 9.81])
    np.testing.assert_array_equal(s.gyro_rad_s, w)
    np.testing.assert_array_equal(s.t_s, t)


def test_white_noise_std_matches_density_times_sqrt_rate():
    cfg = QUIET.model_copy(update={"gyro_noise_density_rad_s_sqrt_hz": 1.2e-4,
                                   "accel_noise_density_m_s2_sqrt_hz": 6.0e-4})
    imu = ImuModel(cfg, np.random.default_rng(1))
    s = imu.measure(*_still(100_000, cfg.rate_hz))
    np.testing.assert_allclose(s.gyro_rad_s.std(axis=0), 1.2e-4 * np.sqrt(200.0), rtol=0.02)
    np.testing.assert_allclose((s.accel_m_s2 - [0, 0, 9.81]).std(axis=0), 6.0e-4 * np.sqrt(200.0), rtol=0.02)
    assert np.abs(s.gyro_rad_s.mean(axis=0)).max() < 5 * 1.2e-4 * np.sqrt(200.0) / np.sqrt(100_000)


def test_bias_random_walk_increments_and_initial_bias():
    cfg = QUIET.model_copy(update={"gyro_bias_random_walk_rad_s2_sqrt_hz": 2e-5,
                                   "accel_bias_random_walk_m_s3_sqrt_hz": 1e-4})
    imu = ImuModel(cfg, np.random.default_rng(2))
    s = imu.measure(*_still(50_000, cfg.rate_hz))
    dt = 1.0 / cfg.rate_hz
    np.testing.assert_allclose(np.diff(s.gyro_rad_s, axis=0).std(axis=0), 2e-5 * np.sqrt(dt), rtol=0.03)
    np.testing.assert_allclose(np.diff(s.accel_m_s2, axis=0).std(axis=0), 1e-4 * np.sqrt(dt), rtol=0.03)
    # Turn-on biases across many IMUs.
    cfg0 = QUIET.model_copy(update={"gyro_bias_initial_std_rad_s": 5e-4, "accel_bias_initial_std_m_s2": 2e-2})
    b = np.array([ImuModel(cfg0, np.random.default_rng(100 + i)).measure(*_still(1, 200.0)).gyro_rad_s[0]
                  for i in range(1500)])
    np.testing.assert_allclose(b.std(axis=0), 5e-4, rtol=0.08)


def test_allan_deviation_shows_white_noise_and_random_walk():
    """Allan deviation: N/sqrt(tau) at short tau (angle random walk), K*sqrt(tau/3) at long tau."""
    N, K, rate = 2e-3, 2e-3, 100.0
    cfg = QUIET.model_copy(update={"rate_hz": rate, "gyro_noise_density_rad_s_sqrt_hz": N,
                                   "gyro_bias_random_walk_rad_s2_sqrt_hz": K})
    imu = ImuModel(cfg, np.random.default_rng(3))
    g = imu.measure(*_still(400_000, rate)).gyro_rad_s  # 4000 s
    for tau, expect, tol in [(0.05, N / np.sqrt(0.05), 0.05), (100.0, K * np.sqrt(100.0 / 3), 0.25)]:
        # The other term adds in quadrature (K*sqrt(tau/3) or N/sqrt(tau)).
        full = np.sqrt(expect**2 + (K * np.sqrt(tau / 3)) ** 2 if tau < 1 else expect**2 + N**2 / tau)
        ad = np.mean([allan_deviation(g[:, i], rate, tau) for i in range(3)])
        assert abs(ad / full - 1) < tol, (tau, ad, full)


def test_bias_continues_across_calls_and_time_must_increase():
    cfg = QUIET.model_copy(update={"gyro_bias_random_walk_rad_s2_sqrt_hz": 1e-3,
                                   "gyro_bias_initial_std_rad_s": 1e-2})
    imu = ImuModel(cfg, np.random.default_rng(4))
    a = imu.measure(*_still(2000, 200.0))
    b = imu.measure(*_still(2000, 200.0, t0=10.0))
    # Across the call boundary the bias steps by one increment, not by a fresh draw.
    jump = np.abs(b.gyro_rad_s[0] - a.gyro_rad_s[-1])
    assert np.all(jump < 6 * 1e-3 * np.sqrt(0.005))
    np.testing.assert_array_equal(imu.bias_gyro_rad_s, b.gyro_rad_s[-1])
    with pytest.raises(ValueError, match="not after the previous"):
        imu.measure(*_still(10, 200.0, t0=5.0))
    with pytest.raises(ValueError, match="strictly increasing"):
        t, R, w, acc = _still(10, 200.0, t0=100.0)
        imu.measure(t[::-1], R, w, acc)


def test_same_seed_same_samples_and_shapes_checked():
    cfg = ImuConfig()
    a = ImuModel(cfg, np.random.default_rng(7)).measure(*_still(100, 200.0))
    b = ImuModel(cfg, np.random.default_rng(7)).measure(*_still(100, 200.0))
    np.testing.assert_array_equal(a.gyro_rad_s, b.gyro_rad_s)
    np.testing.assert_array_equal(a.accel_m_s2, b.accel_m_s2)
    assert len(ImuModel(cfg, np.random.default_rng(0)).measure(*_still(0, 200.0))) == 0
    with pytest.raises(ValueError, match=r"R_map_imu \(M,3,3\)"):
        t, R, w, acc = _still(5, 200.0)
        ImuModel(cfg, np.random.default_rng(0)).measure(t, R[:, :2], w, acc)
    with pytest.raises(TypeError, match="Generator"):
        ImuModel(cfg, 7)  # type: ignore[arg-type]
