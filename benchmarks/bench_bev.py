"""BEV benchmark: cost per frame of simimap.bev.BevBuilder at the scene's sensors, and its agreement with the
simulator's ground truth appearance.

Simulates a scene with cameras (the default: 128x1024 LiDAR, 3 RGB + 3 IR cameras of 640x400), then feeds the
frames to BevBuilder with the true poses. Reported: ms per frame (wall and process CPU, mean and p95, after
the first frame which loads numba's cache), observed fraction of the 500x500 image, and the oracle measure the
tests use (sim.world.appearance.bev_ground_correlation: Pearson correlation of luminance between BEV pixels and
the drive-time ground render over observed pixels away from objects), at the true alignment and with a 1 m
shift as a control.

    python benchmarks/bench_bev.py                    # default scene, 60 frames
    python benchmarks/bench_bev.py --frames 200 --night
    python benchmarks/bench_bev.py --save-dir /tmp/bev  # also write the last BEV and the ground render as PNG

The cost per frame does not depend on the accumulation window (the builder updates a rolling raster with the
new points only and warps it once); `--window` changes the window to show it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.world.appearance import bev_ground_correlation, render_ground  # noqa: E402
from simimap.bev import BevBuilder, BevConfig, save_bev_png  # noqa: E402
from simimap.geo import MapCanvas  # noqa: E402
from simimap.types import Health, Modality, OdometryOutput, Pose2  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="default")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--night", action="store_true", help="drive at night, BEV from the IR cameras")
    ap.add_argument("--season", default=None, help="drive season override (summer, autumn, winter)")
    ap.add_argument("--window", type=int, default=100, help="accumulation window in frames")
    ap.add_argument("--save-dir", type=Path, default=None)
    args = ap.parse_args()

    from sim.scenario import load_scenario
    from sim.simulation import Simulation

    over = {}
    if args.night:
        over["drive.time_of_day"] = "night"
    if args.season:
        over["drive.season"] = args.season
    sc = load_scenario(args.scene).with_overrides(**over) if over else load_scenario(args.scene)
    sim = Simulation(sc)
    modality = Modality.IR if args.night else Modality.RGB
    frames = [sim.step_frame() for _ in range(args.frames)]
    builder = BevBuilder(sim.rig, BevConfig(modality=modality, window_frames=args.window))
    wall, cpu = [], []
    bev = None
    for f in frames:
        odom = OdometryOutput(f.t_s, f.truth.T_map_base, Pose2(0.0, 0.0, 0.0), np.eye(3), Health.OK)
        t0, c0 = time.perf_counter(), time.process_time()
        bev = builder.update(f, odom)
        wall.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.process_time() - c0))
    r0, n = bev_ground_correlation(bev, sim.world, sc.drive.season, sc.drive.time_of_day, modality)
    r1, _ = bev_ground_correlation(bev, sim.world, sc.drive.season, sc.drive.time_of_day, modality, (1.0, 0.0))
    pts = np.mean([len(f.scan.points_lidar_m) for f in frames if f.scan is not None])
    print("scene | modality | frames | points/frame | window | wall_ms_mean | wall_ms_p95 | cpu_ms_mean | "
          "cpu_ms_p95 | observed | r_ground | r_ground_1m_shift | n_px")
    print(f"{sc.name} | {modality.value} | {len(frames)} | {pts:.0f} | {args.window} | "
          f"{np.mean(wall[1:]):.1f} | "
          f"{np.percentile(wall[1:], 95):.1f} | {np.mean(cpu[1:]):.1f} | {np.percentile(cpu[1:], 95):.1f} | "
          f"{bev.observed.mean():.3f} | {r0:.3f} | {r1:.3f} | {n}")
    if args.save_dir:
        tag = f"{sc.name}_{sc.drive.season.value}_{'ir' if args.night else 'rgb'}"
        save_bev_png(bev, args.save_dir / f"bev_{tag}.png")
        canvas = MapCanvas.around(np.array([bev.center_odom.x_m, bev.center_odom.y_m]), 500, 0.2)
        g = render_ground(sim.world, canvas, sc.drive.season, sc.drive.time_of_day, modality)
        import cv2

        cv2.imwrite(str(args.save_dir / f"ground_{tag}_northup.png"), cv2.cvtColor(g, cv2.COLOR_RGB2BGR))


if __name__ == "__main__":
    main()
