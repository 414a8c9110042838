"""The simulation in its own process: a real robot's sensors cost its localizer nothing, and here neither do the
simulated ones, on a machine with a core to spare.

`SimulationWorker(scenario, world)` spawns a process that builds the same `Simulation` (same scenario, world,
seed and configuration: the same frames, bit for bit, as in this process) and steps it to its end, putting each
frame into a bounded queue while this process localizes the frames before it. `frames()` yields them in order;
the worker runs at most `lookahead` frames ahead (a frame is ~5 MB: camera images and the scan), their arrays in
shared memory (sim.frame_slots: pickled through the pipe, a frame cost ~22 ms of CPU across the two processes). An
exception in the worker is raised here, as its own type where it pickles (SimulationError: the vehicle stuck), with
the worker's traceback in the log. `close()` (or the end of the stream) stops the worker.

Spawned, not forked: EGL contexts and torch's thread pools do not survive a fork (DESIGN.md).
"""

from __future__ import annotations

import atexit
import dataclasses
import logging
import multiprocessing as mp
import queue
import time
import traceback
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from sim.frame_slots import SlotReader, SlotWriter
from simimap.types import Frame, SensorRig

if TYPE_CHECKING:
    from sim.scenario import Scenario
    from sim.simulation import SimulationConfig
    from sim.world.model import World

log = logging.getLogger(__name__)

_POLL_S = 1.0  # how often a wait for the next frame checks that the worker is still alive


@dataclasses.dataclass(frozen=True)
class WorkerEnd:
    """What the worker reports after its last frame."""

    failure: str | None  # Simulation.failure: why the drive ended early, or None
    sim_wall_s: float  # wall seconds the worker spent stepping the simulation


def _simulation_worker(out: Any, free_slots: Any, n_slots: int, scenario: Scenario, world: World, seed: int,
                       cfg: SimulationConfig | None) -> None:
    """Worker process: build the simulation, send its rig, then every frame (through the shared-memory slots),
    then a WorkerEnd (or the error)."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    slots = SlotWriter(free_slots, n_slots)
    try:
        from sim.simulation import Simulation

        simulation = Simulation(scenario, world=world, seed=seed, cfg=cfg)
        try:
            out.put(("rig", simulation.rig))
            wall_s = 0.0
            while not simulation.done:
                t0 = time.perf_counter()
                frame = simulation.step_frame()
                wall_s += time.perf_counter() - t0
                out.put(("frame", slots.pack(frame)))
            out.put(("end", WorkerEnd(simulation.failure, wall_s)))
        finally:
            simulation.close()
    except BaseException as err:  # noqa: BLE001 - every failure must reach the parent, which raises it
        detail = traceback.format_exc()
        try:
            out.put(("error", (err, detail)))
        except Exception:  # noqa: BLE001 - the exception itself does not pickle: send its text
            out.put(("error", (RuntimeError(f"{type(err).__name__}: {err}"), detail)))
    finally:
        out.close()
        out.join_thread()  # every message is flushed to the pipe before the process exits
        slots.close()


class SimulationWorker:
    """A `Simulation` stepped to its end in a spawned process; see the module docstring."""

    def __init__(self, scenario: Scenario, world: World, seed: int, cfg: SimulationConfig | None = None,
                 lookahead: int = 4) -> None:
        ctx = mp.get_context("spawn")
        self._queue = ctx.Queue(maxsize=lookahead)
        n_slots = lookahead + 1  # the frames on the queue and the one being written
        free_slots = ctx.Semaphore(n_slots)
        self._slots = SlotReader(free_slots)
        # not a daemon, so that it may start the camera worker of SimulationConfig.render_process; stopped at exit
        self._proc = ctx.Process(target=_simulation_worker,
                                 args=(self._queue, free_slots, n_slots, scenario, world, seed, cfg),
                                 name="simulation")
        self._proc.start()
        atexit.register(self.close)
        self.end: WorkerEnd | None = None  # set once the last frame is read
        self._rig: SensorRig | None = None

    @property
    def rig(self) -> SensorRig:
        """The simulation's sensor rig: waits for the worker to have built it (the caller may work meanwhile)."""
        if self._rig is None:
            self._rig = self._expect("rig")
        return self._rig

    def _get(self) -> tuple[str, Any]:
        while True:
            try:
                kind, payload = self._queue.get(timeout=_POLL_S)
            except queue.Empty:
                if not self._proc.is_alive():
                    raise RuntimeError(f"the simulation worker died (exit code {self._proc.exitcode}) "
                                       "without reporting an error; see its output above") from None
                continue
            if kind == "error":
                err, detail = payload
                self.close()
                log.error("the simulation worker failed:\n%s", detail)
                raise err
            return kind, payload

    def _expect(self, kind: str) -> Any:
        got, payload = self._get()
        if got != kind:
            self.close()
            raise RuntimeError(f"the simulation worker sent {got!r} where {kind!r} was due")
        return payload

    def frames(self) -> Iterator[Frame]:
        """The frames in order, until the simulation is done; then `end` holds the worker's report."""
        try:
            self.rig  # noqa: B018 - the rig comes first on the queue
            while True:
                kind, payload = self._get()
                if kind == "end":
                    self.end = payload
                    return
                yield self._slots.unpack(payload)
        finally:
            self.close()

    def close(self) -> None:
        """Stop the worker (at once if it is still simulating)."""
        atexit.unregister(self.close)
        if self.end is not None:  # it is finishing on its own: let it free its camera worker's memory
            self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join(timeout=10)
        self._queue.close()
        self._queue.cancel_join_thread()
        self._slots.close()
