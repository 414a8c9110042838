"""The sweep engine: many simulated runs from a suite TOML (benchmarks/suites/*.toml), one after another, in
spawned worker processes, or as Ray tasks; one table of their metrics (sweep.md) and every row (sweep.json).

Every run is validated before the first starts (its scene loads with its overrides, its methods exist, its label
is a plain folder name used once). Each run's folder carries the key of its resolved config (simimap.atomic
RESULT_MARKER), so `resume` skips the runs already finished with the same config and reruns the others. The table
is written from every finished run, also when some runs fail.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import tomllib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from simimap.atomic import check_out_dir, read_marker, staged_dir, write_marker
from simimap.config import merge_nested
from simimap.results import MethodMetrics
from testbed.sources import ScenarioOverrides

log = logging.getLogger(__name__)

# a run's label names its folder under the sweep's --out: a plain name, never a path (nothing lands outside)
LABEL_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$"


class SweepError(ValueError):
    """A suite file is missing or invalid, or the sweep cannot run as asked (the message says what to fix)."""


class SweepRun(ScenarioOverrides):
    """One run of a sweep suite: a scene (default: the suite's), the methods, scenario overrides, the matching
    methods' preset (simimap.methods.METHOD_PRESETS, as `simimap run --preset`) and keys of their config over it
    (simimap.methods.MethodConfig, nested tables merged key by key: `[runs.method_config] recovery = {enabled =
    true}`)."""

    label: str = Field(pattern=LABEL_PATTERN)
    scene: str | None = None  # defaults to the suite's scene
    method: str = "all"
    preset: str = "tuned"
    method_config: dict[str, Any] | None = None

    def pipeline_overrides(self) -> dict[str, Any] | None:
        """The PipelineConfig overrides of preset and method_config: the whole method section they give (validated;
        an unknown preset or a bad key raises ValueError naming it). None: the defaults (the tuned preset)."""
        from simimap.methods import METHOD_PRESETS

        if self.preset not in METHOD_PRESETS:
            raise ValueError(f"preset {self.preset!r} is not one of {sorted(METHOD_PRESETS)}")
        if not self.method_config and self.preset == "tuned":
            return None
        from testbed.experiment import pipeline_config

        base = {} if self.preset == "tuned" else METHOD_PRESETS[self.preset].model_dump(mode="json")
        try:
            cfg = pipeline_config(False, {"method": merge_nested(base, self.method_config or {})})
        except ValidationError as err:
            raise ValueError(f"method_config: {_validation_message(err)}") from None
        return {"method": cfg.method.model_dump(mode="json")}


class SweepSuite(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    scene: str = "default"
    runs: list[SweepRun] = Field(min_length=1)

    @model_validator(mode="after")
    def _labels_unique(self) -> SweepSuite:
        first: dict[str, int] = {}
        for i, run in enumerate(self.runs):
            if run.label in first:
                raise ValueError(f"runs {first[run.label] + 1} and {i + 1} both have label {run.label!r} (their "
                                 "results would share a folder); give each run its own label")
            first[run.label] = i
        return self


# The sweep table: the run's label, then these metrics.json keys.
SWEEP_COLUMNS: tuple[str, ...] = tuple(
    MethodMetrics.column(c)
    for c in ("method", "distance_m", "ate_m", "lpe_m", "cross_track_abs_mean_m", "along_track_abs_mean_m",
              "within_3m", "diverged")
)


def _validation_message(err: ValidationError) -> str:
    """The first error of a suite as 'key: what is wrong', with the count of the others."""
    e = err.errors()[0]
    key = ".".join(str(p) for p in e["loc"]) or "(top level)"
    msg = "unknown key; check its spelling (benchmarks/suites/)" if e["type"] == "extra_forbidden" else e["msg"]
    if e["type"] == "string_pattern_mismatch":
        msg = "must be a plain folder name (letters, digits, '_', '-', '.', not starting with '.' or '-')"
    more = f" (+{len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    return f"{key}: {msg.removeprefix('Value error, ')}{more}"


def load_suite(path: Path) -> SweepSuite:
    if not path.is_file():
        raise SweepError(f"{path}: no such suite file")
    try:
        return SweepSuite.model_validate(tomllib.loads(path.read_text(encoding="utf-8")))
    except UnicodeDecodeError as err:
        raise SweepError(f"{path}: not UTF-8 text (byte {err.start}); save the suite as UTF-8 TOML") from None
    except tomllib.TOMLDecodeError as err:
        raise SweepError(f"{path}: not valid TOML: {err}") from None
    except ValidationError as err:
        raise SweepError(f"{path}: invalid suite: {_validation_message(err)}") from None


@dataclass(frozen=True)
class PlannedRun:
    """A validated run of a suite: its resolved scene and methods and the key of its resolved config."""

    run: SweepRun
    scene: str
    methods: tuple[str, ...]
    key: str

    def metrics_dirs(self, run_dir: Path) -> list[Path]:
        """Where each method's metrics.json lies (simimap.results.write_results)."""
        return [run_dir] if len(self.methods) == 1 else [run_dir / m for m in self.methods]


def plan_sweep(suite_path: Path) -> tuple[SweepSuite, list[PlannedRun]]:
    """Load a suite and validate every run (its scene with its overrides, its methods) before any starts."""
    from simimap.methods import select_methods
    from testbed.check import check_scenario_inputs
    from testbed.experiment import Experiment
    from testbed.sources import SimulatedSource, load_scenario

    suite = load_suite(suite_path)
    planned = []
    for i, run in enumerate(suite.runs):
        scene = run.scene or suite.scene
        try:
            scenario = load_scenario(scene, run)  # a SweepRun is its own ScenarioOverrides
            check_scenario_inputs(scenario)
            methods = select_methods(run.method)
            overrides = run.pipeline_overrides()
        except ValueError as err:
            raise SweepError(f"{suite_path}: run {i + 1} ({run.label!r}): {err}") from None
        key = Experiment(SimulatedSource(scenario), methods, Path(run.label), pipeline_overrides=overrides).config_key()
        planned.append(PlannedRun(run, scene, methods, key))
    return suite, planned


def sweep_one(suite_scene: str, run: SweepRun, out_dir: str, command: str = "simimap sweep") -> list[dict[str, Any]]:
    """Worker body (runs in a spawned process or a Ray task): one simulated run, its metrics rows."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from simimap.methods import select_methods
    from testbed.experiment import Experiment
    from testbed.sources import SimulatedSource, load_scenario

    scenario = load_scenario(run.scene or suite_scene, run)
    result = Experiment(SimulatedSource(scenario), select_methods(run.method), Path(out_dir), command=command,
                        pipeline_overrides=run.pipeline_overrides()).run()
    return [{"label": run.label, **r.metrics.model_dump()} for r in result.results]


def finished_rows(plan: PlannedRun, run_dir: Path) -> list[dict[str, Any]] | None:
    """The rows of a run already finished in `run_dir` with the same resolved config, else None."""
    marker = read_marker(run_dir)
    if marker is None or marker.get("config_key") != plan.key:
        return None
    try:
        return [{"label": plan.run.label, **MethodMetrics.read(d).model_dump()} for d in plan.metrics_dirs(run_dir)]
    except (OSError, ValueError):  # a metrics file gone or damaged: run it again
        return None


def _check_run_dirs(planned: list[PlannedRun], root: Path) -> None:
    """A run's folder that exists but was not written by this project would be refused at its end: say so now."""
    for p in planned:
        d = root / p.run.label
        if d.exists() and (not d.is_dir() or (any(d.iterdir()) and read_marker(d) is None)):
            raise SweepError(f"{d} exists but is not a simimap result (no marker); move it away or choose "
                             "another --out")


def _execute(suite: SweepSuite, jobs: list[tuple[PlannedRun, Path]], workers: int, ray_address: str | None,
             command: str) -> dict[str, list[dict[str, Any]] | BaseException]:
    """Run the jobs; per label, its rows or the exception it ended with."""
    args = [(suite.scene, p.run, str(d), command) for p, d in jobs]
    labels = [p.run.label for p, _ in jobs]
    out: dict[str, list[dict[str, Any]] | BaseException] = {}
    if ray_address and jobs:
        try:
            import ray
        except ImportError:
            raise SweepError("a sweep on a Ray cluster needs Ray: pip install ray") from None
        ray.init(address=ray_address)
        remote = ray.remote(sweep_one)
        refs = [remote.remote(*a) for a in args]
        for label, ref in zip(labels, refs, strict=True):
            try:
                out[label] = ray.get(ref)
            except Exception as err:  # noqa: BLE001 (reported after the table is written)
                out[label] = err
    elif workers > 1 and jobs:
        # spawn, not fork: EGL contexts do not survive a fork (DESIGN.md)
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(sweep_one, *a) for a in args]
            for label, fut in zip(labels, futures, strict=True):
                try:
                    out[label] = fut.result()
                except Exception as err:  # noqa: BLE001
                    out[label] = err
    else:
        for label, a in zip(labels, args, strict=True):
            try:
                out[label] = sweep_one(*a)
            except Exception as err:  # noqa: BLE001
                out[label] = err
    return out


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _sweep_in(root: Path, suite: SweepSuite, planned: list[PlannedRun], workers: int, ray_address: str | None,
              resume: bool, command: str) -> tuple[str, BaseException | None]:
    """Run the sweep inside `root` and write its table from every finished run: (the table, the error of the
    runs that failed or None)."""
    rows: dict[str, list[dict[str, Any]]] = {}
    if resume:
        for stale in root.glob(".*.partial-*"):  # an interrupted run's staging folder (simimap.atomic)
            shutil.rmtree(stale, ignore_errors=True)
        for p in planned:
            if (done := finished_rows(p, root / p.run.label)) is not None:
                rows[p.run.label] = done
        log.info("resume: %d of %d runs already finished with the same config", len(rows), len(planned))
    todo = [(p, root / p.run.label) for p in planned if p.run.label not in rows]
    results = _execute(suite, todo, workers, ray_address, command)
    failed = {label: err for label, err in results.items() if isinstance(err, BaseException)}
    rows |= {label: r for label, r in results.items() if not isinstance(r, BaseException)}
    ordered = [row for p in planned if p.run.label in rows for row in rows[p.run.label]]
    _write_atomic(root / "sweep.json", json.dumps(ordered, indent=2) + "\n")
    table = sweep_table(suite.name, ordered)
    _write_atomic(root / "sweep.md", table + "\n")
    if not failed:
        return table, None
    label, err = next(iter(failed.items()))
    if not isinstance(err, ValueError | OSError):
        return table, err  # a bug, not an input problem: its traceback is wanted
    return table, SweepError(f"{len(failed)} of {len(planned)} runs failed, first {label!r}: {err}; the table holds "
                             f"the {len(planned) - len(failed)} finished runs; fix it and rerun with --resume")


