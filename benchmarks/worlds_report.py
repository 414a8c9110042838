"""Per-world and aggregate results of a benchmark-worlds sweep (issue 14): one markdown table, one plot.

    python benchmarks/worlds_report.py RUNS_DIR [--out DIR]

RUNS_DIR is a sweep's output folder (`simimap sweep SUITE --out RUNS_DIR`, suites from benchmarks/worlds.py):
RUNS_DIR/<world>/<method>/{metrics.json, estimate.tum, groundtruth.tum, config.toml} (or RUNS_DIR/<world>/ itself
for a one-method run). Writes into --out (default RUNS_DIR):

- worlds_report.md: a header (the git commit the runs recorded, the machine's core count, the realism profile, the
  prior's own error: the median over worlds of the map's misregistration along the true route, RMS, by which a
  localizer that matched the map perfectly would still be off), the aggregate table per method (median, p90 and
  worst ATE and LPE over worlds; the median ATE against where the map shows the truth, metrics.json
  `map_frame_ate_m`: what the method adds to the map's error; mean fraction of frames within 3 m and 5 m; the
  worst world's within-5 m fraction; mean and worst lost fraction, from metrics.json `health_fraction.lost`;
  divergences), the worlds' conditions with their prior's errors (config.toml `[prior_errors]`: the map's and the
  planned route's RMS offset from the truth), and the per-world table;
- worlds_report.json: the same numbers;
- worlds_error_vs_distance.png: position error against distance travelled, one line per world, one panel per
  method, computed from estimate.tum and groundtruth.tum with simimap.metrics.

The per-world scalars are the run's own metrics.json (the sweep's contract); only the curves are recomputed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from simimap.metrics import position_errors  # noqa: E402
from simimap.trajectory import read_tum  # noqa: E402

METHOD_ORDER = ("simimappose", "colormappose", "odometry")  # table and panel order; others follow by name
REPORT_MD = "worlds_report.md"
REPORT_JSON = "worlds_report.json"
PLOT_PNG = "worlds_error_vs_distance.png"


@dataclass(frozen=True)
class WorldResult:
    """One method's run on one world: its results folder, metrics.json and resolved scenario (config.toml)."""

    world: str
    method: str
    run_dir: Path
    metrics: dict[str, Any]
    scenario: dict[str, Any]
    prior_errors: dict[str, float]  # config.toml [prior_errors] (sim.realism.route.prior_errors); {} if none


def _method_key(method: str) -> tuple[int, str]:
    return (METHOD_ORDER.index(method) if method in METHOD_ORDER else len(METHOD_ORDER), method)


def _read_result(world: str, run_dir: Path) -> WorldResult:
    metrics = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
    config = run_dir / "config.toml"
    resolved = tomllib.loads(config.read_text(encoding="utf-8")) if config.is_file() else {}
    if "method" not in metrics:
        raise ValueError(f"{run_dir / 'metrics.json'} has no 'method' key: is it a simimap results folder?")
    return WorldResult(world, str(metrics["method"]), run_dir, metrics, resolved.get("scenario", {}),
                       resolved.get("prior_errors", {}))


