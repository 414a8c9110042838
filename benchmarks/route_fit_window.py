"""How a route fit's rotation depends on its window's length: at one moment of a finished run, the odometry's path
placed at the estimate (path matching's trajectory_source="odometry") is fitted to the planned route for every
window start (one a second) and each rotation bound, and the end pose's error against the truth printed before and
after. A short, nearly straight window does not resolve its rotation (the rendered line is 2 m wide): the fits
turn the pose by up to the bound, either way. Evaluation only: it reads the truth.

    python benchmarks/route_fit_window.py RUN_METHOD_DIR SCENE --at 23.8 [--rotations 2,5] [--translation 25]

RUN_METHOD_DIR: a method folder of a simulated run (estimate.tum, odometry.tum, groundtruth.tum); SCENE: its
scenario file or packaged name (the route is rebuilt from it, as the run had it).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def window_fits(est: np.ndarray, odo: np.ndarray, gt: np.ndarray, t_s: np.ndarray, at_s: float,
                route_xy_m: np.ndarray, cfg) -> list[tuple[float, float, float, float, float]]:
    """[(window start s, window length m, dyaw deg, error after m, yaw error after deg)] at time at_s, for window
    starts every second; est, odo, gt: (N,3) [x, y, yaw] at the times t_s (s from the start)."""
    from simimap.path_matching import _length_m, fit_window, odometry_path_at
    from simimap.types import Pose2, wrap_angle

    k = int(np.argmin(np.abs(t_s - at_s)))
    now_e = Pose2(*est[k])
    odo_poses = [Pose2(*o) for o in odo[: k + 1]]
    rows = []
    for start_s in np.arange(0.0, at_s - 1.0, 1.0):
        k0 = int(np.argmin(np.abs(t_s - start_s)))
        xy = odometry_path_at(now_e, odo_poses[k0:])
        fit = fit_window(xy, route_xy_m, cfg)
        if fit is None:
            continue
        moved = fit[0].apply_to_pose(now_e)
        rows.append((float(start_s), _length_m(fit[1]), float(np.rad2deg(fit[0].dyaw_rad)),
                     float(np.hypot(moved.x_m - gt[k, 0], moved.y_m - gt[k, 1])),
                     float(np.rad2deg(wrap_angle(moved.yaw_rad - gt[k, 2])))))
    return rows


def main(argv: list[str] | None = None) -> int:
    from simimap.path_matching import PathMatchingConfig
    from simimap.trajectory import read_tum
    from simimap.types import wrap_angle
    from testbed.sources import SimulatedSource, load_scenario

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="a method folder of a simulated run")
    ap.add_argument("scene", help="the run's scenario (file or packaged name)")
    ap.add_argument("--at", type=float, required=True, help="the moment, s from the run's first frame")
    ap.add_argument("--rotations", default="2,5", help="rotation bounds to try, deg (comma-separated)")
    ap.add_argument("--translation", type=float, default=25.0, help="translation bound, m")
    args = ap.parse_args(argv)
    try:
        est_tum, odo_tum, gt_tum = (read_tum(args.run / f) for f in ("estimate.tum", "odometry.tum", "groundtruth.tum"))
        est, odo, gt, t = est_tum.xy_yaw(), odo_tum.xy_yaw(), gt_tum.xy_yaw(), est_tum.t_s
        route = SimulatedSource(load_scenario(args.scene)).world.prior_route_xy_map_m
    except (OSError, ValueError) as err:
        print(f"route_fit_window.py: error: {err}", file=sys.stderr)
        return 2
    t = t - t[0]
    k = int(np.argmin(np.abs(t - args.at)))
    print(f"{args.run} at {t[k]:.1f} s: the estimate {np.hypot(*(est[k, :2] - gt[k, :2])):.2f} m and "
          f"{np.rad2deg(wrap_angle(est[k, 2] - gt[k, 2])):+.2f} deg off the truth")
    print("rotation bound deg | window from s | window m | fit's rotation deg | after: error m | yaw error deg")
    for bound in (float(r) for r in args.rotations.split(",")):
        cfg = PathMatchingConfig(max_translation_m=args.translation, max_rotation_deg=bound)
        for start, length, dyaw, err, yaw in window_fits(est, odo, gt, t, args.at, route, cfg):
            print(f"{bound:g} | {start:.0f} | {length:.0f} | {dyaw:+.2f} | {err:.2f} | {yaw:+.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
