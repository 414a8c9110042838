"""A run's results directory, the CLI/metrics.json contract (DESIGN.md), written and read here only.

Per method: metrics.json (`MethodMetrics`), estimate.tum, groundtruth.tum, odometry.tum, trajectory.png,
config.toml, trajectories.geojson (the three trajectories in WGS84 lon/lat), estimate_health.csv (the health of
every frame and its evidence); with several methods, one such
directory per method plus trajectory.png and comparison.json.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import tomli_w
from pydantic import BaseModel, ConfigDict, model_serializer, model_validator

from simimap.geo import GeoFrame, gnss_pose_map
from simimap.gis import trajectories_geojson
from simimap.health import EVIDENCE_FIELDS
from simimap.methods import OdometryOnly, method_spec
from simimap.metrics import covariance_quality, health_quality, localization_metrics, position_errors
from simimap.pipeline import RunRecord, StartPose
from simimap.trajectory import plot_trajectories, write_tum
from simimap.types import Estimate, GnssFix, Health, pose2_from_matrix, wrap_angle

METRICS_FILE = "metrics.json"
HEALTH_FILE = "estimate_health.csv"  # estimate.tum's companion: the health of every frame and its evidence
TRAJECTORIES_GEOJSON = "trajectories.geojson"
Reference = Literal["truth", "gnss"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class HealthFraction(_Model):
    """Fraction of frames at each estimator health (they sum to 1)."""

    ok: float
    degraded: float
    lost: float


class HealthQuality(_Model):
    """The health scored against the truth after the run (simimap.metrics.health_quality; absent when scored
    against GNSS): precision / recall of "lost" for error > 5 m and of "not ok" (degraded or lost) for error > 3 m
    (None: no frame flagged, or no frame over the error), with the frame counts they rest on."""

    lost_precision: float | None
    lost_recall: float | None
    frames_over_lost_error: int
    frames_lost: int
    not_ok_precision: float | None
    not_ok_recall: float | None
    frames_over_not_ok_error: int
    frames_not_ok: int


class CovarianceQuality(_Model):
    """The stated 2D position covariance scored against the truth after the run (simimap.metrics.
    covariance_quality; absent when scored against GNSS): mean NEES (2 when consistent), the fraction of frames
    with the truth inside the 95 % ellipse (0.95 when consistent), the mean area of that ellipse (m^2)."""

    nees_mean: float
    within_95_ellipse: float
    ellipse_95_area_mean_m2: float
    frames_singular: int


class SimulationInfo(_Model):
    """What a simulated run adds to metrics.json: the simulator's own cost and the drive's conditions."""

    sim_wall_s: float
    prior_wall_s: float  # world, satellite map and the methods' map prior
    sim_realtime_factor: float  # simulated seconds per wall second of the simulator alone
    drive_season: str
    time_of_day: str
    capture_season: str
    sim_failure: str | None  # None, or why the drive ended early (stuck, rolled over)


class MethodMetrics(_Model):
    """metrics.json of one method (DESIGN.md "CLI and output contract"): SI units, errors in metres.

    The JSON is flat: the `simulation` fields follow `health_fraction` at the top level, and are absent for a
    replayed log; `reference` is there only when it is "gnss" (absent: scored against the truth). `write`/`read`
    are the only writer and reader of the file."""

    method: str
    scene: str
    # localization_metrics (simimap.metrics.METRIC_KEYS), in that order
    distance_m: float
    frames: int
    ate_m: float
    lpe_m: float
    cross_track_abs_mean_m: float
    along_track_abs_mean_m: float
    yaw_abs_mean_deg: float
    p95_error_m: float
    max_error_m: float
    within_1m: float
    within_3m: float
    within_5m: float
    diverged: bool
    wall_s: float
    realtime_factor: float  # sim seconds / wall seconds of this method (shared stages it uses included)
    stage_ms: dict[str, float]  # mean ms per frame per stage
    health_fraction: HealthFraction
    # the health against the truth (simulated runs); written only when scored against the truth
    health_quality: HealthQuality | None = None
    covariance_quality: CovarianceQuality | None = None  # the same: only when scored against the truth
    # the mean error against where the prior map shows the truth (the truth moved by the map's own georegistration
    # error): what the method adds to the map's error (the ATE for a map registered exactly); a simulated run's
    # only, not one on the user's own GeoTIFF
    map_frame_ate_m: float | None = None
    # input a driver would drop, dropped and counted per kind (simimap.frame_check); written only when not empty
    input_skipped: dict[str, int] = {}
    # what the errors are measured against: the stream's truth, or (a real log or bag without truth) its GNSS/INS
    # fixes; written only when it is "gnss", so a file scored against the truth keeps the base commit's keys
    reference: Reference = "truth"
    simulation: SimulationInfo | None = None

    @model_validator(mode="before")
    @classmethod
    def _nest_simulation(cls, data: Any) -> Any:
        """Read the flat JSON: the simulation fields gathered into `simulation`."""
        if not isinstance(data, dict) or "simulation" in data:
            return data
        keys = SimulationInfo.model_fields
        if not any(k in data for k in keys):
            return data
        simulation = {k: data[k] for k in keys if k in data}
        return {k: v for k, v in data.items() if k not in keys} | {"simulation": simulation}

    @model_serializer(mode="wrap")
    def _flatten_simulation(self, handler) -> dict[str, Any]:
        out = handler(self)
        simulation = out.pop("simulation")
        if out["reference"] == "truth":
            del out["reference"]
        if not out["input_skipped"]:
            del out["input_skipped"]
        for k in ("health_quality", "covariance_quality", "map_frame_ate_m"):
            if out[k] is None:
                del out[k]
        return out if simulation is None else out | simulation

    @classmethod
    def column(cls, name: str) -> str:
        """`name` if it is a key of metrics.json (for tables that pick columns), else a ValueError."""
        if name not in cls.keys():
            raise ValueError(f"{name!r} is not a metrics.json key; choose from {cls.keys()}")
        return name

    @classmethod
    def keys(cls) -> list[str]:
        """Every key metrics.json of a simulated run (scored against the truth) holds, in file order."""
        optional = ("simulation", "reference", "input_skipped")
        return [k for k in cls.model_fields if k not in optional] + list(SimulationInfo.model_fields)

    def to_json(self) -> str:
        return json.dumps(self.model_dump(), indent=2, sort_keys=False) + "\n"

    def write(self, out_dir: Path) -> Path:
        path = out_dir / METRICS_FILE
        path.write_text(self.to_json())
        return path

    @classmethod
    def read(cls, path: Path) -> MethodMetrics:
        """metrics.json at `path` (a file, or a results directory holding one)."""
        path = path / METRICS_FILE if path.is_dir() else path
        return cls.model_validate(json.loads(path.read_text()))


@dataclass(frozen=True)
class GroundTruth:
    """What a run is scored against: (N,3) [x_m, y_m, yaw_rad] map-frame poses at the record's N frames, their
    heights z_m (N,) (None: unknown, written as 0) and what they are (metrics.json `reference`)."""

    xy_yaw: np.ndarray
    z_m: np.ndarray | None
    reference: Reference = "truth"


def ground_truth(record: RunRecord, geo: GeoFrame, source: str = "the stream") -> GroundTruth:
    """The stream's truth when every frame has it (the simulator's), else its GNSS/INS fixes (as in the paper):
    a frame's own fix, and for a frame without one (GNSS slower than the LiDAR) the fixes interpolated to its
    time, which must lie between two fixes."""
    if record.truth and len(record.truth) == record.frames:
        xy_yaw = np.array([pose2_from_matrix(s.T_map_base).as_array() for s in record.truth])
        return GroundTruth(xy_yaw, np.array([s.T_map_base[2, 3] for s in record.truth]))
    fixes = list({g.t_s: g for g in record.gnss if g is not None}.values())  # distinct, in time order
    if not fixes:
        raise ValueError(f"{source}: the stream has neither truth in every frame nor GNSS fixes to score against")
    xy_yaw = np.zeros((record.frames, 3))
    missing = np.array([g is None for g in record.gnss], dtype=bool)
    for i in np.flatnonzero(~missing):
        xy_yaw[i] = gnss_pose_map(record.gnss[i], geo).as_array()
    if missing.any():
        xy_yaw[missing] = gnss_reference(fixes, np.asarray(record.t_s)[missing], geo)
    return GroundTruth(xy_yaw, None, "gnss")


def gnss_reference(fixes: Sequence[GnssFix], t_s: np.ndarray, geo: GeoFrame) -> np.ndarray:
    """(N,3) map-frame [x_m, y_m, yaw_rad] of the GNSS/INS solutions `fixes` (time order) linearly interpolated
    to the times t_s (N,) (yaw unwrapped); t_s must lie within the fixes' time span."""
    tf = np.array([f.t_s for f in fixes])
    if len(t_s) and (np.min(t_s) < tf[0] - 1e-9 or np.max(t_s) > tf[-1] + 1e-9):
        raise ValueError(f"frames at {np.min(t_s):.3f}..{np.max(t_s):.3f} s lie outside the GNSS fixes' "
                         f"{tf[0]:.3f}..{tf[-1]:.3f} s; they cannot be scored against the GNSS")
    poses = np.array([gnss_pose_map(f, geo).as_array() for f in fixes])
    yaw = np.unwrap(poses[:, 2])
    out = np.column_stack([np.interp(t_s, tf, poses[:, 0]), np.interp(t_s, tf, poses[:, 1]), np.interp(t_s, tf, yaw)])
    out[:, 2] = wrap_angle(out[:, 2])
    return out