def collect(runs_dir: Path) -> list[WorldResult]:
    """Every (world, method) result under a sweep output folder, sorted by method order then world label."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise ValueError(f"{runs_dir}: no such sweep output folder (run `simimap sweep SUITE --out {runs_dir}`)")
    results = []
    for world_dir in sorted(p for p in runs_dir.iterdir() if p.is_dir()):
        if (world_dir / "metrics.json").is_file():  # a one-method run writes its results in the world folder
            results.append(_read_result(world_dir.name, world_dir))
        for method_dir in sorted(p for p in world_dir.iterdir() if p.is_dir()):
            if (method_dir / "metrics.json").is_file():
                results.append(_read_result(world_dir.name, method_dir))
    if not results:
        raise ValueError(f"{runs_dir}: no <world>/<method>/metrics.json found; is this a sweep's --out folder?")
    return sorted(results, key=lambda r: (_method_key(r.method), r.world))


def _lost(m: dict[str, Any]) -> float:
    return float(m.get("health_fraction", {}).get("lost", math.nan))


def aggregate(results: Sequence[WorldResult]) -> dict[str, dict[str, float | int]]:
    """Per method, over its worlds: median / p90 (linear interpolation) / worst ATE and LPE (m), mean within_3m
    and within_5m, the minimum within_5m, mean and worst lost fraction, and the number of diverged worlds."""
    out: dict[str, dict[str, float | int]] = {}
    for method in sorted({r.method for r in results}, key=_method_key):
        ms = [r.metrics for r in results if r.method == method]
        ate = np.array([m["ate_m"] for m in ms], dtype=np.float64)
        lpe = np.array([m["lpe_m"] for m in ms], dtype=np.float64)
        w3 = np.array([m["within_3m"] for m in ms], dtype=np.float64)
        w5 = np.array([m["within_5m"] for m in ms], dtype=np.float64)
        lost = np.array([_lost(m) for m in ms], dtype=np.float64)
        on_map = np.array([m.get("map_frame_ate_m", math.nan) for m in ms], dtype=np.float64)
        out[method] = {
            "worlds": len(ms),
            "ate_median_m": float(np.median(ate)),
            "ate_p90_m": float(np.percentile(ate, 90)),
            "ate_worst_m": float(np.max(ate)),
            "map_frame_ate_median_m": float(np.median(on_map)) if not np.isnan(on_map).any() else math.nan,
            "lpe_median_m": float(np.median(lpe)),
            "lpe_p90_m": float(np.percentile(lpe, 90)),
            "lpe_worst_m": float(np.max(lpe)),
            "within_3m_mean": float(np.mean(w3)),
            "within_5m_mean": float(np.mean(w5)),
            "within_5m_min": float(np.min(w5)),
            "lost_mean": float(np.mean(lost)) if not np.isnan(lost).all() else math.nan,
            "lost_worst": float(np.nanmax(lost)) if not np.isnan(lost).all() else math.nan,
            "diverged": int(sum(bool(m["diverged"]) for m in ms)),
        }
    return out


def error_along_distance(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(distance_m (N,), error_m (N,)): distance travelled along the ground truth up to each frame, and the
    position error there (simimap.metrics.position_errors), from run_dir/estimate.tum and groundtruth.tum."""
    est = read_tum(Path(run_dir) / "estimate.tum").xy_yaw()
    gt = read_tum(Path(run_dir) / "groundtruth.tum").xy_yaw()
    err = position_errors(est[:, :2], gt[:, :2])
    step_m = np.linalg.norm(np.diff(gt[:, :2], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(step_m)]), err


def _commit(results: Sequence[WorldResult]) -> str:
    """The commit(s) the runs' markers record (simimap.atomic.write_marker); runs older than that record none, and
    then this checkout's commit is named as such."""
    from simimap.atomic import code_commit, read_marker

    found = set()
    for r in results:
        marker = read_marker(r.run_dir) or read_marker(r.run_dir.parent) or {}
        if marker.get("commit"):
            found.add(str(marker["commit"]))
    return ", ".join(sorted(found)) if found else f"{code_commit()} (this checkout's; the runs record none)"


def _profiles(results: Sequence[WorldResult]) -> str:
    found = sorted({str(r.scenario.get("realism", {}).get("profile", "")) for r in results} - {""})
    return ", ".join(found) if found else "none (the scenarios have no [realism] section)"


def _f(x: float, digits: int = 2) -> str:
    return "n/a" if isinstance(x, float) and math.isnan(x) else f"{x:.{digits}f}"


def _map_offset_m(r: WorldResult) -> float:
    return float(r.prior_errors.get("map_offset_rms_m", math.nan))


