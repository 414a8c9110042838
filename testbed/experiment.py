"""One localization experiment: a frame source (a simulated scenario, a sensor log or a ROS 2 bag) in, a results
folder out.

`Experiment.run()` is the data flow, step by step: the frame stream, the prior map, the initial pose, the
localizer, the evaluation and the writers. `simimap run`, `replay`, `localize` and `sweep` and the benchmarks all
run one.

    source.map_prior() ─► build_prior ─► MapPrior ──────────────┐
    source.open(BEV cameras) ─► first frame ─► start_pose ─► Localizer.run(frames) ─► RunRecord
                                                                 └─► ground_truth ─► write_results ─► DIR
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from simimap.atomic import config_key, staged_dir, write_marker
from simimap.bev import BevConfig, save_bev_png
from simimap.config import merge_nested
from simimap.frame_check import FrameAudit
from simimap.geo import GeoRaster
from simimap.methods import MapPrior
from simimap.pipeline import FrameCallback, Localizer, PipelineConfig, RunRecord, StartPose
from simimap.prior import build_prior
from simimap.results import MethodResult, RunContext, ground_truth, summary_table, write_results
from simimap.types import Estimate, Frame, Modality, SensorRig
from testbed.initial import start_pose
from testbed.progress import FrameProgress
from testbed.sources import FrameSource

DEFAULT_CACHE = Path(".cache/simimap")  # satellite similarity maps, reused across runs


def pipeline_config(night: bool, overrides: dict[str, Any] | None = None) -> PipelineConfig:
    """The localization config of a drive: IR cameras for the BEV at night (paper §III-B), then `overrides`
    (PipelineConfig keys, nested tables merged key by key: {"method": {"recovery": {"enabled": True}}})."""
    cfg = PipelineConfig(bev=BevConfig(modality=Modality.IR if night else Modality.RGB))
    if overrides:
        cfg = PipelineConfig.model_validate(merge_nested(cfg.model_dump(), overrides))
    return cfg


@dataclass(frozen=True)
class ExperimentResult:
    results: list[MethodResult]
    header: str  # what was run and where its results are

    def summary(self) -> str:
        """The console table: the header, then one row of the main metrics per method."""
        return summary_table(self.results, self.header)


@dataclass
class Experiment:
    """Localize one frame source with `methods` (names of simimap.methods.METHODS) and write `out_dir`.

    on_frame: per-frame callbacks (figures); progress: show the localization's progress on stderr; command: what
    asked for the run, for the folder's marker. The results land whole: they are written into a temporary sibling
    of `out_dir` that replaces it when every file is written (simimap.atomic.staged_dir), so a failed or
    interrupted run leaves an earlier `out_dir` as it was."""

    source: FrameSource
    methods: Sequence[str]
    out_dir: Path
    cache_dir: Path | None = DEFAULT_CACHE
    pipeline_overrides: dict[str, Any] | None = None
    on_frame: Sequence[FrameCallback] = field(default_factory=tuple)
    progress: bool = False
    command: str = "testbed.experiment.Experiment"

    def resolved_config(self) -> dict[str, Any]:
        """What is run (config.toml): the source, the localization config and the methods; known before running."""
        cfg = pipeline_config(self.source.night, self.pipeline_overrides)
        return {**self.source.describe(), "localization": cfg.model_dump(mode="json"), "methods": list(self.methods)}

    def config_key(self) -> str:
        """The resolved config's hash with the code version (the marker's `config_key`; sweep --resume)."""
        return config_key(self.resolved_config())

    def run(self) -> ExperimentResult:
        cfg = pipeline_config(self.source.night, self.pipeline_overrides)
        # opened first: a simulation worker builds its simulation on the other core while the prior is made
        stream = self.source.open(cfg.bev.modality)
        t0 = time.perf_counter()
        try:
            prior = self._prior_map()
        except BaseException:
            stream.close()
            raise
        prior_wall_s = time.perf_counter() - t0
        described = self.source.describe()  # a recording's path, else the scenario's name: what errors name
        audit = FrameAudit(stream.rig, str(described.get("log") or described.get("bag") or self.source.scene))
        first, frames = _peek(audit.check(stream.frames))
        start = start_pose(first, self.source.geo, self.source.initial_error)
        _check_start_on_map(prior.satellite, start)
        record = self._localize(stream.rig, prior, cfg, start, first.t_s - 1e-6, frames)
        ctx = dataclasses.replace(self._evaluation(record, prior, start, prior_wall_s), input_skipped=audit.skipped())
        with staged_dir(self.out_dir) as tmp:
            results = write_results(tmp, record, self.methods, ctx)
            write_marker(tmp, self.command, config_key(ctx.config))
        # the files now lie under out_dir
        results = [dataclasses.replace(r, out_dir=self.out_dir / r.out_dir.relative_to(tmp)) for r in results]
        return ExperimentResult(results, self.source.header(record, self.out_dir))

    def _prior_map(self) -> MapPrior:
        """The satellite map and planned route of the source, plus what the methods need of them."""
        satellite, route_xy_map_m = self.source.map_prior()
        _check_route_on_map(satellite, route_xy_map_m)
        return build_prior(satellite, route_xy_map_m, self.methods, self.cache_dir)

    def _localize(self, rig: SensorRig, prior: MapPrior, cfg: PipelineConfig, start: StartPose, t0_s: float,
                  frames: Iterator[Frame]) -> RunRecord:
        localizer = Localizer(rig, prior, self.methods, cfg, start, t0_s, self.source.initial_error.kidnaps)
        progress = FrameProgress(self.source.expected_frames()) if self.progress else None
        try:
            return localizer.run(frames, [*self.on_frame, *([progress] if progress else [])])
        finally:
            if progress is not None:
                progress.close()

    def _evaluation(self, record: RunRecord, prior: MapPrior, start: StartPose, prior_wall_s: float) -> RunContext:
        """What the results are scored against and written with."""
        truth = ground_truth(record, self.source.geo, self.source.scene)
        return RunContext(
            scene=self.source.scene, truth=truth, start=start, config=self.resolved_config(),
            route_xy_map_m=prior.route_xy_map_m, simulation=self.source.simulation_info(record, prior_wall_s),
            geo=self.source.geo,
            truth_on_map_xy_m=self.source.truth_on_map(truth.xy_yaw[:, :2]) if truth.reference == "truth" else None,
        )


def _check_route_on_map(satellite: GeoRaster, route_xy_map_m: np.ndarray) -> None:
    """The planned route (N,2) map metres must be finite and lie on the satellite map: off it the methods would
    match against nothing and still report a pose."""
    route = np.asarray(route_xy_map_m, dtype=np.float64)
    if route.ndim != 2 or route.shape[1] != 2 or len(route) < 2 or not np.isfinite(route).all():
        raise ValueError(f"the planned route must be at least 2 finite (x, y) points, got shape {route.shape}")
    c = satellite.canvas
    off = ((route[:, 0] < c.x_min_m) | (route[:, 0] > c.x_max_m) | (route[:, 1] < c.y_min_m)
           | (route[:, 1] > c.y_max_m))
    if off.any():
        raise ValueError(f"{int(off.sum())} of {len(route)} points of the planned route lie off the satellite map "
                         f"(x {c.x_min_m:.0f}..{c.x_max_m:.0f} m, y {c.y_min_m:.0f}..{c.y_max_m:.0f} m); give a map "
                         "that covers the whole route in the route's UTM zone")


def _check_start_on_map(satellite: GeoRaster, start: StartPose) -> None:
    """The first fix must lie on the satellite map: a localizer started off it has nothing to match."""
    c, fix = satellite.canvas, start.fix_map
    if not (c.x_min_m <= fix.x_m <= c.x_max_m and c.y_min_m <= fix.y_m <= c.y_max_m):
        raise ValueError(f"the first GNSS fix ({fix.x_m:.0f}, {fix.y_m:.0f}) m lies off the satellite map (x "
                         f"{c.x_min_m:.0f}..{c.x_max_m:.0f} m, y {c.y_min_m:.0f}..{c.y_max_m:.0f} m); give a map "
                         "around the drive, or check the recording's GNSS fixes")


def _peek(frames: Iterator[Frame]) -> tuple[Frame, Iterator[Frame]]:
    """The first frame, and the whole stream again (the first frame included)."""
    try:
        first = next(frames)
    except StopIteration:
        raise ValueError("the frame stream was empty: nothing to localize") from None
    return first, itertools.chain([first], frames)


def bev_saver(out: Path, every_n: int = 10) -> FrameCallback:
    """A per-frame callback writing the shared BEV image every n frames into `out` (PNG)."""
    out.mkdir(parents=True, exist_ok=True)

    def save(frame: Frame, loc: Localizer, estimates: dict[str, Estimate]) -> None:
        if frame.index % every_n == 0 and loc.last_bev is not None:
            save_bev_png(loc.last_bev, out / f"bev_{frame.index:06d}.png")

    return save