def _check_sweep_out(out: Path, resume: bool, force: bool) -> None:
    """A new sweep needs an absent or empty --out; --resume and --force need one this project wrote (its marker)."""
    if resume and out.is_dir() and any(out.iterdir()) and read_marker(out) is None:
        raise SweepError(f"--out {out} holds no simimap marker, so it is no sweep to resume; choose the sweep's "
                         "folder or a new one")
    try:
        check_out_dir(out, force or resume)
    except ValueError as err:
        raise SweepError(f"{err}{'' if resume or force else ' (or --resume to continue it)'}") from None


def run_sweep(suite_path: Path, out: Path, workers: int = 1, ray_address: str | None = None, resume: bool = False,
              force: bool = False, command: str = "simimap sweep") -> str:
    """Run every run of a suite (in parallel when asked) and return one markdown table; also sweep.json.

    Every run is validated first. A new sweep, or `resume` (skip runs finished with the same resolved config), works
    in `out` itself, so an interrupted sweep can be resumed; `force` replaces an earlier sweep folder (one with
    the project's marker) whole once the new one has ended (the old one stays if it is interrupted)."""
    if resume and force:
        raise SweepError("--resume continues the sweep in --out and --force replaces it: pass one of them")
    suite, planned = plan_sweep(suite_path)
    _check_sweep_out(out, resume, force)
    if force and out.exists() and any(out.iterdir()):
        with staged_dir(out) as tmp:
            write_marker(tmp, command)
            table, error = _sweep_in(tmp, suite, planned, workers, ray_address, False, command)
    else:
        _check_run_dirs(planned, out)
        out.mkdir(parents=True, exist_ok=True)
        write_marker(out, command)
        table, error = _sweep_in(out, suite, planned, workers, ray_address, resume, command)
    if error is not None:
        raise error
    return table


def sweep_table(name: str, rows: list[dict[str, Any]]) -> str:
    """A markdown table: one row per run and method, SWEEP_COLUMNS after the label."""
    cols = ["label", *SWEEP_COLUMNS]
    lines = [f"## {name}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [f"{r[c]:.2f}" if isinstance(r[c], float) else str(r[c]) for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