@dataclass(frozen=True)
class RunContext:
    """What every method's results of one run share: the scene's name, the truth scored against, the start (its
    GNSS fix anchors the odometry curve and the estimated heights), the resolved config (config.toml), the
    planned route (plots), the map frame's georeference (trajectories.geojson in lon/lat; None: not written)
    and, for a simulated run, the simulator's metrics."""

    scene: str
    truth: GroundTruth
    start: StartPose
    config: dict[str, Any]
    route_xy_map_m: np.ndarray | None = None
    simulation: SimulationInfo | None = None
    geo: GeoFrame | None = None
    input_skipped: dict[str, int] = dataclasses.field(default_factory=dict)  # simimap.frame_check.FrameAudit
    truth_on_map_xy_m: np.ndarray | None = None  # (N,2) where the prior map shows the truth (FrameSource.truth_on_map)


@dataclass(frozen=True)
class MethodResult:
    method: str
    metrics: MethodMetrics
    out_dir: Path


def method_metrics(record: RunRecord, method: str, ctx: RunContext) -> MethodMetrics:
    """Score one method of a run against the truth: its MethodMetrics."""
    est = np.array([e.pose.as_array() for e in record.estimates[method]])
    stages_s, wall_s = record.stages.of_method(method, uses_bev=method_spec(method).needs_bev)
    n = max(record.frames, 1)
    health = {h.value: float(np.mean([e.health is h for e in record.estimates[method]])) for h in Health}
    quality = cov_quality = map_frame_ate_m = None
    if ctx.truth.reference == "truth":
        if ctx.truth_on_map_xy_m is not None:
            map_frame_ate_m = float(np.mean(position_errors(est, ctx.truth_on_map_xy_m)))
        errors = position_errors(est, ctx.truth.xy_yaw)
        quality = HealthQuality(**health_quality(errors, [e.health.value for e in record.estimates[method]]))
        cov = np.array([e.cov_xy_yaw[:2, :2] for e in record.estimates[method]])
        cov_quality = CovarianceQuality(**covariance_quality(est[:, :2] - ctx.truth.xy_yaw[:, :2], cov))
    return MethodMetrics(
        method=method, scene=ctx.scene, **localization_metrics(np.asarray(record.t_s), est, ctx.truth.xy_yaw),
        wall_s=float(wall_s),
        realtime_factor=float(record.sim_time_s - record.t_s[0]) / wall_s if wall_s > 0 else float("inf"),
        stage_ms={k: 1000.0 * v / n for k, v in stages_s.items()},
        health_fraction=HealthFraction(**health), health_quality=quality, covariance_quality=cov_quality,
        map_frame_ate_m=map_frame_ate_m,
        reference=ctx.truth.reference,
        simulation=ctx.simulation, input_skipped=ctx.input_skipped,
    )


