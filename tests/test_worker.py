"""sim.worker: the simulation in a spawned process gives the in-process frames, bit for bit; stopping it early
leaves no process behind; its errors are raised here, as their own type. sim.frame_slots: objects cross in shared
memory unchanged, in-band when too large, and the slots are gone after close."""

from __future__ import annotations

import dataclasses
import threading
from multiprocessing import shared_memory

import numpy as np
import pytest
from synthetic_world import ensure_appearance, make_world

from sim.frame_slots import InBand, Packed, SlotReader, SlotWriter
from sim.scenario import load_scenario
from sim.simulation import Simulation
from sim.worker import SimulationWorker
from simimap.logio import frames_equal

ensure_appearance()


def _scenario():
    return load_scenario("smoke").with_overrides(**{
        "sensors.cameras_enabled": False, "sensors.lidar.beams": 16, "sensors.lidar.azimuth_steps": 128,
        "drive.max_duration_s": 1.0})


@pytest.fixture(scope="module")
def world():
    return make_world(length_m=60.0, relief_m=2.0, scenario=_scenario())


def test_worker_frames_equal_the_in_process_frames(world):
    sc = _scenario()
    sim = Simulation(sc, world=world, seed=5)
    local = []
    while not sim.done:
        local.append(sim.step_frame())
    worker = SimulationWorker(sc, world, seed=5)
    remote = list(worker.frames())
    assert len(remote) == len(local) >= 9
    assert all(frames_equal(a, b) for a, b in zip(local, remote, strict=True))
    assert worker.end is not None and worker.end.failure is None and worker.end.sim_wall_s > 0
    np.testing.assert_array_equal(worker.rig.lidar.T_base_lidar, sim.rig.lidar.T_base_lidar)


def test_stopping_early_stops_the_worker(world):
    worker = SimulationWorker(_scenario(), world, seed=5, lookahead=1)
    frames = worker.frames()
    next(frames)
    frames.close()  # the consumer stops after one frame: the worker, blocked on its full queue, is stopped
    assert not worker._proc.is_alive()
    assert worker.end is None


def test_an_error_in_the_worker_is_raised_here(world):
    broken = dataclasses.replace(world, route_xy_map_m=np.zeros((1, 2)))  # no route to follow
    worker = SimulationWorker(_scenario(), broken, seed=5)  # returns at once: the worker builds meanwhile
    with pytest.raises(ValueError, match="route must be an"):
        worker.rig  # noqa: B018
    assert not worker._proc.is_alive()


def test_frame_slots_carry_objects_unchanged_and_too_large_ones_in_band():
    rng = np.random.default_rng(3)
    free = threading.Semaphore(2)
    writer, reader = SlotWriter(free, n_slots=2, headroom=1.5, min_slot_bytes=0), SlotReader(free)
    sent = [{"points": rng.standard_normal((1000 + 10 * k, 3)), "ring": np.arange(7, dtype=np.uint16),
             "image": rng.integers(0, 255, (40, 60, 3), dtype=np.uint8), "strided": np.arange(20.0)[::3], "k": k}
            for k in range(5)]
    sent.append({"points": rng.standard_normal((5000, 3))})  # larger than a slot (1.5 x the first object)
    names = None
    for obj in sent:
        message = writer.pack(obj)
        assert isinstance(message, InBand if obj is sent[-1] else Packed)
        names = names or message.slot_names
        got = reader.unpack(message)
        assert got.keys() == obj.keys()
        for key, value in obj.items():
            if isinstance(value, np.ndarray):
                assert got[key].dtype == value.dtype and np.array_equal(got[key], value)
                assert got[key].flags.writeable and got[key].flags.aligned
                root = got[key]
                while isinstance(root.base, np.ndarray):
                    root = root.base
                # a kept array holds only its own memory (not a view of one block holding the whole object)
                assert key == "strided" or (root.base is None and root.nbytes == value.nbytes)
            else:
                assert got[key] == value
    writer.close()
    reader.close()
    with pytest.raises(FileNotFoundError):
        shared_memory.SharedMemory(name=names[0])