def _conditions(sc: dict[str, Any], prior_errors: dict[str, float]) -> dict[str, str]:
    g = lambda section, key: sc.get(section, {}).get(key, "?")  # noqa: E731
    p = lambda key: _f(float(prior_errors[key])) if key in prior_errors else "-"  # noqa: E731
    return {
        "map": str(g("satellite", "capture_season")),
        "drive": f"{g('drive', 'season')} {g('drive', 'time_of_day')}",
        "relief m": str(g("terrain", "relief_m")),
        "curvature": str(g("trails", "curvature")),
        "straights": str(g("trails", "straight_fraction")),
        "junctions / parallel": f"{g('trails', 'junctions')} / {g('trails', 'parallel_trails')}",
        "forest": str(g("vegetation", "forest_fraction")),
        "water": str(g("vegetation", "water_fraction")),
        "start error": f"{g('init', 'position_error_m')} m / {g('init', 'yaw_error_deg')} deg",
        "map offset m (RMS)": p("map_offset_rms_m"),
        "route offset m (RMS)": p("route_offset_rms_m"),
    }


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def markdown(results: Sequence[WorldResult], agg: dict[str, dict[str, float | int]], title: str = "") -> str:
    """The report: header line, aggregate table, conditions per world, per-world results."""
    worlds = sorted({r.world for r in results})
    cut = sorted({r.scenario.get("drive", {}).get("max_duration_s") for r in results} - {None})
    head = (f"commit {_commit(results)}; {os.cpu_count()} cores (os.cpu_count); realism profile: {_profiles(results)}; "
            f"{len(worlds)} world{'s' if len(worlds) != 1 else ''}")
    if cut:
        head += f"; drives cut at {', '.join(f'{c:g}' for c in cut)} s"
    floor = [o for o in ({r.world: _map_offset_m(r) for r in results}.values()) if not math.isnan(o)]
    if floor:
        head += (f"; the map's own misregistration along the true route, median over worlds {np.median(floor):.2f} m"
                 f" RMS (worst {max(floor):.2f} m): a localizer that matched the map perfectly is off by this much")
    lines = [f"## {title or 'Benchmark worlds'}", "", head, ""]
    rows = [[m, str(a["worlds"]), _f(a["ate_median_m"]), _f(a["ate_p90_m"]), _f(a["ate_worst_m"]),
             _f(a["map_frame_ate_median_m"]), _f(a["lpe_median_m"]), _f(a["lpe_p90_m"]), _f(a["lpe_worst_m"]),
             _f(a["within_3m_mean"]),
             _f(a["within_5m_mean"]), _f(a["within_5m_min"]), _f(a["lost_mean"]), _f(a["lost_worst"]),
             f"{a['diverged']}/{a['worlds']}"] for m, a in agg.items()]
    lines += _table(["method", "worlds", "ATE median m", "ATE p90 m", "ATE worst m",
                     "ATE vs the map's truth median m", "LPE median m", "LPE p90 m",
                     "LPE worst m", "within 3 m (mean)", "within 5 m (mean)", "within 5 m (worst world)",
                     "lost (mean)", "lost (worst)", "diverged"], rows)
    by_world = {r.world: r for r in results}
    cond_rows = [[w, *_conditions(by_world[w].scenario, by_world[w].prior_errors).values()] for w in worlds]
    lines += ["", "### Worlds", ""] + _table(["world", *_conditions({}, {}).keys()], cond_rows)
    per = []
    for r in results:
        m = r.metrics
        per.append([r.world, r.method, _f(float(m["distance_m"]), 0), _f(m["ate_m"]),
                    _f(float(m.get("map_frame_ate_m", math.nan))), _f(m["lpe_m"]),
                    _f(m["max_error_m"]), _f(m["within_3m"]), _f(m["within_5m"]), _f(_lost(m)),
                    "yes" if m["diverged"] else "no", str(m.get("sim_failure") or "")])
    lines += ["", "### Per world", ""] + _table(
        ["world", "method", "distance m", "ATE m", "ATE vs the map's truth m", "LPE m", "max m", "within 3 m",
         "within 5 m", "lost", "diverged", "sim failure"], per)
    return "\n".join(lines) + "\n"


