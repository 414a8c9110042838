"""Simulator speed: cameras, physics, the whole simulation, and render cost near/far along paper_10km.

    python benchmarks/bench_sim.py                      # default scene + paper_10km near/far render
    python benchmarks/bench_sim.py --scene smoke --frames 20 --no-far

Prints one table (with the core count and load average, since this machine is shared):
- ms per camera image (RGB and IR at the scenario's resolution) and for all six, wall and CPU (CPU counts
  every thread of this process: llvmpipe renders on several threads);
- physics ms per simulated second (MuJoCo steps + drive controller, no sensors);
- LiDAR ms per scan; the whole simulation's ms per frame and real-time factor with the default sensors;
- the render time of one 640x480 camera near the start and near the far end of paper_10km (issue 2: they must
  differ by less than 20 %, i.e. render cost does not grow with the route);
- a frame's way to the localizer's process (sim.worker): CPU ms a frame on each side, pickled whole through a
  multiprocessing queue and through sim.frame_slots' shared memory.
Targets (issue 3): six cameras <= 120 ms together, whole simulation >= 1.0x real time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from sim.scenario import load_scenario  # noqa: E402


def _timed(fn, n: int) -> tuple[float, float]:
    """(wall ms, CPU ms) per call, after one warm-up call."""
    fn()
    t, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n * 1e3, (time.process_time() - c) / n * 1e3


def _place(scene, data, xy, yaw):
    data.qpos[0:3] = [xy[0], xy[1], float(scene.world.height_at(xy)) + 0.45]
    data.qpos[3:7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    scene.recenter_terrain(data, xy, force=True)
    mujoco.mj_forward(scene.model, data)


def bench_scene(scene_name: str, frames: int) -> list[tuple[str, str]]:
    from sim.simulation import Simulation
    from sim.world.generate import generate_world

    rows = []
    sc = load_scenario(scene_name)
    world = generate_world(sc)
    t = time.perf_counter()
    sim = Simulation(sc, world=world, seed=0)
    rows.append((f"{scene_name}: Simulation build (s)", f"{time.perf_counter() - t:.1f}"))
    for _ in range(5):
        sim.step_frame()
    d = sim.data
    cams = sim.cameras
    cam = sc.sensors.camera
    for name in ("rgb_front", "ir_front", "rgb_left"):
        w, c = _timed(lambda n=name: cams.render_one(d, n), 5)
        rows.append((f"camera {name} {cam.width_px}x{cam.height_px} ms (wall / CPU)", f"{w:.1f} / {c:.1f}"))
    w, c = _timed(lambda: cams.render(d, 0.0), 3)
    rows.append(("all six cameras ms (wall / CPU)  [target <= 120]", f"{w:.1f} / {c:.1f}"))
    # LiDAR
    T = np.repeat(sim.truth.T_map_base[None] @ sim.rig.lidar.T_base_lidar, sc.sensors.lidar.azimuth_steps, 0)
    tc = np.linspace(0.0, 0.1, sc.sensors.lidar.azimuth_steps)
    rng = np.random.default_rng(0)
    w, c = _timed(lambda: sim.lidar.scan(T, tc, rng), 3)
    rows.append(
        (
            f"LiDAR scan {sc.sensors.lidar.beams}x{sc.sensors.lidar.azimuth_steps} ms (wall / CPU)",
            f"{w:.1f} / {c:.1f}",
        )
    )
    # physics only: steps + drive controller
    m = sim.model
    n = int(round(2.0 / m.opt.timestep))

    def physics():
        for _ in range(n):
            sim.drive.apply(d, 0.0, sc.drive.speed_m_s, m.opt.timestep)
            mujoco.mj_step(m, d)

    w, c = _timed(physics, 1)
    rows.append(
        (f"physics ms per simulated s (dt {m.opt.timestep * 1e3:.2f} ms)", f"{w / 2:.1f} / {c / 2:.1f}")
    )
    # whole simulation, default sensors
    sim.reset(0)
    t, c0 = time.perf_counter(), time.process_time()
    for _ in range(frames):
        if sim.done:
            break
        sim.step_frame()
    wall, cpu = time.perf_counter() - t, time.process_time() - c0
    rows.append(
        (
            f"whole simulation ms per frame ({frames} frames, wall / CPU)",
            f"{wall / frames * 1e3:.0f} / {cpu / frames * 1e3:.0f}",
        )
    )
    rows.append(("real-time factor (sim s / wall s)  [target >= 1.0]", f"{sim.t_s / wall:.2f}"))
    rows += bench_transfer([sim.step_frame() for _ in range(10)])
    sim.cameras.close()
    return rows + _render_process_rows(sc, world, frames)


def _render_process_rows(sc, world, frames: int) -> list[tuple[str, str]]:
    """The whole simulation with the cameras rendered in a worker process, alongside the LiDAR and physics."""
    from sim.simulation import Simulation, SimulationConfig

    sim = Simulation(sc, world=world, seed=0, cfg=SimulationConfig(render_process=True))
    for _ in range(3):
        sim.step_frame()
    t, t_sim0 = time.perf_counter(), sim.t_s
    for _ in range(frames):
        if sim.done:
            break
        sim.step_frame()
    wall = time.perf_counter() - t
    sim.cameras.close()
    return [("  with render_process=True: ms per frame / real-time factor",
             f"{wall / frames * 1e3:.0f} / {(sim.t_s - t_sim0) / wall:.2f}")]


def _receive(q, free, n: int, slots: bool, done) -> None:
    """Child process of bench_transfer: take n frames, report its CPU seconds."""
    from sim.frame_slots import SlotReader

    reader = SlotReader(free)
    c0 = time.process_time()
    for _ in range(n):
        message = q.get()
        if slots:
            reader.unpack(message)
    done.put(time.process_time() - c0)
    reader.close()


def bench_transfer(frames: list) -> list[tuple[str, str]]:
    """CPU ms a frame of sending and of receiving `frames` (repeated 5 times) through a spawned process's queue."""
    import multiprocessing as mp
    import pickle

    from sim.frame_slots import SlotWriter

    ctx = mp.get_context("spawn")
    n = 5 * len(frames)
    rows = [(f"frame to the localizer: {len(pickle.dumps(frames[0])) / 1e6:.1f} MB a frame", "")]
    for slots in (False, True):
        q, done, free = ctx.Queue(maxsize=4), ctx.Queue(), ctx.Semaphore(5)
        p = ctx.Process(target=_receive, args=(q, free, n, slots, done))
        p.start()
        writer = SlotWriter(free, 5)
        q.put(writer.pack(frames[0]) if slots else frames[0])  # the child has started and attached
        c0 = time.process_time()
        for f in frames[1:] + frames * 4:
            q.put(writer.pack(f) if slots else f)
        sender = time.process_time() - c0
        receiver = done.get()
        p.join()
        writer.close()
        rows.append((f"  {'shared-memory slots' if slots else 'pickled through the queue'}: CPU ms a frame "
                     "(sender / receiver)", f"{sender / (n - 1) * 1e3:.1f} / {receiver / n * 1e3:.1f}"))
    return rows


