"""Drive paper_10km (or another scene) to its end with the route follower: distance, tracking error, wall
time.

    python benchmarks/drive_10km.py                   # paper_10km, cameras off, tiny LiDAR (vehicle only)
    python benchmarks/drive_10km.py --scene default --full-sensors

Not part of CI (paper_10km takes minutes). The vehicle physics, the pure-pursuit follower and the simulation
loop are the real ones; by default the cameras are off and the LiDAR is shrunk to 4x64 rays, since this run
measures whether the UGV completes the route (not stuck, not rolled over) and how well it tracks it.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from sim.scenario import load_scenario  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="paper_10km")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--full-sensors", action="store_true", help="the scenario's own sensors (slow)")
    ap.add_argument("--max-frames", type=int, default=10**9)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from sim.simulation import Simulation
    from sim.world.generate import generate_world

    sc = load_scenario(args.scene)
    if not args.full_sensors:
        sc = sc.with_overrides(
            **{"sensors.cameras_enabled": False, "sensors.lidar.beams": 4, "sensors.lidar.azimuth_steps": 64}
        )
    t0 = time.perf_counter()
    world = generate_world(sc)
    sim = Simulation(sc, world=world, seed=args.seed)
    build_s = time.perf_counter() - t0
    cross, speed, tilt = [], [], []
    t1 = time.perf_counter()
    last_report = t1
    n = 0
    while not sim.done and n < args.max_frames:
        f = sim.step_frame()
        n += 1
        cross.append(sim.cross_track_m)
        speed.append(float(np.linalg.norm(f.truth.v_map_m_s)))
        tilt.append(float(np.degrees(np.arccos(np.clip(f.truth.T_map_base[2, 2], -1, 1)))))
        if time.perf_counter() - last_report > 30:
            last_report = time.perf_counter()
            print(
                f"  {sim.progress_m:7.0f} m of {sim.follower.length_m:.0f} m, t = {sim.t_s:6.0f} s, "
                f"|cross| mean {np.mean(np.abs(cross)):.2f} m",
                flush=True,
            )
    wall = time.perf_counter() - t1
    cross_a = np.abs(np.array(cross))
    rows = [
        ("scene", args.scene),
        ("result", sim.failure or ("route end reached" if sim.done else "stopped (max frames)")),
        ("route length (m)", f"{sim.follower.length_m:.0f}"),
        ("distance driven along the route (m)", f"{sim.progress_m:.0f}"),
        ("simulated time (s)", f"{sim.t_s:.0f}"),
        (
            "mean / p95 / max |cross-track error| (m)",
            f"{cross_a.mean():.2f} / {np.percentile(cross_a, 95):.2f} / {cross_a.max():.2f}",
        ),
        ("mean speed (m/s)", f"{np.mean(speed):.2f}"),
        ("max tilt (deg)", f"{np.max(tilt):.1f}"),
        ("build time (s)", f"{build_s:.0f}"),
        ("wall time of the drive (s)", f"{wall:.0f}"),
        ("real-time factor", f"{sim.t_s / wall:.1f}"),
    ]
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}")


if __name__ == "__main__":
    main()
