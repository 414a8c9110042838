"""Run the localization stack over a frame stream: the shared stages once, then every method on the same data.

    Frame ─► odometry ─► bev ─► method.step (similarity ─► particle filter ─► path matching) ─► Estimate

Odometry and BEV are computed once per frame and shared by every method, so `--method all` compares methods on
identical inputs. Frames are handed to the methods with their `truth` removed: a method cannot peek at ground
truth even by mistake. Truth (when the stream has it) is collected here only for scoring.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import defaultdict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from simimap.bev import BevBuilder, BevConfig
from simimap.config import Config
from simimap.methods import MapPrior, MethodConfig, make_method
from simimap.odometry import LidarInertialOdometry, OdometryConfig
from simimap.types import BevImage, Estimate, Frame, GnssFix, Pose2, SensorRig, TruthState

log = logging.getLogger(__name__)

METHOD_NAMES = ("simimappose", "colormappose", "odometry")


class PipelineConfig(Config):
    """The localization stack's whole configuration (written next to every result as config.toml)."""

    odometry: OdometryConfig = OdometryConfig()
    bev: BevConfig = BevConfig()
    method: MethodConfig = MethodConfig()


@dataclass
class RunRecord:
    """What one run produced, per method, plus the shared streams used for scoring and plots."""

    t_s: list[float] = field(default_factory=list)
    truth: list[TruthState] = field(default_factory=list)
    gnss: list[GnssFix | None] = field(default_factory=list)
    odometry_T: list[np.ndarray] = field(default_factory=list)  # (4,4) odom-frame poses
    estimates: dict[str, list[Estimate]] = field(default_factory=lambda: defaultdict(list))
    stage_s: dict[str, dict[str, float]] = field(default_factory=lambda: defaultdict(lambda: defaultdict(float)))
    frames: int = 0
    sim_time_s: float = 0.0


@contextmanager
def _timed(sink: dict[str, float], stage: str) -> Iterator[None]:
    """Add the wall seconds of the block to sink[stage]."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        sink[stage] += time.perf_counter() - t0


class Localizer:
    """Shared odometry + BEV, then each named method, frame by frame."""

    def __init__(
        self,
        rig: SensorRig,
        prior: MapPrior,
        methods: Sequence[str],
        cfg: PipelineConfig,
        init_pose_map: Pose2,
        t0_s: float,
    ) -> None:
        unknown = [m for m in methods if m not in METHOD_NAMES]
        if unknown:
            raise ValueError(f"unknown method(s) {unknown}; choose from {list(METHOD_NAMES)} or 'all'")
        self.cfg = cfg
        self.odometry = LidarInertialOdometry(rig, cfg.odometry)
        needs_bev = any(m != "odometry" for m in methods)
        self.bev = BevBuilder(rig, cfg.bev) if needs_bev else None
        self.methods = {m: make_method(m, prior, cfg.method) for m in methods}
        for m in self.methods.values():
            m.reset(init_pose_map, t0_s)
        self.record = RunRecord()
        self.last_bev: BevImage | None = None  # the latest BEV image (for --save-bev and figures)
        self._shared = self.record.stage_s["shared"]

    def step(self, frame: Frame) -> dict[str, Estimate]:
        rec = self.record
        blind = dataclasses.replace(frame, truth=None)
        with _timed(self._shared, "odometry"):
            odom = self.odometry.update(blind)
        bev = None
        if self.bev is not None:
            with _timed(self._shared, "bev"):
                bev = self.bev.update(blind, odom)
            self.last_bev = bev
        out: dict[str, Estimate] = {}
        for name, method in self.methods.items():
            with _timed(rec.stage_s[name], "method"):
                est = method.step(blind, odom, bev)
            for stage, seconds in method.pop_stage_seconds().items():
                rec.stage_s[name][stage] += seconds
            rec.estimates[name].append(est)
            out[name] = est
        rec.t_s.append(frame.t_s)
        rec.odometry_T.append(odom.T_odom_base)
        rec.gnss.append(frame.gnss)
        if frame.truth is not None:
            rec.truth.append(frame.truth)
        rec.frames += 1
        rec.sim_time_s = frame.t_s
        return out