def bench_far(scene_name: str = "paper_10km") -> list[tuple[str, str]]:
    from sim.sensors.camera import CameraRig
    from sim.world.build import build_scene
    from sim.world.generate import generate_world

    sc = load_scenario(scene_name).with_overrides(
        **{"sensors.camera.width_px": 640, "sensors.camera.height_px": 480}
    )
    t = time.perf_counter()
    world = generate_world(sc)
    scene = build_scene(world, sc.drive.season, sc.drive.time_of_day)
    rows = [
        (
            f"{scene_name}: world + scene build (s), tiles, geoms",
            f"{time.perf_counter() - t:.0f}, {len(scene.tile_xy_map_m)}, {scene.model.ngeom}",
        )
    ]
    data = mujoco.MjData(scene.model)
    rig = CameraRig(scene, sc.sensors.camera, names=("rgb_front",))
    route = world.route_xy_map_m
    out = {}
    for label, i in (("start", 20), ("far end", len(route) - 30)):
        d = route[i + 5] - route[i]
        _place(scene, data, route[i], float(np.arctan2(d[1], d[0])))
        out[label] = _timed(lambda: rig.render_one(data, "rgb_front"), 8)
        rows.append(
            (
                f"{scene_name} rgb_front 640x480 near the {label} ms (wall / CPU)",
                f"{out[label][0]:.1f} / {out[label][1]:.1f}",
            )
        )
    ratio = out["far end"][1] / out["start"][1]
    rows.append(("far / start CPU render time  [must be within 0.8-1.2]", f"{ratio:.2f}"))
    rig.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="default")
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--no-far", action="store_true", help="skip the paper_10km near/far render test")
    args = ap.parse_args()
    rows = [
        ("CPU cores (os.cpu_count) / load average (1 min)", f"{os.cpu_count()} / {os.getloadavg()[0]:.1f}")
    ]
    rows += bench_scene(args.scene, args.frames)
    if not args.no_far:
        rows += bench_far()
    w = max(len(k) for k, _ in rows)
    print(f"{'measure':<{w}}  value")
    print("-" * (w + 20))
    for k, v in rows:
        print(f"{k:<{w}}  {v}")


if __name__ == "__main__":
    main()
