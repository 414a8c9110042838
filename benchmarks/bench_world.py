"""World build benchmark: generate_world + export_world per scene, time and peak memory, per km of route.

    python benchmarks/bench_world.py                 # smoke, default, paper_5km, paper_10km
    python benchmarks/bench_world.py smoke default   # some scenes
    python benchmarks/bench_world.py --no-export     # generate_world only

Each scene runs in a fresh child process, so its peak resident memory (ru_maxrss) is its own. The issue-2
budget for paper_10km is 2 minutes and 6 GB for `simimap world` (= generate_world + export_world).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENES = ("smoke", "default", "paper_5km", "paper_10km")


def _one(scene: str, export: bool) -> dict:
    sys.path.insert(0, str(ROOT))
    from sim.scenario import load_scenario
    from sim.world.export import export_world
    from sim.world.generate import generate_world
    from sim.world.orthophoto import satellite_canvas

    sc = load_scenario(scene)
    t0 = time.perf_counter()
    world = generate_world(sc)
    t1 = time.perf_counter()
    export_s = float("nan")
    if export:
        with tempfile.TemporaryDirectory() as d:
            export_world(world, d)
        export_s = time.perf_counter() - t1
    sat = satellite_canvas(world)
    # on-demand rendering speed: one 1000 x 1000 px canvas at 0.2 m/px on the route (median of 3)
    from sim.scenario import Season, TimeOfDay
    from sim.world.appearance import render_ground
    from sim.world.orthophoto import render_orthophoto
    from simimap.geo import MapCanvas
    from simimap.types import Modality

    canvas = MapCanvas.around(world.route_xy_map_m[len(world.route_xy_map_m) // 2], 1000, 0.2)

    def ms(fn) -> float:
        times = []
        for _ in range(3):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return 1000.0 * sorted(times)[1]

    ground_ms = ms(lambda: render_ground(world, canvas, Season.WINTER, TimeOfDay.DAY, Modality.RGB))
    ir_ms = ms(lambda: render_ground(world, canvas, Season.SUMMER, TimeOfDay.NIGHT, Modality.IR))
    ortho_ms = ms(lambda: render_orthophoto(world, canvas))
    return {
        "ground_ms": ground_ms,
        "ir_ms": ir_ms,
        "ortho_ms": ortho_ms,
        "scene": scene,
        "route_km": sc.trails.route_length_m / 1000.0,
        "generate_s": t1 - t0,
        "export_s": export_s,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "height_px": f"{world.canvas.width_px}x{world.canvas.height_px}",
        "sat_px": f"{sat.width_px}x{sat.height_px}",
        "bbox_km": "{:.2f}x{:.2f}".format(
            *(world.route_xy_map_m.max(0) - world.route_xy_map_m.min(0)) / 1000.0
        ),
        "objects": len(world.objects),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="*", default=list(SCENES))
    ap.add_argument("--no-export", action="store_true", help="time generate_world only")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(_one(args.child, not args.no_export)))
        return
    rows = []
    for scene in args.scenes:
        cmd = [sys.executable, __file__, "--child", scene] + (["--no-export"] if args.no_export else [])
        out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if out.returncode != 0:
            sys.stderr.write(out.stderr)
            raise SystemExit(f"{scene}: failed")
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"world build, {os.cpu_count()} cores, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '-')}")
    head = (
        "scene",
        "km",
        "gen s",
        "export s",
        "total s",
        "s/km",
        "peak MB",
        "MB/km",
        "bbox km",
        "height px",
        "satellite px",
        "objects",
    )
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    for r in rows:
        total = r["generate_s"] + (0.0 if math.isnan(r["export_s"]) else r["export_s"])
        print(
            f"| {r['scene']} | {r['route_km']:.2f} | {r['generate_s']:.1f} | {r['export_s']:.1f} "
            f"| {total:.1f} "
            f"| {total / r['route_km']:.1f} | {r['peak_mb']:.0f} | {r['peak_mb'] / r['route_km']:.0f} "
            f"| {r['bbox_km']} | {r['height_px']} | {r['sat_px']} | {r['objects']} |"
        )
    _print_render(rows)


def _print_render(rows: list[dict]) -> None:
    print("\non-demand rendering, one 1000x1000 px canvas at 0.2 m/px (median of 3, ms)")
    print("| scene | render_ground RGB winter | render_ground IR night | render_orthophoto |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['ground_ms']:.0f} | {r['ir_ms']:.0f} | {r['ortho_ms']:.0f} |")


if __name__ == "__main__":
    main()
