"""Low-level drive of the UGV: (steer, speed) command -> actuator controls (Ackermann steering, wheel speeds).

The vehicle's own controllers, as on a real drive-by-wire platform: the steering angle of a virtual bicycle
front wheel is turned into left/right knuckle angles by Ackermann geometry, and the commanded speed into four
wheel-speed set points (each wheel's own turning radius) corrected by a PI cruise loop on the measured
forward speed (wheels slip on dirt and slopes).

Real steering is not perfect, and that is what gives a route follower its tracking error of tens of
centimetres: the steering actuator follows its set point with a lag (`steer_lag_s`) and the wheels' actual
angle carries a slowly wandering offset (alignment error, play, tyre side slip on a cambered trail), modelled
as an Ornstein-Uhlenbeck process (std `steer_offset_std_rad`, correlation time `steer_offset_tau_s`) drawn
from the Generator given at reset.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.ugv import constants as C

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UgvGeometry:
    """Geometry read from the compiled model (metres, radians)."""

    wheelbase_m: float
    track_m: float
    wheel_radius_m: float
    max_steer_rad: float
    rear_axle_x_m: float  # x of the rear axle in the base frame (pure pursuit's reference point)

    @staticmethod
    def from_model(model: mujoco.MjModel) -> UgvGeometry:
        def body_pos(name: str) -> np.ndarray:
            return model.body_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)]

        fl, rl, fr = body_pos("susp_fl"), body_pos("susp_rl"), body_pos("susp_fr")
        tyre = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, C.wheel_geom("fl"))
        steer = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, C.steer_actuator("fl"))
        return UgvGeometry(
            wheelbase_m=float(fl[0] - rl[0]),
            track_m=float(fl[1] - fr[1]),
            wheel_radius_m=float(model.geom_size[tyre, 0]),
            max_steer_rad=float(model.actuator_ctrlrange[steer, 1]),
            rear_axle_x_m=float(rl[0]),
        )


class UgvDrive:
    """Writes `data.ctrl` for a (steer_rad, speed_m_s) command; keeps the cruise loop's integrator.

    steer_rad: bicycle-model front wheel angle (positive = left turn), clipped to the knuckles' range.
    speed_m_s: forward speed set point (negative reverses).
    """

    kp_speed = 0.6  # (rad/s wheel) per (m/s) error, on top of the feed-forward v / r
    ki_speed = 0.8
    i_limit_m_s = 2.0
    accel_m_s2 = 1.2  # set-point ramp: comfortable off-road acceleration / braking
    brake_m_s2 = 2.5
    steer_lag_s = 0.15  # first-order lag of the steering actuator
    steer_offset_std_rad = float(np.deg2rad(0.8))
    steer_offset_tau_s = 20.0

    def __init__(self, model: mujoco.MjModel) -> None:
        self.geometry = UgvGeometry.from_model(model)

        def aid(name: str) -> int:
            i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            if i < 0:
                raise ValueError(f"the model has no actuator {name!r}; is sim/ugv/ugv.xml in the scene?")
            return i

        self._steer = np.array([aid(C.steer_actuator(w)) for w in C.FRONT_WHEELS])
        self._drive = np.array([aid(C.drive_actuator(w)) for w in C.WHEELS])
        self._base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, C.BASE_BODY)
        self._integral = 0.0
        self._v_ref = 0.0
        self._steer_state = 0.0
        self._offset = 0.0
        self._rng: np.random.Generator | None = None

    def reset(self, rng: np.random.Generator | None = None) -> None:
        """Zero the controller states; rng draws the steering offset (None: ideal steering, no offset)."""
        self._integral = 0.0
        self._v_ref = 0.0
        self._steer_state = 0.0
        self._rng = rng
        self._offset = float(rng.standard_normal() * self.steer_offset_std_rad) if rng is not None else 0.0

    def forward_speed(self, data: mujoco.MjData) -> float:
        """Speed of the base origin along the base x axis (m/s); the free joint's qvel[0:3] is its linear
        velocity in the world frame."""
        R = data.xmat[self._base].reshape(3, 3)
        return float(R[:, 0] @ data.qvel[0:3])

    def apply(self, data: mujoco.MjData, steer_rad: float, speed_m_s: float, dt_s: float) -> None:
        g = self.geometry
        a = min(dt_s / self.steer_lag_s, 1.0)
        self._steer_state += a * (float(steer_rad) - self._steer_state)
        if self._rng is not None:  # exact OU discretisation
            phi = math.exp(-dt_s / self.steer_offset_tau_s)
            self._offset = phi * self._offset + self.steer_offset_std_rad * math.sqrt(1 - phi**2) * float(
                self._rng.standard_normal()
            )
        delta = _clip(self._steer_state + self._offset, g.max_steer_rad)
        # Ackermann: both front wheels point at the same turning centre on the rear axle line.
        if abs(delta) < 1e-4:
            left = right = delta
            radius = np.inf
        else:
            radius = g.wheelbase_m / np.tan(delta)  # signed: > 0 turning left
            left = float(np.arctan(g.wheelbase_m / (radius - g.track_m / 2)))
            right = float(np.arctan(g.wheelbase_m / (radius + g.track_m / 2)))
        data.ctrl[self._steer] = [left, right]

        v = self.forward_speed(data)
        up = self.accel_m_s2 if abs(speed_m_s) > abs(self._v_ref) else self.brake_m_s2
        self._v_ref += _clip(speed_m_s - self._v_ref, up * dt_s)
        speed_m_s = self._v_ref
        err = speed_m_s - v
        self._integral = _clip(self._integral + err * dt_s, self.i_limit_m_s)
        if abs(speed_m_s) < 0.05:
            self._integral = 0.0  # parked: hold the wheels
        v_set = speed_m_s + self.kp_speed * err + self.ki_speed * self._integral
        if abs(speed_m_s) < 0.05:
            v_set = 0.0
        # each wheel's path radius relative to the rear-axle turning centre
        if np.isfinite(radius):
            half = g.track_m / 2
            r_front_l = math.hypot(radius - half, g.wheelbase_m)
            r_front_r = math.hypot(radius + half, g.wheelbase_m)
            r_rear_l, r_rear_r = abs(radius - half), abs(radius + half)
            r_ref = abs(radius)
            scale = np.array([r_front_l, r_front_r, r_rear_l, r_rear_r]) / max(r_ref, 1e-6)
        else:
            scale = np.ones(4)
        data.ctrl[self._drive] = v_set * scale / g.wheel_radius_m


def _clip(x: float, limit: float) -> float:
    """x clipped to [-limit, limit] (a scalar: np.clip costs ~10 us a call in this 400 Hz loop)."""
    return float(min(max(x, -limit), limit))
