"""The localizer and the whole job against the clock (issue 15): ms per stage and per frame, real-time factor, peak
memory, the work each stage does and the floor that work implies on one core, and the reference path in the same
run.

Configurations (each in a fresh child process, so that its peak memory is its own; the whole process tree's RSS
is sampled every 0.2 s, the simulation worker included; peak_rss.json also holds the main process's own peak):

- `run`: `simimap run SCENE --method simimappose` as the CLI runs it: the simulation in a worker process that
  runs ahead, the BEV's cameras only (RGB by day).
- `run_all`: the same with every method (`make run`'s job).
- `run_reference`: the job as it stood when issue 15 was filed: the simulation in this process between the
  localizer's frames, all six cameras simulated, the reference NCC (one warp per particle).
- `replay`: `simimap replay LOG --method simimappose`: the BEV's cameras decoded, a reader thread ahead.
- `replay_reference`: every camera decoded in the localizer's thread, the reference NCC.

Per configuration: the command's wall time (start-up, world and satellite similarity map included) and its
real-time factor (simulated s / wall s); SimiMapPose's localization ms per frame (odometry, BEV, similarity, NCC +
particle filter, path matching, health: metrics.json stage_ms) and its real-time factor; peak RSS; ATE / LPE.

Work and floor (from the `replay` run's frames): the work each stage did per frame, counted from its inputs
(points registered x iterations x candidate neighbours for the ICP; U-Net multiply-accumulates; particles x
observed pixels for the NCC; LiDAR points and BEV pixels for the BEV), and the time that work takes at this
machine's measured one-core peak (float32 multiply-accumulates per second, a 1-thread matmul). A floor is the
arithmetic alone at peak: memory traffic, hashing and Python are extra, so a stage's distance to it says how much
room there is, not that it is reachable (the odometry and the BEV are bound by scattered memory access: voxel
hashing and per-point lookups, not arithmetic).

    python benchmarks/bench_pipeline.py --log LOG [--scene default] [--max-duration S] [--only run,replay]
        --out DIR
    python benchmarks/bench_pipeline.py --seeds 0,1,2 [--scene default] [--max-duration S] --out DIR

The second form is the accuracy check: every method on the fast path and on the reference path (the reference
NCC, in-process simulation, all cameras), one run per seed, their mean ATE / LPE side by side (DIR/accuracy.md).

Results: DIR/pipeline.json and DIR/pipeline.md (the README's table). Each configuration's result folder stays in
DIR/runs/ (metrics.json), and a configuration already measured there is not run again (delete it to rerun).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CONFIGS = ("run", "run_all", "run_reference", "replay", "replay_reference")
ACCURACY_CONFIGS = ("run_all", "run_all_reference")  # per seed with --seeds: every method, fast and reference
ALL_METHODS = ("simimappose", "colormappose", "odometry")  # what the run_all configurations localize
REFERENCE_NCC = {"method": {"ncc": {"method": "reference"}}}


# --------------------------------------------------------------------------------------- one configuration (child)
def _child(config: str, args: argparse.Namespace) -> None:
    """Run one configuration in this process and write its result folder (args.result)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from testbed.cli import _set_threads

    _set_threads(None)  # the CLI's default: one thread per library
    from testbed.experiment import Experiment
    from testbed.sources import LogSource, ScenarioOverrides, SimulatedSource, load_scenario

    reference = config.endswith("_reference")
    methods = ALL_METHODS if config.startswith("run_all") else ("simimappose",)
    counter = _WorkCounter() if config == "replay" else None
    if config.startswith("run"):
        scenario = load_scenario(args.scene, ScenarioOverrides(max_duration_s=args.max_duration, seed=args.seed))
        source = SimulatedSource(scenario, worker=not reference, cameras="all" if reference else "bev")
    else:
        source = LogSource(Path(args.log), cameras="all" if reference else "bev", read_ahead=0 if reference else None)
    experiment = Experiment(source, methods, Path(args.result), cache_dir=ROOT / ".cache/simimap",
                            pipeline_overrides=REFERENCE_NCC if reference else None,
                            on_frame=[counter] if counter else ())
    t0 = time.perf_counter()
    experiment.run()
    wall_s = time.perf_counter() - t0
    extra = {"command_wall_s": wall_s}
    if counter is not None:
        extra["work"] = counter.summary()
    (Path(args.result) / "bench.json").write_text(json.dumps(extra, indent=1))