def odometry_in_map(record: RunRecord, start: StartPose) -> tuple[np.ndarray, np.ndarray]:
    """The raw odometry anchored at the first GNSS fix, as a real run would be: (N,3) [x_m, y_m, yaw_rad] map-frame
    poses (the plot's 'odometry' curve) and (N,) heights z_m, the fix's height plus the odometry's own climb
    (its frame is gravity-aligned, so its z is the map's up). The planar poses are moved rigidly, so that the
    start's roll and pitch stay out (re-expressed in the first base frame, a start on a slope bent the whole path:
    up to 1.1 m off the composed increments on the default route, until session 14)."""
    if not record.odometry_T:
        return np.zeros((0, 3)), np.zeros(0)
    P0 = pose2_from_matrix(record.odometry_T[0])
    xy_yaw = np.array([start.fix_map.compose(P0.between(pose2_from_matrix(T))).as_array() for T in record.odometry_T])
    z0 = record.odometry_T[0][2, 3]
    z_m = start.fix_z_m + np.array([T[2, 3] - z0 for T in record.odometry_T])
    return xy_yaw, z_m


def write_method_results(out_dir: Path, record: RunRecord, method: str, ctx: RunContext) -> MethodResult:
    """Score one method against the truth and write its results directory."""
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = method_metrics(record, method, ctx)
    metrics.write(out_dir)
    t = np.asarray(record.t_s)
    est = np.array([e.pose.as_array() for e in record.estimates[method]])
    odo, odo_z_m = odometry_in_map(record, ctx.start)
    gt = ctx.truth.xy_yaw
    # every method estimates a planar pose; its height is the odometry's own (never the truth's)
    write_tum(out_dir / "estimate.tum", t, est, odo_z_m)
    write_health_csv(out_dir / HEALTH_FILE, record.estimates[method])
    write_tum(out_dir / "groundtruth.tum", t, gt, 0.0 if ctx.truth.z_m is None else ctx.truth.z_m)
    write_tum(out_dir / "odometry.tum", t, odo, odo_z_m)
    plot_trajectories(
        out_dir / "trajectory.png", truth_xy=gt[:, :2], odometry_xy=odo[:, :2],
        estimates_xy={method: est[:, :2]}, route_xy=ctx.route_xy_map_m, title=f"{ctx.scene}: {method}",
    )
    (out_dir / "config.toml").write_text(tomli_w.dumps(_toml_safe(ctx.config)))
    if ctx.geo is not None:  # for GIS users (QGIS, geojson.io): the same trajectories in WGS84 lon/lat
        doc = trajectories_geojson(t, {"estimate": est, "groundtruth": gt, "odometry": odo}, ctx.geo,
                                   f"{ctx.scene}_{method}")
        (out_dir / TRAJECTORIES_GEOJSON).write_text(json.dumps(doc))
    return MethodResult(method, metrics, out_dir)


