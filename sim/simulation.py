"""The simulation loop: World + MuJoCo scene + UGV + sensors -> a stream of simimap.types.Frame.

`Simulation.step_frame()` advances one LiDAR period. Physics runs at a small fixed timestep (an integer
fraction of the IMU period, at most `max_physics_dt_s`); each sensor samples at its own rate from the true
kinematics recorded at the physics substeps:

- LiDAR (rolling): the LiDAR pose at each azimuth column's firing time, interpolated between substeps
  (linear position, spherical-linear rotation), is handed to `sim.sensors.lidar.LidarSensor.scan`.
- IMU: at each IMU instant, the IMU site's orientation, angular velocity (IMU frame) and linear acceleration
  (map frame, no gravity; the mean over the last IMU period from the site's velocity difference, as a real
  IMU's anti-alias filter averages) go to `sim.sensors.imu.ImuModel.measure`.
- GNSS at its rate from the true base pose (`sim.sensors.gnss.GnssModel`), cameras at theirs
  (`sim.sensors.camera.CameraRig`), skipped if `sensors.cameras_enabled` is False.

Faults (`scenario.faults`, sim.faults) act on what the sensors deliver, after the realism hooks: the scan, images
and IMU samples of each frame (sim.faults.inject.FrameFaults), the GNSS fixes (in the GNSS model), and whole frames
dropped or held back (a late frame is delivered after the frames that overtake it, so `step_frame` may then
advance several periods, or none).

All randomness comes from numpy Generators spawned from the seed (one per sensor, one for the steering's
imperfections, sim.ugv.drive), so the same scenario and seed give the same frames. The vehicle is driven by
the pure-pursuit route follower unless a command (steer_rad, speed_m_s) is passed. The run is `done` when
the route end is reached, the scenario's duration is over, or the vehicle is stuck or rolled over (`failure`
says which; stepping a done simulation raises).
"""

from __future__ import annotations

import logging
from collections import deque

import mujoco
import numpy as np
from pydantic import field_validator
from scipy.spatial.transform import Rotation, Slerp

from sim.control import FollowerOutput, RouteFollower
from sim.faults.inject import FrameFaults
from sim.realism.calibration import set_camera_mounts
from sim.realism.route import follower_offsets
from sim.realism.sensors import FieldSensors
from sim.realism.wind import CrownSway, SceneSway
from sim.scenario import Scenario
from sim.ugv import constants as C
from sim.ugv.drive import UgvDrive
from sim.ugv.mounts import lidar_pose_base
from sim.world.build import build_scene
from sim.world.ground_cover import GroundVegetation
from sim.world.model import World
from sim.world.scene import Scene, SceneConfig
from simimap.config import Config
from simimap.types import CameraImage, Frame, ImuSamples, SensorRig, TruthState

log = logging.getLogger(__name__)


class SimulationConfig(Config):
    max_physics_dt_s: float = 0.0025
    control_period_s: float = 0.01  # route follower and cruise loop rate (100 Hz)
    settle_s: float = 0.6  # the vehicle settles on its suspension (brakes on) before t = 0
    spawn_drop_m: float = 0.05  # start this far above the resting height
    stuck_after_s: float = 12.0  # commanded to move but slower than stuck_speed for this long -> stuck
    stuck_speed_m_s: float = 0.3
    rollover_tilt_deg: float = 55.0  # base z axis this far from vertical -> rolled over
    # render the cameras in a worker process, overlapping the LiDAR and physics (2 cores: ~1.5x faster)
    render_process: bool = False
    # the cameras simulated (names of sim.ugv.constants.CAMERAS), None: all six. A run that localizes by day
    # needs only the RGB ones (at night the IR ones): the others' images would be rendered and never read
    cameras: tuple[str, ...] | None = None

    @field_validator("cameras")
    @classmethod
    def _known_cameras(cls, v: tuple[str, ...] | None) -> tuple[str, ...] | None:
        if v is not None:
            unknown = [n for n in v if n not in C.CAMERAS]
            if unknown or not v:
                raise ValueError(f"cameras must name some of {C.CAMERAS}, got {v}")
            v = tuple(n for n in C.CAMERAS if n in v)  # the rig's order, whatever order they were given in
        return v


class SimulationError(RuntimeError):
    """The simulation cannot go on (vehicle stuck or rolled over, or stepped after done)."""