class _WorkCounter:
    """Per-frame work counts of the localizer's stages (an Experiment on_frame callback; cheap: sizes only)."""

    def __init__(self) -> None:
        self.frames = 0
        self.sums: dict[str, float] = {}
        self.unet_macs: float | None = None

    def add(self, key: str, value: float) -> None:
        self.sums[key] = self.sums.get(key, 0.0) + float(value)

    def __call__(self, frame: Any, loc: Any, estimates: Any) -> None:
        import numpy as np

        self.frames += 1
        ocfg = loc.odometry.cfg
        if frame.scan is not None and self.frames % 10 == 0:  # the ICP's source points: the scan, downsampled
            from kiss_icp.voxelization import voxel_down_sample

            pts = frame.scan.points_lidar_m[np.all(np.isfinite(frame.scan.points_lidar_m), axis=1)]
            voxel = loc.odometry._kcfg.mapping.voxel_size * ocfg.source_voxel_factor
            self.add("icp_source_points", 10 * len(voxel_down_sample(pts, voxel)))
        if frame.scan is not None:
            self.add("lidar_points", len(frame.scan.points_lidar_m))
        bev = loc.last_bev
        method = loc.methods["simimappose"]
        if bev is not None:
            observed = int(bev.observed.sum())
            self.add("bev_pixels", bev.observed.size)
            self.add("bev_observed_pixels", observed)
            pf = method.pf.state
            if pf is not None:
                self.add("ncc_particle_pixels", len(pf.particles) * observed)
            sim = method.bev_similarity
            if getattr(sim, "last_ran_network", False):
                self.add("unet_runs", 1)
                if self.unet_macs is None:
                    self.unet_macs = _unet_macs(sim, bev)
                self.add("unet_macs", self.unet_macs)
                self.add("prototype_macs", bev.observed.size * sim.cfg.feature_scale ** 2
                         * sim.extractor.feature_channels * max(1, len(sim.prototypes)))

    def summary(self) -> dict[str, float]:
        return {"frames": self.frames, **{k: v / max(self.frames, 1) for k, v in self.sums.items()}}


def _unet_macs(sim: Any, bev: Any) -> float:
    """Multiply-accumulates of one U-Net pass on this BEV at the similarity's feature scale (conv layers)."""
    import torch

    h, w = bev.observed.shape
    f = sim.extractor.model.cfg.downsample_factor
    s = sim.cfg.feature_scale
    hh, ww = (int(round(h * s)) + f - 1) // f * f, (int(round(w * s)) + f - 1) // f * f
    macs = [0.0]

    def hook(mod: torch.nn.Module, inp: Any, out: torch.Tensor) -> None:
        k = mod.kernel_size[0] * mod.kernel_size[1]
        cin = mod.in_channels // mod.groups
        if isinstance(mod, torch.nn.ConvTranspose2d):
            macs[0] += inp[0].numel() * mod.out_channels * k
        else:
            macs[0] += out.numel() * cin * k

    net = sim.extractor.model
    hooks = [m.register_forward_hook(hook) for m in net.modules()
             if isinstance(m, (torch.nn.Conv2d, torch.nn.ConvTranspose2d))]
    with torch.no_grad():
        net.encode_decode(torch.zeros(1, 3, hh, ww))
    for hk in hooks:
        hk.remove()
    return macs[0]


