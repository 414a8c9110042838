"""Localization stage cost and filter accuracy on synthetic maps (issue 7; paper §III-D).

Speed (per frame, `--particles` particles, a `--bev-px` square BEV at 0.2 m/px, `--threads` threads):
- NCC (eq. 3) for all particles, the reference (one warp per particle) and the fast yaw-binned formulation,
  measured in the same run on the same inputs, with their speed-up ratio and their largest difference
  (the reference evaluated at the fast method's snapped poses); for a 1-channel similarity image (SimiMapPose)
  and a 3-channel RGB image (ColorMapPose);
- the particle-filter step (predict + fast NCC + weights + resampling + estimate);
- path matching (one alignment of a 150 m window), per call and amortized over its interval;
- the localization stage per frame, amortized (filter step + path matching share).

Accuracy (`--seeds` synthetic drives of `--frames` frames along a curvy route through a random trail network,
odometry with a 3 % scale error and a yaw-rate bias, start 3-5 m and ~1 deg off): SimiMapPose with the
method presets "paper" (exactly the paper) and "tuned" (sharpened likelihood + zero-mean NCC), the filter
presets "sharp" and "adaptive" with the paper's NCC, with and without path matching, and odometry alone.
The BEV road similarity is a colour projection (the synthetic map's colours are a known mix of "trail" and
"grass"), so this isolates the filter from the U-Net. ms_per_frame there is the whole method step (similarity
projection + filter + path matching), measured under whatever else runs on the machine.

    python benchmarks/bench_localization.py [--threads 2] [--frames 150] [--seeds 3] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))


def _set_threads(n: int) -> None:
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ[k] = str(n)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--bev-px", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5, help="frames timed per speed measurement")
    ap.add_argument("--frames", type=int, default=150, help="frames per accuracy drive (0: skip accuracy)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    _set_threads(args.threads)

    import cv2

    cv2.setNumThreads(args.threads)
    results = {"threads": args.threads, "particles": args.particles, "bev_px": args.bev_px}
    results["speed"] = speed(args, np)
    if args.frames > 0:
        results["accuracy"] = accuracy(args, np)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "localization_bench.json").write_text(json.dumps(results, indent=2))
        print(f"\nwrote {args.out / 'localization_bench.json'}")
    return 0


def _time(fn, repeats: int) -> tuple[float, object]:
    """Median wall ms of `repeats` calls after a warm-up (the median resists other jobs on the machine)."""
    out = fn()  # warm-up (numba compile, caches)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) * 1000.0, out


def speed(args, np) -> dict:
    """Cost per frame of NCC, the filter step and path matching (see the module docstring); prints a table."""
    from synthetic_maps import rgb_map, trail_network

    rng = np.random.default_rng(0)
    sim = trail_network(rng, size_m=max(300.0, 2.5 * args.bev_px * 0.2))
    rgb = rgb_map(sim, rng)
    out, rows = _ncc_speed(args, np, rng, (("similarity (1 ch)", sim), ("RGB (3 ch)", rgb)))
    out["path_matching"] = _path_matching_speed(args, np)
    pm = out["path_matching"]
    out["localization_amortized_ms"] = out["similarity (1 ch)"]["pf_step_ms"] + pm["amortized_ms"]
    _print_speed(args, rows, out)
    return out


def _ncc_speed(args, np, rng, rasters) -> tuple[dict, list[tuple]]:
    """Reference vs fast NCC (and zero-mean fast NCC, and one filter step) on each (name, map raster): the
    results per raster and the table rows."""
    from synthetic_maps import bev_from_map

    from simimap.matching import ncc_fast, snap_poses
    from simimap.particle_filter import PF_CONFIGS, ParticleFilter
    from simimap.reference import ncc_reference
    from simimap.types import Pose2

    m = 0.2
    true = np.array([3.0, -5.0, 0.4])
    cfg = PF_CONFIGS["paper"].model_copy(update={"n_particles": args.particles})
    out: dict = {}
    rows = []
    for name, raster in rasters:
        bev, obs = bev_from_map(raster, true, args.bev_px, m, rng, hole_fraction=0.3)
        pf = ParticleFilter(cfg, np.random.default_rng(1))
        pf.reset(Pose2(*true))
        poses = pf.state.particles.copy()

        def ref_fn(raster=raster, bev=bev, obs=obs, poses=poses):
            return ncc_reference(raster, bev, obs, snap_poses(poses, 0.2, m), m)

        def fast_fn(raster=raster, bev=bev, obs=obs, poses=poses):
            return ncc_fast(raster, bev, obs, poses, m, 0.2)

        def step(pf=pf, raster=raster, bev=bev, obs=obs):
            pf.predict(Pose2(0.0, 0.0, 0.0))
            pf.correct(lambda p: ncc_fast(raster, bev, obs, p, m, 0.2))
            return pf.estimate()

        def zfast_fn(raster=raster, bev=bev, obs=obs, poses=poses):
            return ncc_fast(raster, bev, obs, poses, m, 0.2, zero_mean=True)

        t_ref, ref = _time(ref_fn, args.repeats)
        t_fast, fast = _time(fast_fn, args.repeats)
        t_zfast, _ = _time(zfast_fn, args.repeats)
        t_pf, _ = _time(step, args.repeats)
        diff = float(np.max(np.abs(np.asarray(fast) - np.asarray(ref))))
        out[name] = {
            "ncc_reference_ms": t_ref,
            "ncc_fast_ms": t_fast,
            "speedup": t_ref / t_fast,
            "max_abs_diff": diff,
            "ncc_fast_zero_mean_ms": t_zfast,
            "pf_step_ms": t_pf,
        }
        rows.append((name, t_ref, t_fast, t_ref / t_fast, diff, t_zfast, t_pf))
    return out, rows


def _path_matching_speed(args, np) -> dict:
    """One alignment of a 150 m window against a 600 m route, per call and amortized over its interval."""
    from simimap.path_matching import PathMatchingConfig, align_trajectory

    s = np.arange(0.0, 600.0, 1.0)
    route = np.column_stack([s, 30.0 * np.sin(s / 40.0) + 10.0 * np.cos(s / 23.0)])
    traj = route[200:350] + [1.5, -1.0]
    pm_cfg = PathMatchingConfig()
    t_pm, _ = _time(lambda: align_trajectory(traj, route, pm_cfg), args.repeats)
    frames_per_match = pm_cfg.interval_s * 10.0  # 10 Hz frames
    return {
        "per_call_ms": t_pm,
        "interval_s": pm_cfg.interval_s,
        "amortized_ms": t_pm / frames_per_match,
    }


def _print_speed(args, rows: list[tuple], out: dict) -> None:
    print(
        f"\n## Localization cost per frame ({args.particles} particles, {args.bev_px}x{args.bev_px} BEV, "
        f"{args.threads} threads)\n"
    )
    print("| image | NCC reference ms | NCC fast ms | speed-up | max abs diff | fast ZNCC ms | PF step ms |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, a, b, r, d, z, p in rows:
        print(f"| {name} | {a:.1f} | {b:.1f} | {r:.1f}x | {d:.1e} | {z:.1f} | {p:.1f} |")
    pm = out["path_matching"]
    print(
        f"\npath matching: {pm['per_call_ms']:.1f} ms per call, every {pm['interval_s']:g} s -> "
        f"{pm['amortized_ms']:.2f} ms per frame amortized"
    )
    print(
        f"localization stage (SimiMapPose filter + path matching), amortized: "
        f"{out['localization_amortized_ms']:.1f} ms per frame (target <= 100 ms)"
    )


class _ColourSimilarity:
    """BEV road similarity by projecting colours onto the synthetic map's trail-grass axis."""

    def __init__(self, np) -> None:
        self.np = np
        self.trail = np.array([150, 120, 90], np.float32)
        self.grass = np.array([60, 110, 50], np.float32)

    def update(self, bev, trajectory_odom_xy):
        np = self.np
        d = self.trail - self.grass
        s = ((bev.pixels.astype(np.float32) - self.grass) @ d) / float(d @ d)
        return (np.clip(s, 0, 1) * bev.observed).astype(np.float32)

    def reset(self) -> None:
        pass


