"""The UGV's 3 RGB + 3 IR cameras, rendered offscreen with mujoco.Renderer (EGL).

Calibration (`CameraRig.models`, simimap.types.CameraModel): K from the image width and horizontal field of
view (square pixels, principal point at the image centre in OpenCV's pixel convention) and T_base_cam in
OpenCV axes; MuJoCo's camera `fovy` is set from the same pinhole (sim.ugv.mounts.camera_intrinsics), so
projecting a 3D point with K and T_base_cam lands on the pixel the renderer drew.

IR cameras render the scene's thermal materials (emissive, lights off: the image is the thermal texture, as a
radiometric camera sees emitted, not reflected, radiation); RGB cameras see the sun by day and only the UGV's
lights at night. EGL contexts belong to the thread that made them (DESIGN.md), so the renderer is made lazily,
one per thread.
"""

from __future__ import annotations

import logging
import threading

import cv2
import mujoco
import numpy as np

from sim.scenario import CameraConfig, TimeOfDay
from sim.ugv import constants as C
from sim.ugv.mounts import R_MJCAM_CV, camera_intrinsics, camera_pose_base
from sim.world.scene import Scene
from simimap.types import CameraImage, CameraModel, Modality

log = logging.getLogger(__name__)

SKY_STEP_PX = 8  # the day sky's gradient is evaluated on this pixel grid and resized
IR_FOG_GREY = (0.08, 0.08, 0.08)  # distant ground in the IR image fades to this (cold atmosphere / sky)


def camera_models(cfg: CameraConfig, names: tuple[str, ...] = C.CAMERAS) -> tuple[CameraModel, ...]:
    """Calibration of the named cameras (constants.CAMERAS order by default)."""
    K, _ = camera_intrinsics(cfg)
    out = []
    for name in names:
        modality = Modality.IR if name in C.IR_CAMERAS else Modality.RGB
        side = name.split("_", 1)[1]
        T = camera_pose_base(cfg, C.CAMERA_SIDES.index(side), modality)
        out.append(
            CameraModel(
                name=name,
                modality=modality,
                width_px=cfg.width_px,
                height_px=cfg.height_px,
                K=K.copy(),
                T_base_cam=T,
                rate_hz=cfg.rate_hz,
            )
        )
    return tuple(out)