def write_health_csv(path: Path, estimates: Sequence[Estimate]) -> Path:
    """estimate.tum's companion: per frame its time, health, the rule that decided it and the evidence
    (simimap.health.HealthEvidence; empty cells for a method without it, NaN where not measured)."""
    cols = [c for c in EVIDENCE_FIELDS if c != "t_s"]
    lines = [",".join(["t_s", "health", "reason", *cols])]
    for e in estimates:
        ev = e.evidence or {}
        cells = [f"{e.t_s:.6f}", e.health.value, str(ev.get("reason", ""))]
        cells += [f"{float(ev[c]):.6g}" if c in ev else "" for c in cols]
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")
    return path


def read_health_csv(path: Path) -> tuple[np.ndarray, list[str], dict[str, np.ndarray]]:
    """(t_s (N,), health (N,) "ok"/"degraded"/"lost", evidence columns (N,) each, NaN where empty) of a file
    `write_health_csv` wrote."""
    rows = [line.split(",") for line in path.read_text().splitlines() if line]
    if not rows or rows[0][:3] != ["t_s", "health", "reason"]:
        raise ValueError(f"{path}: not a health file (its header must start with t_s,health,reason)")
    head, body = rows[0], rows[1:]
    t = np.array([float(r[0]) for r in body])
    cols = {c: np.array([float(r[i]) if r[i] else np.nan for r in body]) for i, c in enumerate(head) if i >= 3}
    return t, [r[1] for r in body], cols