def _drive(np, seed: int, frames: int, bev_px: int):
    from synthetic_maps import bev_from_map, random_curve, rgb_map, trail_network

    from simimap.methods import MapPrior
    from simimap.types import BevImage, Frame, Health, ImuSamples, OdometryOutput, Pose2, matrix_from_pose2

    rng = np.random.default_rng(seed)
    route = random_curve(rng, 160.0, step_m=0.5)
    route = route[np.all(np.abs(route) < 140, axis=1)][: frames + 2]
    sim = trail_network(rng, size_m=320.0, n_trails=8, route=route)
    rgb = rgb_map(sim, rng)
    poses = [
        Pose2(p[0], p[1], float(np.arctan2(*(q - p)[::-1])))
        for p, q in zip(route[:-1], route[1:], strict=True)
    ]
    odom = Pose2(0.0, 0.0, 0.0)
    seq = []
    for i in range(1, len(poses)):
        d_true = poses[i - 1].between(poses[i])
        d = Pose2(d_true.x_m * 1.03, d_true.y_m, d_true.yaw_rad + 0.0005)
        odom = odom.compose(d)
        pix, obs = bev_from_map(rgb, poses[i].as_array(), bev_px, 0.2, rng, hole_fraction=0.3, noise_std=0.03)
        bev = BevImage(i * 0.1, np.clip(pix, 0, 255).astype(np.uint8), obs, odom, 0.2)
        o = OdometryOutput(i * 0.1, matrix_from_pose2(odom), d, np.diag([1e-4, 1e-4, 1e-6]), Health.OK)
        seq.append((Frame(i, i * 0.1, None, (), ImuSamples.empty(), None), o, bev, poses[i]))
    ang = rng.uniform(-np.pi, np.pi)
    r = rng.uniform(3.0, 5.0)
    start = Pose2(
        poses[0].x_m + r * np.cos(ang),
        poses[0].y_m + r * np.sin(ang),
        poses[0].yaw_rad + np.deg2rad(rng.choice([-1.0, 1.0])),
    )
    return MapPrior(rgb, route, satellite_similarity=sim), start, seq