class CameraRig:
    """Renders the scene's cameras. One rig per Scene; renderers are made lazily, per thread."""

    def __init__(self, scene: Scene, cfg: CameraConfig, names: tuple[str, ...] = C.CAMERAS) -> None:
        self.scene = scene
        self.cfg = cfg
        self.models = camera_models(cfg, names)
        self._cam_ids = {}
        for cm in self.models:
            i = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_CAMERA, cm.name)
            if i < 0:
                raise ValueError(f"the scene has no camera {cm.name!r}; known: {C.CAMERAS}")
            self._cam_ids[cm.name] = i
        self._hfov = np.deg2rad(cfg.hfov_deg)
        self._rad_per_px = float(self._hfov / cfg.width_px)
        self._local = threading.local()
        self._rdata = mujoco.MjData(scene.model)  # render-model state, synced from the physics state
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 0
        self.option.geomgroup[C.GROUP_VEHICLE] = 1
        self.option.geomgroup[C.GROUP_VISIBLE] = 1
        self.option.sitegroup[:] = 0
        self.option.flags[mujoco.mjtVisFlag.mjVIS_LIGHT] = 0

    def _view(self, modality: Modality) -> _GlView:
        views = getattr(self._local, "views", None)
        if views is None:
            views = self._local.views = {}
        v = views.get(modality)
        if v is None:
            m = self.scene.model
            fog = m.vis.rgba.fog.copy()
            if modality is Modality.IR:
                # The GL context copies the fog colour when it is made: the IR context fades distant ground
                # into a cold (dark) haze, as the sky is cold in thermal IR; RGB fades into the sky's horizon.
                m.vis.rgba.fog[:3] = IR_FOG_GREY
            try:
                v = _GlView(m, self.cfg.width_px, self.cfg.height_px, self.scene.slot_version)
            finally:
                m.vis.rgba.fog[:] = fog
            views[modality] = v
        return v

    def close(self) -> None:
        """Free this thread's GL contexts."""
        for v in (getattr(self._local, "views", None) or {}).values():
            v.close()
        self._local.views = {}

    def sync(self, data: mujoco.MjData) -> mujoco.MjData:
        """Copy a physics (or render) state into the render model's data and compute its kinematics."""
        rd = self._rdata
        if data is rd:
            return rd
        if data.qpos.shape != rd.qpos.shape:
            raise ValueError(
                f"state has {data.qpos.shape[0]} qpos, the render model {rd.qpos.shape[0]}: "
                "pass the MjData of this scene's physics_model or model"
            )
        rd.qpos[:] = data.qpos
        rd.mocap_pos[:] = data.mocap_pos
        rd.mocap_quat[:] = data.mocap_quat
        mujoco.mj_kinematics(self.scene.model, rd)
        mujoco.mj_camlight(self.scene.model, rd)
        return rd

    def render_one(self, data: mujoco.MjData, name: str, synced: bool = False) -> np.ndarray:
        """(H,W,3) uint8 image of one camera at the state in `data` (MjData of the physics or render
        model)."""
        cm = next(c for c in self.models if c.name == name)
        cid = self._cam_ids[name]
        data = data if synced else self.sync(data)
        pos = data.cam_xpos[cid]
        fwd = -data.cam_xmat[cid].reshape(3, 3)[:, 2]  # MuJoCo cameras look along -z
        scene = self.scene
        scene.prepare_render(data, pos, fwd, self._hfov, cm.modality, self._rad_per_px)
        v = self._view(cm.modality)
        slot_tex = scene.slot_tex_ir if cm.modality is Modality.IR else scene.slot_tex_rgb
        v.upload_changed(slot_tex, scene.slot_mesh_ids, scene.slot_version)
        scn = v.update(data, cid, self.option)
        scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        scn.flags[mujoco.mjtRndFlag.mjRND_FOG] = 1
        scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        if cm.modality is Modality.IR:
            scn.nlight = 0  # emissive thermal materials only: no reflected light
            scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0  # the sky is cold: black background
        else:
            # MuJoCo's skybox costs ~25 % of a frame (a full-screen textured pass): draw none and paint the
            # background (exactly black: no lit surface is, with the sun's ambient term) with the sky's
            # gradient by each pixel's elevation. At night the sky is black anyway.
            scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        px = v.render()
        if cm.modality is Modality.IR:
            # the thermal materials are grey: one grey level in all three channels (OpenCV's conversions take
            # 0.5 ms where numpy's mean over the channel axis took 5 ms)
            px = cv2.cvtColor(cv2.cvtColor(px, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
        elif self.scene.time_of_day is TimeOfDay.DAY:
            self._paint_sky(px, data.cam_xmat[cid].reshape(3, 3))
        return px

    def _paint_sky(self, px: np.ndarray, R_map_mjcam: np.ndarray) -> None:
        """Fill the background pixels of a day RGB image (in place) with the sky gradient.

        The gradient is smooth: it is evaluated every SKY_STEP_PX pixels and resized (12 ms -> 1 ms per image;
        within a few grey levels of the per-pixel gradient, at the horizon)."""
        bg = cv2.inRange(px, (0, 0, 0), (0, 0, 0))  # 255 where nothing was drawn
        if not bg.any():
            return
        rays = self._rays_cv()  # (h,w,3) unit rays of every SKY_STEP_PX-th pixel in OpenCV camera axes
        up_cv = (R_map_mjcam @ R_MJCAM_CV)[2]  # map z axis expressed in the camera's OpenCV axes
        t = np.sqrt(np.clip(rays @ up_cv, 0.0, 1.0))[..., None]
        top = np.asarray(self.scene.sky_top_rgb) * 255.0
        hor = np.asarray(self.scene.sky_horizon_rgb) * 255.0
        coarse = np.clip(hor + t * (top - hor) + 0.5, 0.0, 255.0).astype(np.uint8)
        h, w = px.shape[:2]
        cv2.copyTo(cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR), bg, px)  # in place, where bg

    def _rays_cv(self) -> np.ndarray:
        """(h,w,3) unit viewing rays in OpenCV camera axes of the pixel grid every SKY_STEP_PX pixels, laid out
        so that cv2.resize to (W,H) puts each sample at its pixel (cached)."""
        if getattr(self, "_rays", None) is None:
            K = self.models[0].K
            W, H = self.cfg.width_px, self.cfg.height_px
            w, h = max(2, W // SKY_STEP_PX), max(2, H // SKY_STEP_PX)
            # cv2.resize maps output pixel x to input (x + 0.5) * w / W - 0.5: sample there
            u = (np.arange(w) + 0.5) * W / w - 0.5
            v = (np.arange(h) + 0.5) * H / h - 0.5
            uu, vv = np.meshgrid(u, v)
            d = np.stack([(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones(uu.shape)], axis=-1)
            self._rays = d / np.linalg.norm(d, axis=-1, keepdims=True)
        return self._rays

    def render(
        self, data: mujoco.MjData, t_s: float, names: tuple[str, ...] | None = None
    ) -> tuple[CameraImage, ...]:
        """Images of the named cameras (all by default), stamped t_s."""
        names = names or tuple(c.name for c in self.models)
        rd = self.sync(data)
        return tuple(
            CameraImage(t_s=float(t_s), camera=n, pixels=self.render_one(rd, n, synced=True)) for n in names
        )


class _GlView:
    """One offscreen GL context (EGL), its MjrContext and MjvScene, for one image size. Thread-bound."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, slot_version: np.ndarray) -> None:
        self.model = model
        self.gl = mujoco.GLContext(width, height)
        self.gl.make_current()
        self.con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.scn = mujoco.MjvScene(model, maxgeom=20000)
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self.rgb = np.zeros((height, width, 3), np.uint8)
        self.uploaded = slot_version.copy()  # the context uploaded every texture as it is now

    def upload_changed(self, slot_tex: np.ndarray, slot_meshes: np.ndarray, slot_version: np.ndarray) -> int:
        """Re-upload the slots (texture (K,), meshes (K,2)) whose data changed since this context last uploaded
        them."""
        changed = np.flatnonzero(slot_version != self.uploaded)
        if len(changed):
            self.gl.make_current()
            for k in changed:
                mujoco.mjr_uploadTexture(self.model, self.con, int(slot_tex[k]))
                for mesh_id in slot_meshes[k]:
                    mujoco.mjr_uploadMesh(self.model, self.con, int(mesh_id))
            self.uploaded[changed] = slot_version[changed]
        return len(changed)

    def update(self, data: mujoco.MjData, camera_id: int, option: mujoco.MjvOption) -> mujoco.MjvScene:
        self.cam.fixedcamid = camera_id
        mujoco.mjv_updateScene(self.model, data, option, None, self.cam, mujoco.mjtCatBit.mjCAT_ALL, self.scn)
        return self.scn

    def render(self) -> np.ndarray:
        """(H,W,3) uint8, row 0 at the top."""
        self.gl.make_current()
        mujoco.mjr_render(self.rect, self.scn, self.con)
        mujoco.mjr_readPixels(self.rgb, None, self.rect, self.con)
        return np.flipud(self.rgb).copy()

    def close(self) -> None:
        self.gl.make_current()
        self.con.free()
        self.gl.free()


# ---- rendering in a worker process ---------------------------------------------------------------------
def _render_worker(conn, world, season, time_of_day, scene_cfg, cam_cfg, shm_name: str, camera_mounts=None,
                   sway=None, names: tuple[str, ...] = C.CAMERAS) -> None:
    """Worker process: builds the render scene, then renders each requested state (and instant, for the wind's
    sway) into shared memory."""
    import os
    from multiprocessing import shared_memory

    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim.world.build import build_scene

    scene = build_scene(world, season, time_of_day, scene_cfg)
    rig = CameraRig(scene, cam_cfg, names)
    if camera_mounts is not None:  # realism hook: render from the true mounts (sim.realism.calibration)
        from sim.realism.calibration import set_camera_mounts

        set_camera_mounts(scene.model, *camera_mounts)
    scene_sway = None
    if sway is not None:  # realism hook: the crowns sway (sim.realism.wind)
        from sim.realism.wind import SceneSway

        scene_sway = SceneSway(scene.model, sway)
    shm = shared_memory.SharedMemory(name=shm_name)
    n, h, w = len(rig.models), cam_cfg.height_px, cam_cfg.width_px
    out = np.ndarray((n, h, w, 3), np.uint8, buffer=shm.buf)
    rd = mujoco.MjData(scene.model)
    conn.send(("ready", None))
    try:
        while True:
            msg, payload = conn.recv()
            if msg == "close":
                break
            qpos, mocap_pos, mocap_quat, t_s = payload
            if scene_sway is not None:
                scene_sway.apply(t_s)
            rd.qpos[:] = qpos
            rd.mocap_pos[:] = mocap_pos
            rd.mocap_quat[:] = mocap_quat
            mujoco.mj_kinematics(scene.model, rd)
            mujoco.mj_camlight(scene.model, rd)
            for i, cm in enumerate(rig.models):
                out[i] = rig.render_one(rd, cm.name, synced=True)
            conn.send(("done", None))
    finally:
        del out
        rig.close()
        shm.close()
        conn.close()


class CameraProcess:
    """The camera rig rendered in a separate (spawned) process, so that rendering overlaps the LiDAR ray
    casting and the physics of the main process (on a 2-core machine one process cannot use both: MuJoCo's
    render calls hold the GIL). Same images as CameraRig (the worker builds the same render scene).

    camera_mounts: optional (believed, true) camera mounts by name (sim.realism.calibration.set_camera_mounts);
    sway: optional sway of the crowns (sim.realism.wind.CrownSway), rendered at the instant `submit` is given.
    `submit(data, t_s)` starts rendering the state in `data` (non-blocking); `collect(t_s)` waits for it and
    returns the images. `render(data, t_s)` does both.
    """

    def __init__(self, world, season, time_of_day, scene_cfg, cfg: CameraConfig, camera_mounts=None,
                 sway=None, names: tuple[str, ...] = C.CAMERAS) -> None:
        import multiprocessing as mp
        from multiprocessing import shared_memory

        self.cfg = cfg
        self.models = camera_models(cfg, names)
        n = len(self.models)
        self._shm = shared_memory.SharedMemory(create=True, size=n * cfg.height_px * cfg.width_px * 3)
        self._images = np.ndarray((n, cfg.height_px, cfg.width_px, 3), np.uint8, buffer=self._shm.buf)
        ctx = mp.get_context("spawn")  # EGL contexts do not survive fork (DESIGN.md)
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_render_worker,
            daemon=True,
            args=(child, world, season, time_of_day, scene_cfg, cfg, self._shm.name, camera_mounts, sway, names),
        )
        self._proc.start()
        child.close()
        msg, _ = self._conn.recv()
        if msg != "ready":
            raise RuntimeError(f"the camera worker failed to start: {msg}")
        self._pending = False

    def submit(self, data: mujoco.MjData, t_s: float = 0.0) -> None:
        """Start rendering the state in `data`, the crowns swayed to time t_s (s; the state's own time)."""
        if self._pending:
            raise RuntimeError("collect() the previous images before submitting another state")
        self._conn.send(("render", (data.qpos.copy(), data.mocap_pos.copy(), data.mocap_quat.copy(), float(t_s))))
        self._pending = True

    def collect(self, t_s: float) -> tuple[CameraImage, ...]:
        if not self._pending:
            return ()
        msg, _ = self._conn.recv()
        self._pending = False
        if msg != "done":
            raise RuntimeError(f"the camera worker failed: {msg}")
        return tuple(
            CameraImage(t_s=float(t_s), camera=cm.name, pixels=self._images[i].copy())
            for i, cm in enumerate(self.models)
        )

    def render(self, data: mujoco.MjData, t_s: float) -> tuple[CameraImage, ...]:
        self.submit(data, t_s)
        return self.collect(t_s)

    def close(self) -> None:
        if self._proc is None:
            return
        try:
            if self._pending:
                self._conn.recv()
            self._conn.send(("close", None))
            self._proc.join(timeout=10)
        except (OSError, EOFError):
            pass
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc = None
        del self._images
        self._shm.close()
        self._shm.unlink()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 (interpreter shutdown)
            pass
