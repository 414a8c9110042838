"""Frames from one process to another through shared memory, not through a pipe.

A frame is ~5 MB of arrays (three RGB images and a scan). Pickled whole through a `multiprocessing.Queue` it crosses
a 64 KB pipe in ~80 pieces: measured on default (3 RGB cameras, 5.2 MB a frame, 2 cores, 50 frames put and got;
`benchmarks/bench_sim.py` has the same rows), 8.8 ms of CPU a frame on the sending side and 13.2 on the receiving
one. Here pickle protocol 5 splits a frame into a small header (its structure, ~1 KB) and its
arrays' raw buffers (PEP 574); the writer copies the buffers into one of `n_slots` shared-memory slots (64-byte
aligned) and sends the header, the slot and the buffers' spans through the queue; the reader copies each buffer into
memory of its own (one allocation each, as a pipe's pickle gives, so that an array a consumer keeps holds no more
than itself), frees the slot and unpickles the header over the copies: 1.3 and 3.0 ms. The objects that arrive
equal the ones sent, bit for bit.

Slots are taken and freed in order, so a counting semaphore (`free`, made by the reader's process with n_slots) is
the whole protocol: the writer takes one before it writes, the reader gives it back once it has copied. The writer
makes the slots at its first object (`headroom` times that object's size) and names them in every message; the
reader attaches on first sight and unlinks them at `close()` (a slot left by a writer killed before its first
message is unlinked by multiprocessing's resource tracker at exit). An object larger than a slot travels in-band,
pickled whole through the queue.
"""

from __future__ import annotations

import dataclasses
import pickle
from multiprocessing import shared_memory
from typing import Any

import numpy as np

ALIGN_BYTES = 64


@dataclasses.dataclass(frozen=True)
class Packed:
    """One object in a slot: the pickle header, its out-of-band buffers' (offset, length) in the slot."""

    slot: int
    slot_names: tuple[str, ...]
    head: bytes
    spans: tuple[tuple[int, int], ...]


@dataclasses.dataclass(frozen=True)
class InBand:
    """An object too large for a slot: sent whole."""

    obj: Any


def _aligned(n: int) -> int:
    return -(-n // ALIGN_BYTES) * ALIGN_BYTES


class SlotWriter:
    """The sending side: `pack(obj)` gives the message to put on the queue (it may wait for a free slot)."""

    def __init__(self, free: Any, n_slots: int, headroom: float = 2.0, min_slot_bytes: int = 1 << 20) -> None:
        if n_slots < 1:
            raise ValueError(f"n_slots must be >= 1, got {n_slots}")
        self._free, self._n = free, int(n_slots)
        self._headroom, self._min_bytes = float(headroom), int(min_slot_bytes)
        self._slots: list[shared_memory.SharedMemory] = []
        self._next = 0

    def pack(self, obj: Any) -> Packed | InBand:
        buffers: list[pickle.PickleBuffer] = []
        head = pickle.dumps(obj, protocol=5, buffer_callback=buffers.append)
        raws = [b.raw() for b in buffers]
        need = sum(_aligned(r.nbytes) for r in raws)
        if not self._slots:
            size = max(self._min_bytes, _aligned(int(need * self._headroom)))
            self._slots = [shared_memory.SharedMemory(create=True, size=size) for _ in range(self._n)]
        if need > self._slots[0].size:
            return InBand(obj)
        k = self._next
        self._next = (k + 1) % self._n
        self._free.acquire()  # the reader has copied out what this slot held before
        mem = np.frombuffer(self._slots[k].buf, dtype=np.uint8)
        spans, offset = [], 0
        for r in raws:
            mem[offset:offset + r.nbytes] = np.frombuffer(r, dtype=np.uint8)
            spans.append((offset, r.nbytes))
            offset += _aligned(r.nbytes)
        del mem
        return Packed(k, tuple(s.name for s in self._slots), head, tuple(spans))

    def close(self) -> None:
        """Drop this process's mappings (the reader unlinks the slots)."""
        for s in self._slots:
            s.close()
        self._slots = []


class SlotReader:
    """The receiving side: `unpack(message)` gives the object sent (its arrays in memory of this process)."""

    def __init__(self, free: Any) -> None:
        self._free = free
        self._slots: dict[str, shared_memory.SharedMemory] = {}

    def unpack(self, message: Packed | InBand) -> Any:
        if isinstance(message, InBand):
            return message.obj
        for name in message.slot_names:
            if name not in self._slots:
                self._slots[name] = shared_memory.SharedMemory(name=name)
        slot = np.frombuffer(self._slots[message.slot_names[message.slot]].buf, dtype=np.uint8)
        # one copy a buffer, as a pipe's pickle gives: an array kept from a frame keeps only its own memory
        own = [slot[o:o + n].copy() for o, n in message.spans]
        del slot
        self._free.release()
        return pickle.loads(message.head, buffers=own)

    def close(self) -> None:
        """Unmap and unlink every slot seen."""
        for s in self._slots.values():
            s.close()
            try:
                s.unlink()
            except FileNotFoundError:
                pass
        self._slots = {}