def plot(results: Sequence[WorldResult], path: Path, title: str = "") -> Path:
    """Error against distance travelled: one panel per method, one line per world (log error axis)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    methods = sorted({r.method for r in results}, key=_method_key)
    worlds = sorted({r.world for r in results})
    colours = {w: f"C{i % 10}" for i, w in enumerate(worlds)}
    fig = Figure(figsize=(5.0 * len(methods), 4.2), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(methods), sharey=True, squeeze=False)[0]
    for ax, method in zip(axes, methods, strict=True):
        for r in (r for r in results if r.method == method):
            dist_m, err_m = error_along_distance(r.run_dir)
            ax.plot(dist_m, np.maximum(err_m, 1e-2), lw=1.0, color=colours[r.world], label=r.world)
        for level_m in (3.0, 5.0):
            ax.axhline(level_m, color="0.4", lw=0.8, ls=":")
        ax.set_yscale("log")
        ax.set_title(method)
        ax.set_xlabel("distance travelled (m)")
        ax.grid(True, which="major", alpha=0.3)
    axes[0].set_ylabel("position error (m)")
    if len(worlds) <= 20:
        axes[-1].legend(fontsize=6, loc="upper left", ncol=2)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _json_safe(obj: Any) -> Any:
    """NaN (a metric the run did not record) as null: JSON has no NaN."""
    if isinstance(obj, float) and math.isnan(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_json_safe(v) for v in obj]
    return obj


def _suite_title(runs_dir: Path) -> str:
    sweep_md = runs_dir / "sweep.md"  # the sweep's own table starts with "## <suite name>"
    if sweep_md.is_file():
        first = sweep_md.read_text(encoding="utf-8").splitlines()[:1]
        if first and first[0].startswith("## "):
            return first[0][3:].strip()
    return ""


def write_report(runs_dir: Path, out_dir: Path | None = None) -> tuple[str, Path, Path, Path]:
    """Read a sweep folder; write the markdown, JSON and plot into out_dir (default runs_dir).

    Returns (markdown, md path, json path, png path)."""
    runs_dir = Path(runs_dir)
    out_dir = Path(out_dir) if out_dir is not None else runs_dir
    results = collect(runs_dir)
    agg = aggregate(results)
    title = _suite_title(runs_dir)
    md = markdown(results, agg, title)
    out_dir.mkdir(parents=True, exist_ok=True)
    md_path = out_dir / REPORT_MD
    md_path.write_text(md + f"\n![error against distance]({PLOT_PNG})\n", encoding="utf-8")
    json_path = out_dir / REPORT_JSON
    json_path.write_text(json.dumps(_json_safe({
        "commit": _commit(results), "cores": os.cpu_count(), "title": title, "aggregate": agg,
        "worlds": [{"world": r.world, "method": r.method, **{k: r.metrics.get(k) for k in (
            "distance_m", "ate_m", "map_frame_ate_m", "lpe_m", "max_error_m", "within_3m", "within_5m",
            "diverged")},
            "lost": _lost(r.metrics), "prior_errors": r.prior_errors} for r in results],
    }), indent=2) + "\n", encoding="utf-8")
    png_path = plot(results, out_dir / PLOT_PNG, title)
    return md, md_path, json_path, png_path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", help="a sweep's --out folder")
    ap.add_argument("--out", default=None, help="where to write the report (default: the runs folder)")
    args = ap.parse_args(argv)
    try:
        md, md_path, json_path, png_path = write_report(Path(args.runs), Path(args.out) if args.out else None)
    except (ValueError, KeyError, OSError) as err:
        print(f"worlds_report.py: error: {err}", file=sys.stderr)
        return 2
    print(md)
    print(f"wrote {md_path}, {json_path}, {png_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
