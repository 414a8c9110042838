"""IMU model: gyro and accelerometer from the vehicle's true motion, with white noise and bias random walks.

Measurement model (the standard continuous-time model of Kalibr / IEEE Std 952-1997, used by FAST-LIO and most
LIO/VIO packages):

    gyro_k  = omega_imu_k + b_g,k + n_g,k           n_g ~ N(0, (sigma_g * sqrt(rate))^2)
    accel_k = R_map_imu_k^T (a_map_k - g) + b_a,k + n_a,k,   g = (0, 0, -9.81) m/s^2
    b_k     = b_{k-1} + sigma_bw * sqrt(t_k - t_{k-1}) * N(0, 1)     (bias random walk)

so an IMU at rest reads +9.81 m/s^2 on its up axis (specific force). Initial biases are drawn once, at
construction, from N(0, bias_initial_std^2) (turn-on bias). The model is stateful: biases continue across
`measure` calls, and timestamps must keep increasing.

Defaults (sim.scenario.ImuConfig) follow the Xsens MTi-630 datasheet (MTi 600-series datasheet, 2020):
gyro noise density 0.007 deg/s/sqrt(Hz) = 1.2e-4 rad/s/sqrt(Hz), accelerometer noise density 60 ug/sqrt(Hz) =
5.9e-4 m/s^2/sqrt(Hz), in-run bias stability 8 deg/h and 10 ug. Bias instability is a flicker process, not a
random walk; the random-walk densities used here (2e-5 rad/s^2/sqrt(Hz), 1e-4 m/s^3/sqrt(Hz)) are deliberately
larger than the datasheet's instability, as Kalibr's guide recommends when an estimator models the bias as a
random walk (its bias drifts about 40 deg/h and 1 mg over 100 s).
"""

from __future__ import annotations

import logging

import numpy as np

from sim.scenario import ImuConfig
from sim.sensors.noise import discrete_white_std, random_walk
from simimap.types import ImuSamples

log = logging.getLogger(__name__)

GRAVITY_MAP_M_S2 = np.array([0.0, 0.0, -9.81])  # gravity in the map frame (z up)


class ImuModel:
    """A stateful 6-axis IMU (see the module docstring for the model and its sources).

    cfg: rate and noise densities; rng: the generator of every random number of this IMU (initial biases are
    drawn from it here, noise and bias steps in `measure`).
    """

    def __init__(self, cfg: ImuConfig, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(
                f"rng must be a numpy.random.Generator (np.random.default_rng(seed)), got {type(rng)}")
        self.cfg = cfg
        self._rng = rng
        self._bias_gyro = rng.standard_normal(3) * cfg.gyro_bias_initial_std_rad_s
        self._bias_accel = rng.standard_normal(3) * cfg.accel_bias_initial_std_m_s2
        self._last_t_s: float | None = None
        self._gyro_std = discrete_white_std(cfg.gyro_noise_density_rad_s_sqrt_hz, cfg.rate_hz)
        self._accel_std = discrete_white_std(cfg.accel_noise_density_m_s2_sqrt_hz, cfg.rate_hz)

    @property
    def bias_gyro_rad_s(self) -> np.ndarray:
        """(3,) current gyro bias (after the last sample), IMU frame. Truth, for tests and oracles."""
        return self._bias_gyro.copy()

    @property
    def bias_accel_m_s2(self) -> np.ndarray:
        """(3,) current accelerometer bias (after the last sample), IMU frame."""
        return self._bias_accel.copy()

    def measure(
        self, t_s: np.ndarray, R_map_imu: np.ndarray, omega_imu_rad_s: np.ndarray, a_map_m_s2: np.ndarray
    ) -> ImuSamples:
        """Noisy samples from the true motion at M instants.

        t_s: (M,) increasing times (s), later than any previous call's; R_map_imu: (M,3,3) IMU orientation in
        the map frame; omega_imu_rad_s: (M,3) true angular velocity in the IMU frame; a_map_m_s2: (M,3) true
        linear acceleration of the IMU in the map frame (no gravity). Returns ImuSamples in the IMU frame.
        """
        t = np.asarray(t_s, dtype=np.float64)
        M = t.shape[0] if t.ndim == 1 else -1
        R = np.asarray(R_map_imu, dtype=np.float64)
        w = np.asarray(omega_imu_rad_s, dtype=np.float64)
        a = np.asarray(a_map_m_s2, dtype=np.float64)
        if t.ndim != 1 or R.shape != (M, 3, 3) or w.shape != (M, 3) or a.shape != (M, 3):
            raise ValueError(
                "ImuModel.measure expects t_s (M,), R_map_imu (M,3,3), omega_imu_rad_s (M,3), "
                f"a_map_m_s2 (M,3); "
                f"got {t.shape}, {R.shape}, {w.shape}, {a.shape}"
            )
        if M == 0:
            return ImuSamples.empty()
        if M > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("ImuModel.measure: t_s must be strictly increasing")
        if self._last_t_s is not None and t[0] <= self._last_t_s:
            raise ValueError(
                f"ImuModel.measure: t_s[0] = {t[0]} is not after the previous call's last sample "
                f"({self._last_t_s}); the IMU is stateful, feed it in time order (or make a new ImuModel)"
            )
        prev = t[0] if self._last_t_s is None else self._last_t_s
        dt = np.diff(np.concatenate([[prev], t]))  # first sample ever: dt = 0, bias = initial bias
        b_g = random_walk(self._bias_gyro, dt, self.cfg.gyro_bias_random_walk_rad_s2_sqrt_hz, self._rng)
        b_a = random_walk(self._bias_accel, dt, self.cfg.accel_bias_random_walk_m_s3_sqrt_hz, self._rng)
        n_g = self._rng.standard_normal((M, 3)) * self._gyro_std
        n_a = self._rng.standard_normal((M, 3)) * self._accel_std
        specific_force = np.einsum("mji,mj->mi", R, a - GRAVITY_MAP_M_S2)  # R^T (a - g)
        self._bias_gyro, self._bias_accel = b_g[-1].copy(), b_a[-1].copy()
        self._last_t_s = float(t[-1])
        return ImuSamples(t_s=t.copy(), gyro_rad_s=w + b_g + n_g, accel_m_s2=specific_force + b_a + n_a)
