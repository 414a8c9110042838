"""Frame sources of an Experiment: a simulated scenario (the simulator, imported lazily), a sensor log or a ROS 2
bag with a GeoTIFF map and a GeoJSON route.

A source says what the vehicle knows before driving (the satellite map and the planned route), where the
localizer starts (its initial error), which cameras the BEV uses, and then streams the frames.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError

from simimap.geo import GeoFrame, GeoRaster
from simimap.logio import LogError, read_log
from simimap.pipeline import RunRecord
from simimap.prior import prior_from_log
from simimap.results import SimulationInfo
from simimap.types import Frame, Modality, SensorRig
from testbed.initial import InitialError

log = logging.getLogger(__name__)

if TYPE_CHECKING:  # for annotations only: importing sim loads MuJoCo and gymnasium
    from sim.scenario import Scenario
    from sim.simulation import Simulation
    from sim.worker import SimulationWorker
    from sim.world.model import World


LOG_READ_AHEAD = 4  # frames a log's reader thread decodes ahead of the localizer (~2 MB each)


class FrameStream:
    """An opened source: the sensor rig's calibration and the frames, in time order (read once).

    rig: the rig, or a function giving it, called on first use (a simulation worker's rig is ready once its
    simulation is built, which it does while the caller builds the prior). close: stops what open() started,
    for a caller that gives up before reading the frames (their iterator's end stops it otherwise)."""

    def __init__(self, rig: SensorRig | Callable[[], SensorRig], frames: Iterator[Frame],
                 close: Callable[[], None] | None = None) -> None:
        self._rig = rig
        self.frames = frames
        self._close = close

    @property
    def rig(self) -> SensorRig:
        if callable(self._rig):
            self._rig = self._rig()
        return self._rig

    def close(self) -> None:
        if self._close is not None:
            self._close()


class FrameSource(Protocol):
    """Where an Experiment's frames come from. Call map_prior() and open() once each (an Experiment opens first:
    a simulation worker then builds its simulation while the prior is made), then geo."""

    scene: str  # the name in the results (metrics.json "scene")
    night: bool  # a night drive: the BEV is built from the IR cameras (paper §III-B)
    initial_error: InitialError

    def map_prior(self) -> tuple[GeoRaster, np.ndarray]:
        """(satellite orthophoto, planned route (N,2) in map metres): what the vehicle knows before driving."""

    @property
    def geo(self) -> GeoFrame:
        """The map frame's georeference (GNSS fixes -> map metres)."""

    def expected_frames(self) -> int | None:
        """About how many frames the stream will hold (for progress), or None if unknown."""

    def open(self, bev_cameras: Modality) -> FrameStream:
        """Start the stream (the simulation starts here). `bev_cameras`: the cameras the BEV reads; a source may
        leave the others out (not simulate or not decode them)."""

    def describe(self) -> dict[str, Any]:
        """What was run, for config.toml: {"scenario": ...} or {"log": path}."""

    def simulation_info(self, record: RunRecord, prior_wall_s: float) -> SimulationInfo | None:
        """The simulator's metrics of the finished run (None for a log)."""

    def truth_on_map(self, xy_map_m: np.ndarray) -> np.ndarray | None:
        """(N,2) where the prior map shows the true positions (N,2) (its georegistration error added), for scoring
        only; None where that is unknown (a recording, a user's map)."""

    def header(self, record: RunRecord, out_dir: Path) -> str:
        """The summary table's first line."""


class ScenarioOverrides(BaseModel):
    """Command-line and sweep overrides of a scenario (None / False: keep the scenario's value)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    drive_season: str | None = None
    night: bool = False
    seed: int | None = None
    max_duration_s: float | None = None
    realism: Literal["field", "ideal"] | None = None  # the [realism] profile
    init_position_error_m: float | None = None  # the [init] start error (a bad-start test: 20 m, 20 deg)
    init_yaw_error_deg: float | None = None
    # the scenario's [[faults]] replaced by these events (sim.faults; validated with the scenario); None: keep them
    faults: tuple[dict[str, Any], ...] | None = None

    def dotted(self) -> dict[str, Any]:
        """The overrides as dotted scenario keys (Scenario.with_overrides)."""
        out: dict[str, Any] = {}
        if self.drive_season:
            out["drive.season"] = self.drive_season
        if self.night:
            out["drive.time_of_day"] = "night"
        if self.seed is not None:
            out["seed"] = self.seed
        if self.max_duration_s is not None:
            out["drive.max_duration_s"] = self.max_duration_s
        if self.realism is not None:
            out["realism.profile"] = self.realism
        if self.init_position_error_m is not None:
            out["init.position_error_m"] = self.init_position_error_m
        if self.init_yaw_error_deg is not None:
            out["init.yaw_error_deg"] = self.init_yaw_error_deg
        if self.faults is not None:
            out["faults"] = [dict(f) for f in self.faults]
        return out


def _kidnaps(scenario: Scenario) -> tuple[tuple[float, float, float, float], ...]:
    from sim.faults.config import kidnap_offsets

    return tuple(kidnap_offsets(scenario.faults, scenario.seed))


def load_scenario(scene: str | None, overrides: ScenarioOverrides | None = None) -> Scenario:
    """A scenario TOML path or packaged name (None: the default scenario), with `overrides` applied."""
    from sim.scenario import load_scenario as load

    scenario = load(scene)
    dotted = overrides.dotted() if overrides is not None else {}
    return scenario.with_overrides(**dotted) if dotted else scenario


class SimulatedSource:
    """A scenario driven in the simulator: the world is generated on first use, the simulation starts at
    open() and runs until the route's end (or the scenario's max duration, or a failure).

    cameras="bev": only the cameras the BEV is built from are simulated (the RGB ones by day, the IR ones at night;
    open() is told which): the others' images would be rendered and never read, and each camera's images are the
    same with or without the others; "all": all six.
    worker: simulate in a spawned process (sim.worker) that runs ahead of the localization, instead of in this
    one; the same frames either way. render_process: the cameras in a process of their own
    (sim.simulation.SimulationConfig)."""

    def __init__(self, scenario: Scenario, worker: bool = False, render_process: bool = False,
                 cameras: Literal["bev", "all"] = "bev") -> None:
        self.scenario = scenario
        self.worker = worker
        self.render_process = render_process
        self.cameras = cameras
        self.scene = scenario.name
        self.night = scenario.drive.time_of_day.value == "night"
        self.initial_error = InitialError(position_error_m=scenario.init.position_error_m,
                                          yaw_error_deg=scenario.init.yaw_error_deg, seed=scenario.seed,
                                          kidnaps=_kidnaps(scenario))
        self._world: World | None = None
        self._simulation: Simulation | None = None
        self._worker: SimulationWorker | None = None
        self._sim_wall_s = 0.0

    @property
    def world(self) -> World:
        if self._world is None:
            from sim.world.generate import generate_world

            self._world = generate_world(self.scenario)
        return self._world

    @property
    def geo(self) -> GeoFrame:
        return self.world.geo

    def map_prior(self) -> tuple[GeoRaster, np.ndarray]:
        from sim.world.orthophoto import satellite_map

        # the planned route (digitised from the map in the field profile), never the trail the vehicle drives
        return satellite_map(self.world), self.world.prior_route_xy_map_m

    def expected_frames(self) -> int:
        """The route's drive time at the scenario's speed (capped by its max duration), in LiDAR frames."""
        drive = self.scenario.drive
        length_m = float(np.sum(np.linalg.norm(np.diff(self.world.route_xy_map_m, axis=0), axis=1)))
        t_s = length_m / drive.speed_m_s
        t_s = min(t_s, drive.max_duration_s) if drive.max_duration_s else t_s
        return int(t_s * self.scenario.sensors.lidar.rate_hz)

    def open(self, bev_cameras: Modality) -> FrameStream:
        from sim.simulation import SimulationConfig
        from sim.ugv import constants as C

        names = (C.IR_CAMERAS if bev_cameras is Modality.IR else C.RGB_CAMERAS) if self.cameras == "bev" else None
        cfg = SimulationConfig(render_process=self.render_process, cameras=names)
        if self.worker:
            from sim.worker import SimulationWorker

            worker = self._worker = SimulationWorker(self.scenario, self.world, self.scenario.seed, cfg)
            return FrameStream(lambda: worker.rig, worker.frames(), worker.close)
        from sim.simulation import Simulation

        self._simulation = Simulation(self.scenario, world=self.world, seed=self.scenario.seed, cfg=cfg)
        return FrameStream(self._simulation.rig, self._frames(self._simulation))

    def _frames(self, simulation: Simulation) -> Iterator[Frame]:
        while not simulation.done:
            t0 = time.perf_counter()
            frame = simulation.step_frame()
            self._sim_wall_s += time.perf_counter() - t0
            yield frame

    def describe(self) -> dict[str, Any]:
        """The scenario, its [realism] with every effect's value in force (the profile's where a key was left out),
        how the world changed since the map was captured and how far the prior (map and route) lies from the truth."""
        from sim.realism.route import prior_errors

        scenario = self.scenario.model_dump(mode="json")
        scenario["realism"] = self.scenario.realism.resolved().model_dump(mode="json")
        out = {"scenario": scenario, "world_changes": [c.describe() for c in self.world.changes],
               "prior_errors": prior_errors(self.world)}
        if self.scenario.faults:  # what is injected and when (sim.faults); the localizer never reads it
            from sim.faults.inject import world_fault_report

            out["faults_injected"] = world_fault_report(self.scenario, self.world)
        return out

    def truth_on_map(self, xy_map_m: np.ndarray) -> np.ndarray | None:
        from sim.realism.route import shown_on_map

        return shown_on_map(self.world, xy_map_m)

    def simulation_info(self, record: RunRecord, prior_wall_s: float) -> SimulationInfo:
        end = self._worker.end if self._worker is not None else None
        sim_wall_s = end.sim_wall_s if end is not None else self._sim_wall_s
        failure = end.failure if end is not None else self._simulation.failure if self._simulation else None
        drive = self.scenario.drive
        return SimulationInfo(
            sim_wall_s=sim_wall_s, prior_wall_s=prior_wall_s,
            sim_realtime_factor=record.sim_time_s / sim_wall_s if sim_wall_s > 0 else float("inf"),
            drive_season=drive.season.value, time_of_day=drive.time_of_day.value,
            capture_season=self.scenario.satellite.capture_season.value,
            sim_failure=failure,
        )

    def header(self, record: RunRecord, out_dir: Path) -> str:
        drive = self.scenario.drive
        return (f"{self.scene}: {drive.season.value} {drive.time_of_day.value} drive, "
                f"{record.frames} frames, {record.sim_time_s:.0f} s simulated; results in {out_dir}")


class _Logged(BaseModel):
    # extra="ignore": these read the few keys a replay needs out of the simulator's full scenario
    model_config = ConfigDict(extra="ignore", frozen=True)


class _LoggedInit(_Logged):
    position_error_m: float
    yaw_error_deg: float


class _LoggedDrive(_Logged):
    time_of_day: str


class LoggedScenario(_Logged):
    """What a replay reads of the scenario that a simulated log carries in its metadata (sim/log.py)."""

    name: str
    drive: _LoggedDrive
    init: _LoggedInit


def logged_scenario(meta: dict[str, Any], where: Path,
                    error: type[ValueError]) -> tuple[LoggedScenario | None, InitialError]:
    """The scenario a simulated recording carries in its metadata (sim/log.py, sim/bag.py) and its initial
    error, with the kidnaps its `faults_injected` report resolved (sim.faults.inject.fault_report); a real
    recording (no scenario) starts at its first GNSS fix. Incomplete metadata raises `error`."""
    if "scenario" not in meta:
        return None, InitialError.none()
    try:
        logged = LoggedScenario.model_validate(meta["scenario"])
        seed = int(meta["seed"])
        kidnaps = tuple(sorted((float(f["start_s"]), float(f["offset_xy_m"][0]), float(f["offset_xy_m"][1]),
                                float(np.deg2rad(f["yaw_deg"])))
                               for f in meta.get("faults_injected", ()) if f.get("kind") == "kidnap"))
    except (ValidationError, KeyError, TypeError, ValueError) as err:
        first = str(err).splitlines()[:3]
        raise error(f"{where}: the recording's scenario metadata is incomplete: {' '.join(first)}") from None
    return logged, InitialError(position_error_m=logged.init.position_error_m,
                                yaw_error_deg=logged.init.yaw_error_deg, seed=seed, kidnaps=kidnaps)


class _Recording:
    """What a recorded source (a log, a bag) knows from its metadata: the scenario it was simulated from, if
    any (scene name, night, initial error), and the georeference of its map prior (read on first use)."""

    _satellite: GeoRaster | None = None
    map_ce90_m: float | None = None  # the map's horizontal accuracy as the user states it (--map-ce90-m)

    def _declared(self, satellite: GeoRaster) -> GeoRaster:
        """The satellite map with the user's stated accuracy, where one was given (it replaces the map's own)."""
        if self.map_ce90_m is not None:
            satellite = dataclasses.replace(satellite, ce90_m=self.map_ce90_m)
        self._satellite = satellite
        return satellite

    def _from_metadata(self, metadata: dict[str, Any], path: Path, error: type[Exception]) -> None:
        self.logged, self.initial_error = logged_scenario(metadata, path, error)
        self.scene = self.logged.name if self.logged is not None else path.name
        self.night = self.logged is not None and self.logged.drive.time_of_day == "night"

    def map_prior(self) -> tuple[GeoRaster, np.ndarray]:
        raise NotImplementedError

    @property
    def geo(self) -> GeoFrame:
        if self._satellite is None:
            self.map_prior()
        return self._satellite.geo

    def truth_on_map(self, xy_map_m: np.ndarray) -> None:
        return None  # a recording's map error is not known


class LogSource(_Recording):
    """A sensor log on disk (simimap/logio.py): a simulated one carries its scenario and seed in its
    metadata and replays with the live run's initial error; a real one starts at its first GNSS fix."""

    def __init__(self, path: Path, map_ce90_m: float | None = None, cameras: Literal["bev", "all"] = "bev",
                 read_ahead: int | None = None) -> None:
        """cameras="bev": only the images of the cameras the BEV uses are decoded; read_ahead: frames a reader
        thread decodes ahead of the localizer (None: LOG_READ_AHEAD; 0: read in the caller's thread)."""
        self.path = Path(path)
        self.cameras = cameras
        self.read_ahead = LOG_READ_AHEAD if read_ahead is None else int(read_ahead)
        self.map_ce90_m = map_ce90_m
        self.log = read_log(self.path)
        self._from_metadata(self.log.metadata, self.path, LogError)

    def map_prior(self) -> tuple[GeoRaster, np.ndarray]:
        satellite, route = prior_from_log(self.log)
        return self._declared(satellite), route

    def expected_frames(self) -> int:
        return len(self.log)

    def open(self, bev_cameras: Modality) -> FrameStream:
        log_ = self.log.with_cameras(bev_cameras) if self.cameras == "bev" else self.log
        return FrameStream(log_.rig, log_.frames(read_ahead=self.read_ahead))

    def describe(self) -> dict[str, Any]:
        return {"log": str(self.path)}

    def simulation_info(self, record: RunRecord, prior_wall_s: float) -> None:
        return None

    def header(self, record: RunRecord, out_dir: Path) -> str:
        return f"replay of {self.path}: {record.frames} frames; results in {out_dir}"