def write_results(out_dir: Path, record: RunRecord, methods: Sequence[str], ctx: RunContext) -> list[MethodResult]:
    """One results directory per method: DIR itself for a single method, DIR/<method>/ for several (then also
    DIR/trajectory.png with every method and DIR/comparison.json, the list of their metrics)."""
    names = list(methods)
    results = [write_method_results(out_dir if len(names) == 1 else out_dir / n, record, n, ctx) for n in names]
    if len(names) > 1:
        plot_trajectories(
            out_dir / "trajectory.png", truth_xy=ctx.truth.xy_yaw[:, :2], route_xy=ctx.route_xy_map_m,
            odometry_xy=odometry_in_map(record, ctx.start)[0][:, :2],
            # the odometry method's estimate is the plot's odometry curve already
            estimates_xy={
                n: np.array([e.pose.as_array()[:2] for e in record.estimates[n]])
                for n in names if n != OdometryOnly.name
            },
            title=ctx.scene,
        )
        comparison = [r.metrics.model_dump() for r in results]
        (out_dir / "comparison.json").write_text(json.dumps(comparison, indent=2) + "\n")
    return results


def _toml_safe(obj: Any) -> Any:
    """TOML has no null: drop None values (they mean 'default')."""
    if isinstance(obj, dict):
        return {str(k): _toml_safe(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list | tuple):
        return [_toml_safe(v) for v in obj if v is not None]
    return obj


# The console summary: (metrics.json key, format) per column.
SUMMARY_COLUMNS: tuple[tuple[str, str], ...] = tuple(
    (MethodMetrics.column(name), fmt)
    for name, fmt in (
        ("method", "{}"), ("distance_m", "{:.0f}"), ("ate_m", "{:.2f}"), ("lpe_m", "{:.2f}"),
        ("cross_track_abs_mean_m", "{:.2f}"), ("along_track_abs_mean_m", "{:.2f}"), ("yaw_abs_mean_deg", "{:.2f}"),
        ("p95_error_m", "{:.2f}"), ("within_3m", "{:.2f}"), ("diverged", "{}"), ("realtime_factor", "{:.2f}"),
    )
)


def summary_table(results: Sequence[MethodResult], header: str = "") -> str:
    """A fixed-width table of the main metrics, one row per method."""
    names = [c for c, _ in SUMMARY_COLUMNS]
    rows = [[fmt.format(getattr(r.metrics, c)) for c, fmt in SUMMARY_COLUMNS] for r in results]
    widths = [max(len(n), *(len(row[i]) for row in rows)) for i, n in enumerate(names)]
    lines = [header] if header else []
    lines.append("  ".join(n.ljust(w) for n, w in zip(names, widths, strict=True)))
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in rows]
    return "\n".join(lines)