# ---------------------------------------------------------------------------------------------------- the parent
def _tree_rss_bytes(pid: int) -> dict[int, int]:
    """RSS of a process and of each of its descendants, by pid (Linux /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            children.setdefault(int(fields[1]), []).append(int(d.name))
            rss[int(d.name)] = int(fields[21]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, IndexError, ValueError):
            continue
    out, todo = {}, [pid]
    while todo:
        p = todo.pop()
        out[p] = rss.get(p, 0)
        todo.extend(children.get(p, ()))
    return out


def _measure(config: str, args: argparse.Namespace, result: Path) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--child", config, "--result", str(result), "--scene", args.scene,
           "--max-duration", str(args.max_duration or 0)] + (["--log", str(args.log)] if args.log else [])
    cmd += ["--seed", str(args.seed)] if args.seed is not None else []
    proc = subprocess.Popen(cmd, cwd=ROOT)
    peak = [0, 0]  # the whole tree's, the main process's
    done = threading.Event()

    def sample() -> None:
        while not done.wait(0.2):
            rss = _tree_rss_bytes(proc.pid)
            peak[0], peak[1] = max(peak[0], sum(rss.values())), max(peak[1], rss.get(proc.pid, 0))

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    rc = proc.wait()
    done.set()
    sampler.join()
    if rc != 0:
        raise SystemExit(f"configuration {config} failed (exit {rc})")
    (result / "peak_rss.json").write_text(json.dumps({"peak_rss_gb": peak[0] / 1e9, "peak_rss_main_gb": peak[1] / 1e9}))
    return _read(result)


def _read(result: Path) -> dict[str, Any]:
    bench = json.loads((result / "bench.json").read_text())
    metrics_path = result / "metrics.json"
    if not metrics_path.exists():
        metrics_path = result / "simimappose" / "metrics.json"
    m = json.loads(metrics_path.read_text())
    rss = json.loads((result / "peak_rss.json").read_text())
    out = {"command_wall_s": bench["command_wall_s"], "peak_rss_gb": rss["peak_rss_gb"],
           "peak_rss_main_gb": rss.get("peak_rss_main_gb"), "ate_m": m["ate_m"], "lpe_m": m["lpe_m"],
           "stage_ms": m["stage_ms"], "loc_wall_s": m["wall_s"], "loc_realtime_factor": m["realtime_factor"],
           "sim_wall_s": m.get("sim_wall_s"), "frames": m["frames"]}
    out["sim_time_s"] = m["wall_s"] * m["realtime_factor"]
    out["command_realtime_factor"] = out["sim_time_s"] / bench["command_wall_s"]
    if "work" in bench:
        out["work"] = bench["work"]
    return out


def peak_macs_per_s() -> float:
    """Float32 multiply-accumulates per second of one core at its best (a 1-thread 512x512 matmul)."""
    import torch

    torch.set_num_threads(1)
    a, b = torch.randn(512, 512), torch.randn(512, 512)
    best = float("inf")
    for _ in range(20):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 512 ** 3 / best


def floors_ms(work: dict[str, float], macs_per_s: float, odo_cfg: Any) -> dict[str, tuple[str, float]]:
    """Per stage: (the work per frame in words, the floor in ms at `macs_per_s`)."""
    icp_pairs = work.get("icp_source_points", 0.0) * odo_cfg.max_iterations * 27 * odo_cfg.max_points_per_voxel
    ncc = work.get("ncc_particle_pixels", 0.0)
    unet = work.get("unet_macs", 0.0)
    proto = work.get("prototype_macs", 0.0)
    bev_px = work.get("lidar_points", 0.0)
    return {
        # per LiDAR point ~30 MAC (deskew: Rodrigues and the frame change; voxel hashing), per ICP pair 4
        "odometry": (f"{work.get('lidar_points', 0):.0f} points deskewed and voxelized; ICP "
                     f"{work.get('icp_source_points', 0):.0f} points x {odo_cfg.max_iterations} iterations x "
                     f"27x{odo_cfg.max_points_per_voxel} neighbours",
                     (work.get("lidar_points", 0.0) * 30 + icp_pairs * 4) / macs_per_s * 1e3),
        "bev": (f"{bev_px:.0f} LiDAR points projected, {work.get('bev_pixels', 0):.0f} pixels",
                (bev_px * 20 + work.get("bev_pixels", 0.0) * 6) / macs_per_s * 1e3),
        "similarity": (f"U-Net {unet / 1e9:.2f} GMAC + prototypes {proto / 1e6:.0f} MMAC "
                       f"({work.get('unet_runs', 0):.2f} runs/frame)", (unet + proto) / macs_per_s * 1e3),
        "ncc_pf": (f"{ncc / 1e6:.1f} M particle x observed pixel", ncc * 2 / macs_per_s * 1e3),
    }


def table(results: dict[str, dict[str, Any]], floors: dict[str, tuple[str, float]] | None, cores: int,
          macs_per_s: float) -> str:
    lines = [f"{cores} cores; one core's float32 peak {macs_per_s / 1e9:.1f} GMAC/s", "",
             "| configuration | command wall s | command x real time | SimiMapPose ms/frame | localization x real "
             "time | odometry | BEV | similarity | NCC + PF | path matching | peak RSS GB | ATE m | LPE m |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        s = r["stage_ms"]
        total = s.get("odometry", 0) + s.get("bev", 0) + s.get("simimappose_total", 0)
        lines.append(f"| {name} | {r['command_wall_s']:.0f} | {r['command_realtime_factor']:.2f} | {total:.1f} | "
                     f"{r['loc_realtime_factor']:.2f} | {s.get('odometry', 0):.1f} | {s.get('bev', 0):.1f} | "
                     f"{s.get('similarity', 0):.1f} | {s.get('ncc_pf', 0):.1f} | {s.get('path_matching', 0):.1f} | "
                     f"{r['peak_rss_gb']:.2f} | {r['ate_m']:.2f} | {r['lpe_m']:.2f} |")
    for ref, fast in (("run_reference", "run"), ("replay_reference", "replay")):
        if ref in results and fast in results:
            a, b = results[ref], results[fast]
            lines.append("")
            lines.append(f"{fast} against {ref}: command {a['command_wall_s'] / b['command_wall_s']:.2f}x faster, "
                         f"ATE {b['ate_m']:.3f} vs {a['ate_m']:.3f} m, LPE {b['lpe_m']:.3f} vs {a['lpe_m']:.3f} m")
    if floors and "replay" in results:
        s = results["replay"]["stage_ms"]
        lines += ["", "| stage (replay) | work per frame | measured ms | floor ms at one core's peak "
                      "| measured / floor |", "|---|---|---|---|---|"]
        for stage, (words, floor) in floors.items():
            ms = s.get(stage, 0.0)
            ratio = ms / floor if floor else float("nan")
            lines.append(f"| {stage} | {words} | {ms:.1f} | {floor:.2f} | {ratio:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--log", type=Path, help="sensor log for the replay configurations (simimap record)")
    ap.add_argument("--scene", default="default")
    ap.add_argument("--max-duration", type=float, default=0.0, help="cap the simulated drives (s; 0: whole route)")
    ap.add_argument("--only", default=",".join(CONFIGS), help=f"comma-separated subset of {CONFIGS}")
    ap.add_argument("--seeds", help="the accuracy check instead: every method, fast and reference path, on the "
                                    "scene with each of these comma-separated seeds (mean ATE / LPE compared)")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--child", choices=CONFIGS + ACCURACY_CONFIGS[1:], help=argparse.SUPPRESS)
    ap.add_argument("--result", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.max_duration <= 0:
        args.max_duration = None
    if args.child:
        _child(args.child, args)
        return 0
    if args.out is None:
        ap.error("--out is required")
    if args.seeds:
        return accuracy(args, [int(x) for x in args.seeds.split(",")])
    configs = [c for c in args.only.split(",") if c]
    bad = [c for c in configs if c not in CONFIGS]
    if bad:
        ap.error(f"--only: unknown configuration(s) {bad}; choose from {CONFIGS}")
    if any(c.startswith("replay") for c in configs) and args.log is None:
        ap.error("the replay configurations need --log LOG (simimap record SCENE --out LOG)")
    results = {}
    for config in configs:
        result = args.out / "runs" / config
        if (result / "peak_rss.json").exists():
            print(f"{config}: measured before, read from {result}", flush=True)
            results[config] = _read(result)
            continue
        print(f"{config}: running", flush=True)
        results[config] = _measure(config, args, result)
        print(f"{config}: {results[config]['command_wall_s']:.0f} s", flush=True)
    from simimap.odometry import OdometryConfig

    macs = peak_macs_per_s()
    work = results.get("replay", {}).get("work")
    floors = floors_ms(work, macs, OdometryConfig()) if work else None
    cores = os.cpu_count() or 0
    (args.out / "pipeline.json").write_text(json.dumps({"cores": cores, "peak_macs_per_s": macs, "results": results,
                                                        "floors_ms": floors}, indent=1))
    md = table(results, floors, cores, macs)
    (args.out / "pipeline.md").write_text(md)
    print(md)
    return 0


def accuracy(args: argparse.Namespace, seeds: list[int]) -> int:
    """Issue 15's accuracy check: mean ATE and LPE per method over `seeds`, this path against the reference."""
    rows: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for seed in seeds:
        args.seed = seed
        for config in ACCURACY_CONFIGS:
            result = args.out / "runs" / f"{config}-seed{seed}"
            if not (result / "peak_rss.json").exists():
                print(f"{config} seed {seed}: running", flush=True)
                _measure(config, args, result)
            for method in ALL_METHODS:
                m = json.loads((result / method / "metrics.json").read_text())
                rows.setdefault((method, config), []).append((m["ate_m"], m["lpe_m"]))
    lines = [f"seeds {seeds}, {args.scene}, max duration {args.max_duration or 'whole route'} s", "",
             "| method | ATE m (this / reference) | LPE m (this / reference) | within max(10 %, 0.05 m) |",
             "|---|---|---|---|"]
    for method in ALL_METHODS:
        (a_ate, a_lpe), (r_ate, r_lpe) = (tuple(sum(v) / len(v) for v in zip(*rows[(method, c)], strict=True))
                                          for c in ACCURACY_CONFIGS)
        ok = all(abs(a - r) <= max(0.1 * r, 0.05) for a, r in ((a_ate, r_ate), (a_lpe, r_lpe)))
        lines.append(f"| {method} | {a_ate:.3f} / {r_ate:.3f} | {a_lpe:.3f} / {r_lpe:.3f} | {'yes' if ok else 'no'} |")
    md = "\n".join(lines) + "\n"
    (args.out / "accuracy.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