class BagSource(_Recording):
    """A ROS 2 bag (simimap/rosbag/) with the map prior a GIS user has: a GeoTIFF orthophoto and a GeoJSON route.

    The bag is opened and checked at construction (a missing topic is reported before the map is read). The
    stream starts at the first frame with a GNSS/INS fix (the paper's initialization); a bag without truth is
    scored against its fixes, so its stream ends at the frame holding the last fix. The bag's truth poses are
    moved from its own map frame (custom data `simimap.geo`; none: UTM) into the GeoTIFF's."""

    def __init__(self, bag_path: Path, map_path: Path, route_path: Path, topics: Path | None = None,
                 calib: Path | None = None, map_ce90_m: float | None = None) -> None:
        from simimap.rosbag import BagError, load_calibration, load_topic_config, open_bag

        self.map_ce90_m = map_ce90_m

        self.paths = {"bag": Path(bag_path), "map": Path(map_path), "route": Path(route_path),
                      "topics": topics and Path(topics), "calib": calib and Path(calib)}
        self.topics = load_topic_config(topics)
        self.bag = open_bag(bag_path, self.topics, load_calibration(calib) if calib else None)
        self._from_metadata(self.bag.metadata, self.paths["bag"], BagError)

    def map_prior(self) -> tuple[GeoRaster, np.ndarray]:
        from simimap.gis import read_geotiff, read_route_geojson

        satellite = self._declared(read_geotiff(self.paths["map"]))
        return satellite, read_route_geojson(self.paths["route"], satellite.geo)

    def expected_frames(self) -> int:
        return len(self.bag)

    def open(self, bev_cameras: Modality) -> FrameStream:
        return FrameStream(self.bag.rig, self._frames())

    def _frames(self) -> Iterator[Frame]:
        last_fix_s = None if self.bag.has_truth else self.bag.fixes[-1].t_s
        shift = self._truth_shift_m()
        started = False
        for frame in self.bag.frames():
            if not started and frame.gnss is None:
                continue
            if not started and frame.index > 0:
                log.info("%s: starting at frame %d, the first with a GNSS fix", self.paths["bag"], frame.index)
            started = True
            if shift.any() and frame.truth is not None:
                T = frame.truth.T_map_base.copy()
                T[:2, 3] += shift
                frame = dataclasses.replace(frame, truth=dataclasses.replace(frame.truth, T_map_base=T))
            yield frame
            if last_fix_s is not None and frame.t_s >= last_fix_s - 1e-9:
                return  # every later frame would lie after the last fix: nothing to score it against
        if not started:
            raise ValueError(f"{self.paths['bag']}: no frame has a GNSS fix (with heading) to start from")

    def _truth_shift_m(self) -> np.ndarray:
        """(2,) metres from the bag's truth map frame to the GeoTIFF's (same UTM zone required)."""
        bag_geo, geo = self.bag.geo, self.geo
        origin = np.zeros(2) if bag_geo is None else np.array([bag_geo.origin_easting_m, bag_geo.origin_northing_m])
        epsg = geo.epsg if bag_geo is None else bag_geo.epsg
        if epsg != geo.epsg:
            raise ValueError(f"{self.paths['bag']}: the bag's truth is in EPSG:{epsg} but the map is in "
                             f"EPSG:{geo.epsg}; reproject the map to the bag's zone")
        return origin - np.array([geo.origin_easting_m, geo.origin_northing_m])

    def describe(self) -> dict[str, Any]:
        return {**{k: str(v) for k, v in self.paths.items() if v is not None},
                "topics_config": self.topics.model_dump(mode="json")}

    def simulation_info(self, record: RunRecord, prior_wall_s: float) -> None:
        return None

    def header(self, record: RunRecord, out_dir: Path) -> str:
        reference = "truth" if len(record.truth) == record.frames else "GNSS"
        return (f"localize {self.paths['bag']}: {record.frames} frames, scored against its {reference}; "
                f"results in {out_dir}")
