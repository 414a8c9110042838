"""How much of a map-based method's error is the map's: error against the truth and against where the
(misregistered) satellite map shows the truth, for every method of a result folder of a simulated run.

A method that matched the map perfectly would still be off the truth by the map's georegistration error
(sim/realism/georegistration.py); its error against the displayed truth (the truth moved by the map's own
displacement field) is what the method adds. Evaluation only: it reads the simulator's truth and the scenario's
georegistration draws, which no localizer gets.

    python benchmarks/map_frame_error.py RESULT_DIR [--scene default]   # any drive condition: the map is the same
    python benchmarks/map_frame_error.py RESULT_DIR --scene W.toml --parts 4   # the map-frame error split along /
        # across the trail's direction of travel, per stretch of the drive (quarters here), signed means and RMS

A positive mean along-track error is an estimate ahead of where the map shows the vehicle, a positive cross-track
one lies left of it.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv: list[str] | None = None) -> int:
    from sim.realism.route import shown_on_map
    from sim.world.generate import generate_world
    from testbed.sources import load_scenario

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("result", type=Path, help="result folder of simimap run/replay (one subfolder per method)")
    ap.add_argument("--scene", default="default", help="the run's scenario (default: default)")
    ap.add_argument("--parts", type=int, default=0, help="also split the map-frame error along / across the "
                    "direction of travel over this many equal stretches of the drive (default 0: off)")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scene)
    world = generate_world(sc)
    methods = sorted(p.parent.name for p in args.result.glob("*/estimate.tum"))
    if not methods:
        sys.exit(f"{args.result}: no <method>/estimate.tum here; give a result folder of simimap run or replay")
    truth = np.loadtxt(args.result / methods[0] / "groundtruth.tum")
    shown = shown_on_map(world, truth[:, 1:3])  # the truth itself when the map is registered exactly
    if shown is None:
        sys.exit(f"{args.scene}: the map is the user's own GeoTIFF, whose georegistration error is unknown here")
    rms = float(np.sqrt(np.mean(np.sum((shown - truth[:, 1:3]) ** 2, axis=1))))
    print(f"{args.result}: the map shows the truth {rms:.2f} m RMS away from it ({len(truth)} poses)")
    print("method | RMS error vs truth m | RMS error vs where the map shows the truth m")
    for m in methods:
        est = np.loadtxt(args.result / m / "estimate.tum")
        n = min(len(est), len(truth))
        if not np.allclose(est[:n, 0], truth[:n, 0]):
            sys.exit(f"{args.result / m}: estimate.tum and groundtruth.tum have different time stamps")
        e_true = np.linalg.norm(est[:n, 1:3] - truth[:n, 1:3], axis=1)
        e_map = np.linalg.norm(est[:n, 1:3] - shown[:n], axis=1)
        print(f"{m} | {np.sqrt(np.mean(e_true**2)):.2f} | {np.sqrt(np.mean(e_map**2)):.2f}")
    if args.parts > 0:
        print_along_across(args.result, methods, shown, args.parts)
    return 0


def along_across(est_xy: np.ndarray, shown_xy: np.ndarray) -> np.ndarray:
    """(N,2) [along, left] metres: the error est - shown in the frame of the shown path's direction of travel."""
    heading = np.gradient(shown_xy, axis=0)
    heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-9)
    d = est_xy - shown_xy
    along = np.sum(d * heading, axis=1)
    left = heading[:, 0] * d[:, 1] - heading[:, 1] * d[:, 0]
    return np.stack([along, left], axis=1)


def print_along_across(result: Path, methods: list[str], shown: np.ndarray, parts: int) -> None:
    """Per stretch of the drive (by distance travelled): mean and RMS of the along- and cross-track map-frame error."""
    s_m = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shown, axis=0), axis=1))])
    edges = np.linspace(0.0, s_m[-1], parts + 1)
    print("method | stretch m | along mean / RMS m | cross (left) mean / RMS m")
    for m in methods:
        est = np.loadtxt(result / m / "estimate.tum")
        n = min(len(est), len(shown))
        e = along_across(est[:n, 1:3], shown[:n])
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            sel = (s_m[:n] >= a) & (s_m[:n] <= b)
            if not sel.any():
                continue
            al, cr = e[sel, 0], e[sel, 1]
            print(f"{m} | {a:.0f}-{b:.0f} | {al.mean():+.2f} / {np.sqrt(np.mean(al**2)):.2f} | "
                  f"{cr.mean():+.2f} / {np.sqrt(np.mean(cr**2)):.2f}")


if __name__ == "__main__":
    raise SystemExit(main())
