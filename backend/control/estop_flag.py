"""The shared software e-stop flag between the control loop and those who stop it
(layer: backend control).

Lock-free on purpose. A ``multiprocessing.Event`` is a lock and a condition: a process killed
with SIGKILL while holding the lock (the control loop reads it 500 times a second, and the
supervision expects ``kill -9``) leaves it held for good, and every later ``set()`` — the
service's e-stop, the e-stop gate's — would block forever. Here each writer has a counter of its
own in shared memory (a ``RawArray`` of unsigned 64-bit integers) that only it increments; the
loop remembers the last values it saw and stops when any changed. An aligned 64-bit store is
atomic on the platforms this runs on (x86-64, AArch64); a writer's increment that races with
another of its own threads may be lost, but the value still changes, which is all the loop
needs. A new control process starts from the values it finds (an e-stop sent while none ran
stopped nothing: the arm was already safe).
"""

from __future__ import annotations

import ctypes
import enum
import multiprocessing
from typing import Any

__all__ = ["EStopFlag", "EStopWriter", "Stopper"]


class Stopper(enum.IntEnum):
    """Who sets the flag (one counter each)."""

    SERVICE = 0
    """The service (``ControlClient.send(EStop)``, beside the queued command)."""
    GATE = 1
    """The e-stop gate (:mod:`backend.gate`): no command follows."""


class EStopWriter:
    """One writer's side of the flag (picklable to a spawned process at its start)."""

    def __init__(self, counts: Any, slot: Stopper) -> None:
        self._counts = counts
        self._slot = int(slot)

    def set(self) -> None:
        self._counts[self._slot] += 1


class EStopFlag:
    """The flag (see the module docstring). Pass it to the spawned processes at their start;
    :meth:`writer` gives a writer its side, :meth:`take` is the loop's read."""

    def __init__(self, ctx: Any = None) -> None:
        ctx = ctx or multiprocessing.get_context("spawn")
        self._counts = ctx.RawArray(ctypes.c_uint64, len(Stopper))
        self._seen: tuple[int, ...] | None = None

    def writer(self, who: Stopper) -> EStopWriter:
        return EStopWriter(self._counts, who)

    def set(self, who: Stopper = Stopper.SERVICE) -> None:
        self._counts[int(who)] += 1

    def _now(self) -> tuple[int, ...]:
        return tuple(int(self._counts[i]) for i in range(len(Stopper)))

    def start_reading(self) -> None:
        """The loop starts: what was set before it ran is not an e-stop for it."""
        self._seen = self._now()

    def take(self) -> tuple[Stopper, ...]:
        """Who set the flag since the last call (empty: nobody). The reader's own state: one
        reader (the control loop) per flag object."""
        now = self._now()
        seen = self._seen if self._seen is not None else now
        self._seen = now
        return tuple(who for who in Stopper if now[who] != seen[who])