class Simulation:
    """One simulated drive of a scenario. See the module docstring.

    scenario: the validated scenario; world: a prebuilt World (default: `generate_world(scenario)`);
    seed: sensor-noise seed (default: scenario.seed).
    """

    def __init__(
        self,
        scenario: Scenario,
        world: World | None = None,
        seed: int | None = None,
        cfg: SimulationConfig | None = None,
        scene_cfg: SceneConfig | None = None,
    ) -> None:
        from sim.sensors.gnss import GnssModel
        from sim.sensors.lidar import LidarSensor, beam_elevations_rad

        self.scenario = scenario
        self.cfg = cfg or SimulationConfig()
        if world is None:
            from sim.world.generate import generate_world

            world = generate_world(scenario)
        self.world = world
        scene_cfg = scene_cfg or SceneConfig()
        render_scene_cfg = scene_cfg
        self._seed = scenario.seed if seed is None else int(seed)
        if not scenario.sensors.cameras_enabled or self.cfg.render_process:
            # nothing will be drawn: skip the render tiles and their ground textures (most of the build time)
            scene_cfg = scene_cfg.model_copy(update={"render_terrain": False})
        s = scenario.sensors
        # one ground-vegetation layer for the LiDAR and the render terrain (0.1-1.2 s and up to 0.2 GB each)
        # the layer is on or off by the realism profile unless the key is set (Scenario.ground_vegetation)
        lidar_cfg = s.lidar.model_copy(update={"ground_vegetation": scenario.ground_vegetation})
        vegetation = GroundVegetation.of_world(world) if lidar_cfg.ground_vegetation else None
        self.scene: Scene = build_scene(
            world, scenario.drive.season, scenario.drive.time_of_day, scene_cfg, vegetation=vegetation)
        self.model = self.scene.physics_model
        self._lidar_period = 1.0 / s.lidar.rate_hz
        self._imu_period = 1.0 / s.imu.rate_hz
        k = int(np.ceil(self._imu_period / self.cfg.max_physics_dt_s - 1e-9))
        self.model.opt.timestep = self._imu_period / k
        self.dt = float(self.model.opt.timestep)
        self.data = mujoco.MjData(self.model)
        self.drive = UgvDrive(self.model)
        g = self.drive.geometry
        # the driver follows the real trail (never the localizer's prior route), wandering across it in the field
        self.follower = RouteFollower(
            world.route_xy_map_m, scenario.drive.speed_m_s, g.wheelbase_m, g.rear_axle_x_m, g.max_steer_rad,
            lateral_offset_m=follower_offsets(world.route_xy_map_m, scenario.realism.map_realism, scenario.seed),
        )
        # realism hooks: the vehicle's calibration residuals and IMU systematics, the wind's sway (sim.realism)
        self.realism = FieldSensors(scenario.realism, s.lidar.beams, C.CAMERAS, self._imu_period, self._seed)
        sway = self.realism.crown_sway(world.objects)
        self.lidar = LidarSensor(world, lidar_cfg, lidar_pose_base(s.lidar), vegetation=vegetation,
                                 true_elevations_rad=self.realism.calibration.true_elevations_rad(
                                     beam_elevations_rad(s.lidar)),
                                 returns=self.realism.lidar_returns(world, s.lidar, vegetation), sway=sway)
        self.gnss = GnssModel(s.gnss, s.gnss_outages, world.geo, scenario.faults)  # with its sim.faults events
        self.cameras = None
        self._scene_sway: SceneSway | None = None  # the crowns the in-process cameras see swaying
        if s.cameras_enabled:
            self._make_cameras(render_scene_cfg, sway)
        self._cam_pending_t = 0.0
        m = self.model
        self._base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, C.BASE_BODY)
        self._lidar_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, C.LIDAR_SITE)
        self._imu_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, C.IMU_SITE)
        T_base_imu = np.eye(4)
        T_base_imu[:3, 3] = m.site_pos[self._imu_site]
        self._rig = SensorRig(
            lidar=self.lidar.model,
            cameras=self.cameras.models if self.cameras else (),
            T_base_imu=T_base_imu,
            imu_rate_hz=s.imu.rate_hz,
        )
        self.reset(self._seed)

    def _make_cameras(self, render_scene_cfg: SceneConfig, sway: CrownSway | None) -> None:
        """The RGB and IR cameras at their true mounts (the rig keeps the believed ones), in this process or in a
        render worker, with the crowns swaying where the wind has them."""
        from sim.sensors.camera import CameraProcess, CameraRig, camera_models

        scenario, s = self.scenario, self.scenario.sensors
        mounts = self.realism.true_camera_mounts(camera_models(s.camera), lidar_pose_base(s.lidar))
        names = self.cfg.cameras or C.CAMERAS
        if self.cfg.render_process:
            self.cameras = CameraProcess(self.world, scenario.drive.season, scenario.drive.time_of_day,
                                         render_scene_cfg, s.camera, camera_mounts=mounts, sway=sway, names=names)
        else:
            self.cameras = CameraRig(self.scene, s.camera, names)
            set_camera_mounts(self.scene.model, *mounts)
            self._scene_sway = None if sway is None else SceneSway(self.scene.model, sway)
        self.realism.set_cameras(self.cameras.models, scenario.drive.season, scenario.drive.time_of_day)

    # --- public API ----------------------------------------------------------------------------------------
    def close(self) -> None:
        """Free the cameras' renderers (and stop the camera worker of `render_process`, freeing its memory)."""
        if self.cameras is not None:
            self.cameras.close()

    @property
    def rig(self) -> SensorRig:
        return self._rig

    @property
    def done(self) -> bool:
        """True when the drive is over and every frame is delivered (late frames included)."""
        return self._done and not self._ready

    @property
    def failure(self) -> str | None:
        """None, or why the run ended early ("stuck ...", "rolled over ...")."""
        return self._failure

    @property
    def truth(self) -> TruthState:
        """The exact base pose and velocity now."""
        return TruthState(t_s=self.t_s, T_map_base=self._T_map_base(), v_map_m_s=self.data.qvel[0:3].copy())

    @property
    def t_s(self) -> float:
        return float(self.data.time - self._t0)

    @property
    def progress_m(self) -> float:
        return self.follower.progress_m

    @property
    def cross_track_m(self) -> float:
        """Signed distance of the base origin from the route at the last control step (+ = left)."""
        return self._last_ctrl.cross_track_m if self._last_ctrl else 0.0

    def reset(self, seed: int | None = None) -> None:
        """Put the vehicle at the route start (at rest on its suspension) and restart every sensor stream.

        seed: the new seed of every random stream; None reuses the last one (the same run again).
        """
        from sim.sensors.imu import ImuModel

        seed = self._seed if seed is None else int(seed)
        self._seed = seed
        ss = np.random.SeedSequence(seed)
        lidar_ss, imu_ss, gnss_ss, drive_ss = ss.spawn(4)
        self._rng_lidar = np.random.default_rng(lidar_ss)
        self._rng_gnss = np.random.default_rng(gnss_ss)
        self.imu = ImuModel(self.scenario.sensors.imu, np.random.default_rng(imu_ss))
        self.realism.reset(seed)  # realism hook: its own run stream (spawn key 4), the four above unchanged
        if self.cameras is not None and self.cfg.render_process:
            self.cameras.collect(0.0)  # drop images still being rendered
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        route = self.world.route_xy_map_m
        self.follower.reset(0.0)
        yaw = self.follower.heading_at(2.0)
        start = route[0]
        self.scene.recenter_terrain(d, start, force=True)
        # rest height: lowest base z with all four wheels above the ground
        g = self.drive.geometry
        c, s = np.cos(yaw), np.sin(yaw)
        corners = np.array(
            [
                [g.wheelbase_m / 2, g.track_m / 2],
                [g.wheelbase_m / 2, -g.track_m / 2],
                [-g.wheelbase_m / 2, g.track_m / 2],
                [-g.wheelbase_m / 2, -g.track_m / 2],
            ]
        )
        xy = start + corners @ np.array([[c, s], [-s, c]])
        z = float(np.max(self.world.height_at(xy))) + self.cfg.spawn_drop_m
        d.qpos[0:3] = [start[0], start[1], z]
        d.qpos[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        self.drive.reset(np.random.default_rng(drive_ss))
        # settle with brakes on, before the clock starts
        n_settle = int(round(self.cfg.settle_s / self.dt))
        for _ in range(n_settle):
            self.drive.apply(d, 0.0, 0.0, self.dt)
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        self._t0 = float(d.time)
        self._index = 0
        self._done = False
        self._ready: deque[Frame] = deque()  # made and due, not yet returned (sim.faults: late frames)
        # injected faults (sim.faults), applied to what the sensors deliver; restarted with the drive
        self.faults = FrameFaults(self.scenario.faults, self.scenario.seed)
        self._failure: str | None = None
        self._last_ctrl: FollowerOutput | None = None
        self._next_ctrl_t = 0.0
        self._ctrl = (0.0, 0.0)
        self._slow_since: float | None = None
        self._imu_next = 1
        self._cam_next = 1  # first camera image and GNSS fix at the end of the first period
        self._gnss_next = 1
        self._v_imu_prev = self._site_velocity(self._imu_site)[1]
        self._check_warnings()

    def step_frame(self, command: tuple[float, float] | None = None) -> Frame:
        """Advance one LiDAR period and return what the sensors saw.

        command: (steer_rad, speed_m_s) for the drive (held over the period), or None for the route follower.
        Raises SimulationError if the simulation is already done. With frame faults (sim.faults) a call may
        advance several periods (frames dropped or held back) or none (a late frame delivered after the frames
        that overtook it); without them, exactly one.
        """
        if self.done:
            raise SimulationError(
                f"the simulation is done ({self._failure or 'route end reached'}); "
                "call reset() to start again"
            )
        while not self._ready:
            frame = self._make_frame(command)
            self._ready.extend(self.faults.deliver(frame, last=self._done))
        return self._ready.popleft()

    def _make_frame(self, command: tuple[float, float] | None) -> Frame:
        """One LiDAR period simulated: the frame as the sensors and their drivers deliver it (sim.faults applied
        to its scan, images and IMU samples)."""
        m, d = self.model, self.data
        s = self.scenario.sensors
        t_start = self._index * self._lidar_period
        t_end = (self._index + 1) * self._lidar_period
        n_sub = int(round((t_end - self.t_s) / self.dt))
        times = np.empty(n_sub + 1)
        pos = np.empty((n_sub + 1, 3))
        rot = np.empty((n_sub + 1, 3, 3))
        imu_t, imu_R, imu_w, imu_a = [], [], [], []
        images: list[CameraImage] = []
        gnss = None
        cam_period = 1.0 / s.camera.rate_hz
        gnss_period = 1.0 / s.gnss.rate_hz
        eps = 0.25 * self.dt
        for k in range(n_sub + 1):
            t = self.t_s
            times[k] = t
            pos[k] = d.site_xpos[self._lidar_site]
            rot[k] = d.site_xmat[self._lidar_site].reshape(3, 3)
            if self._imu_next * self._imu_period <= t + eps and k > 0:
                self._sample_imu(imu_t, imu_R, imu_w, imu_a)
            # realism hook: an image shows the scene at the middle of its exposure, camera_delay_s after its stamp
            cam_due = self._cam_next * cam_period + self.realism.camera_delay_s
            if self.cameras is not None and cam_due <= t + eps and t > t_start + eps:
                images.extend(self._capture_images(cam_period))
            if self._gnss_next * gnss_period <= t + eps and t > t_start + eps:
                gnss = self.gnss.measure(self._gnss_next * gnss_period, self._T_map_base(), self._rng_gnss)
                self._gnss_next += 1
            if k == n_sub:
                break
            if t >= self._next_ctrl_t - eps:
                self._control(command)
                self._next_ctrl_t += self.cfg.control_period_s
            self.drive.apply(d, self._ctrl[0], self._ctrl[1], self.dt)
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)
        self.scene.recenter_terrain(d, d.qpos[0:2])
        self._check_warnings()
        scan = self._lidar_scan(times, pos, rot, t_start, t_end)
        if self.cameras is not None and self.cfg.render_process:
            images.extend(self.cameras.collect(self._cam_pending_t))
        imu = (
            self.imu.measure(np.array(imu_t), np.array(imu_R), np.array(imu_w), np.array(imu_a))
            if imu_t
            else ImuSamples.empty()
        )
        # realism hooks: IMU systematics and stamps, image formation (identity under the ideal profile)
        imu = self.faults.imu(self.realism.imu_samples(imu))
        images = self.faults.images(self.realism.images(images))
        frame = Frame(
            index=self._index,
            t_s=float(t_end),
            scan=self.faults.scan(scan),
            images=images,
            imu=imu,
            gnss=gnss,
            truth=self.truth,
        )
        self._index += 1
        self._check_end()
        return frame

    # --- internals -----------------------------------------------------------------------------------------
    def _sample_imu(self, t_s: list, R: list, w: list, a: list) -> None:
        """Append the IMU site's true state at the next IMU tick (its rotation, body rate, finite-difference
        acceleration) to the frame's lists."""
        d = self.data
        w_imu, v_map = self._site_velocity(self._imu_site, local_angular=True)
        t_s.append(self._imu_next * self._imu_period)
        R.append(d.site_xmat[self._imu_site].reshape(3, 3).copy())
        w.append(w_imu)
        a.append((v_map - self._v_imu_prev) / self._imu_period)
        self._v_imu_prev = v_map
        self._imu_next += 1

    def _capture_images(self, cam_period_s: float) -> list[CameraImage]:
        """The cameras' images due now: rendered here, or (render_process) the worker's previous ones while it
        renders this state."""
        images: list[CameraImage] = []
        if self.cfg.render_process:  # the worker renders while the LiDAR is cast
            images.extend(self.cameras.collect(self._cam_pending_t))
            self.cameras.submit(self.data, self.t_s)
            self._cam_pending_t = self._cam_next * cam_period_s
        else:
            if self._scene_sway is not None:  # realism hook: the crowns where the wind has them now
                self._scene_sway.apply(self.t_s)
            images.extend(self.cameras.render(self.data, self._cam_next * cam_period_s))
        self._cam_next += 1
        return images

    def _T_map_base(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[self._base].reshape(3, 3)
        T[:3, 3] = self.data.xpos[self._base]
        return T

    def _site_velocity(self, site: int, local_angular: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(angular (3,), linear (3,)) velocity of a site: angular in the site frame if local_angular else
        map, linear in the map frame."""
        v = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, site, v, 0)
        w_map, lin = v[:3].copy(), v[3:].copy()
        if local_angular:
            w_map = self.data.site_xmat[site].reshape(3, 3).T @ w_map
        return w_map, lin

    def _control(self, command: tuple[float, float] | None) -> None:
        d = self.data
        T = self._T_map_base()
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        v = self.drive.forward_speed(d)
        out = self.follower.update(T[:2, 3], yaw, v)
        self._last_ctrl = out
        if command is None:
            self._ctrl = (out.steer_rad, out.speed_m_s)
        else:
            steer, speed = command
            if not (np.isfinite(steer) and np.isfinite(speed)):
                raise ValueError(f"command must be finite (steer_rad, speed_m_s), got {command}")
            self._ctrl = (float(steer), float(speed))
        # stuck detection: commanded to move, not moving
        if abs(self._ctrl[1]) > 0.5 and abs(v) < self.cfg.stuck_speed_m_s:
            if self._slow_since is None:
                self._slow_since = self.t_s
        else:
            self._slow_since = None

    def _check_warnings(self) -> None:
        d = self.data
        if not np.all(np.isfinite(d.qpos)) or not np.all(np.isfinite(d.qvel)):
            raise SimulationError(f"physics diverged (NaN/inf state) at t = {self.t_s:.3f} s")
        bad = [mujoco.mjtWarning(i).name for i in range(len(d.warning)) if d.warning[i].number > 0]
        if bad:
            log.warning("MuJoCo warnings at t = %.2f s: %s", self.t_s, bad)
            for i in range(len(d.warning)):
                d.warning[i].number = 0

    def _check_end(self) -> None:
        R = self.data.xmat[self._base].reshape(3, 3)
        tilt = np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))
        if tilt > self.cfg.rollover_tilt_deg:
            self._finish(
                f"rolled over (tilt {tilt:.0f} deg) at {self.progress_m:.0f} m, t = {self.t_s:.1f} s"
            )
        elif self._slow_since is not None and self.t_s - self._slow_since > self.cfg.stuck_after_s:
            self._finish(
                f"stuck at {self.progress_m:.0f} m of {self.follower.length_m:.0f} m, t = {self.t_s:.1f} s"
            )
        elif self._last_ctrl is not None and self._last_ctrl.done:
            self._done = True
            log.info("route end reached: %.0f m in %.1f s", self.progress_m, self.t_s)
        elif (
            self.scenario.drive.max_duration_s is not None and self.t_s >= self.scenario.drive.max_duration_s
        ):
            self._done = True

    def _finish(self, why: str) -> None:
        self._done = True
        self._failure = why
        log.error("simulation ended early: %s", why)

    def _lidar_scan(self, times: np.ndarray, pos: np.ndarray, rot: np.ndarray, t_start: float, t_end: float):
        C_cols = self.scenario.sensors.lidar.azimuth_steps
        t_cols = t_start + (np.arange(C_cols) + 1.0) * (t_end - t_start) / C_cols
        tc = np.clip(t_cols, times[0], times[-1])
        T = np.zeros((C_cols, 4, 4))
        T[:, 3, 3] = 1.0
        for i in range(3):
            T[:, i, 3] = np.interp(tc, times, pos[:, i])
        T[:, :3, :3] = Slerp(times, Rotation.from_matrix(rot))(tc).as_matrix()
        # realism hooks: the LiDAR sits at its true mount (the site is the believed one); per-beam range offsets
        T_true = self.realism.calibration.T_lidar_lidartrue
        if not np.array_equal(T_true, np.eye(4)):
            T = T @ T_true
        return self.realism.lidar_scan(self.lidar.scan(T, t_cols, self._rng_lidar))