def accuracy(args, np) -> dict:
    from simimap.methods import METHOD_PRESETS, MethodConfig, NccConfig, OdometryOnly, SimiMapPose
    from simimap.metrics import METRIC_KEYS, localization_metrics
    from simimap.path_matching import PathMatchingConfig

    off = PathMatchingConfig(enabled=False)
    eq3 = NccConfig(zero_mean=False)
    paper, tuned = METHOD_PRESETS["paper"], METHOD_PRESETS["tuned"]
    variants = {
        "odometry": None,
        "paper": paper.model_copy(update={"path_matching": off}),
        "paper + path matching": paper,
        "sharp (eq. 3 NCC)": MethodConfig(pf_preset="sharp", ncc=eq3, path_matching=off),
        "adaptive (eq. 3 NCC)": MethodConfig(pf_preset="adaptive", ncc=eq3, path_matching=off),
        "tuned (sharp + ZNCC)": tuned.model_copy(update={"path_matching": off}),
        "tuned + path matching": tuned,
    }
    # the error metrics from ate_m to within_1m (simimap.metrics' order), then this benchmark's own columns
    keys = (*METRIC_KEYS[METRIC_KEYS.index("ate_m"):METRIC_KEYS.index("within_1m") + 1], "particles", "ms_per_frame")
    res: dict[str, list[dict]] = {k: [] for k in variants}
    for seed in range(args.seeds):
        prior, start, seq = _drive(np, seed, args.frames, args.bev_px)
        gt = np.array([p.as_array() for *_, p in seq])
        t = np.array([f.t_s for f, *_ in seq])
        for name, cfg in variants.items():
            if cfg is None:
                method = OdometryOnly(prior)
            else:
                method = SimiMapPose(
                    prior, cfg.model_copy(update={"seed": seed}), bev_similarity=_ColourSimilarity(np)
                )
            method.reset(start, 0.0)
            t0 = time.perf_counter()
            est, counts = [], []
            for f, o, b, _ in seq:
                est.append(method.step(f, o, b).pose.as_array())
                counts.append(len(method.pf.state.weights) if cfg is not None else 0)
            ms = (time.perf_counter() - t0) / len(seq) * 1000.0
            r = localization_metrics(t, np.array(est), gt)
            r.update(ms_per_frame=ms, particles=float(np.mean(counts)))
            res[name].append(r)
    print(
        f"\n## Filter accuracy on synthetic drives ({args.seeds} seeds x {args.frames} frames, "
        f"{args.bev_px} px BEV, start 3-5 m / 1 deg off; mean over seeds)\n"
    )
    print("| variant | " + " | ".join(keys) + " | diverged |")
    print("|---|" + "---:|" * (len(keys) + 1))
    summary = {}
    for name, runs in res.items():
        mean = {k: float(np.mean([r[k] for r in runs])) for k in keys}
        mean["diverged"] = int(sum(r["diverged"] for r in runs))
        summary[name] = mean
        print(f"| {name} | " + " | ".join(f"{mean[k]:.2f}" for k in keys) + f" | {mean['diverged']} |")
    return summary


if __name__ == "__main__":
    raise SystemExit(main())
