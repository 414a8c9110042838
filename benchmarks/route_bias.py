"""How far the planned route would move a vehicle that knew where it was: path matching (simimap.path_matching) run
on the TRUE path's window every interval_s along a drive, against the route the run had. With an exact route the
move is ~0; a digitised route (its clicking error, cut bends, and the map's georegistration error it was drawn
with) moves it, and a method that takes path-matching corrections whole is pulled that far from the truth.

    python benchmarks/route_bias.py RUN_METHOD_DIR LOG            # the run's groundtruth.tum, the log's route
    python benchmarks/route_bias.py results/run/simimappose LOG --over 3

RUN_METHOD_DIR is a method folder of a finished run (its groundtruth.tum); LOG the sensor log of that drive
(`simimap record`), whose attachments hold the route the localizer was given.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def moves_m(truth_xy_m: np.ndarray, truth_t_s: np.ndarray, route_xy_m: np.ndarray, cfg) -> np.ndarray:
    """(K,3) [t_s, dx_m, dy_m]: every cfg.interval_s, the move path matching gives the true pose (the window's
    end) from the last cfg.window_m of the true path."""
    from simimap.path_matching import fit_window
    from simimap.types import Pose2

    out, t_next = [], truth_t_s[0] + cfg.interval_s
    for i, t in enumerate(truth_t_s):
        if t < t_next:
            continue
        t_next = t + cfg.interval_s
        fit = fit_window(truth_xy_m[: i + 1], route_xy_m, cfg)
        if fit is None:
            continue
        corr = fit[0]
        end = Pose2(*truth_xy_m[i], 0.0)
        moved = corr.apply_to_pose(end)
        out.append((float(t), moved.x_m - end.x_m, moved.y_m - end.y_m))
    return np.array(out).reshape(-1, 3)


def main(argv: list[str] | None = None) -> int:
    from simimap.logio import read_log
    from simimap.path_matching import PathMatchingConfig
    from simimap.prior import prior_from_log
    from simimap.trajectory import read_tum

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="a method folder of a finished run (holds groundtruth.tum)")
    ap.add_argument("log", type=Path, help="the drive's sensor log (its route attachment)")
    ap.add_argument("--over", type=float, default=3.0, help="list the stretches where the move exceeds this (m)")
    args = ap.parse_args(argv)
    gt_path = args.run / "groundtruth.tum"
    if not gt_path.is_file():
        sys.exit(f"{gt_path}: no groundtruth.tum; give a method folder of a finished run")
    gt = read_tum(gt_path)
    _, route = prior_from_log(read_log(args.log))
    cfg = PathMatchingConfig()
    m = moves_m(gt.xyz_m[:, :2], gt.t_s - gt.t_s[0], route, cfg)
    if not len(m):
        sys.exit("the drive is shorter than one path-matching window")
    size = np.hypot(m[:, 1], m[:, 2])
    print(f"route bias along {args.run} ({len(m)} fits every {cfg.interval_s:g} s, {cfg.window_m:g} m windows; "
          f"{os.cpu_count()} cores)")
    print(f"move of the true pose, m: median {np.median(size):.2f}, p95 {np.percentile(size, 95):.2f}, "
          f"max {size.max():.2f} (at {m[np.argmax(size), 0]:.1f} s); fits over {args.over:g} m: "
          f"{np.mean(size > args.over):.2f}")
    for t, dx, dy in m[size > args.over]:
        print(f"  {t:7.1f} s: ({dx:+.2f}, {dy:+.2f}) m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
