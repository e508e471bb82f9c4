"""The parent's heartbeat in shared memory: how the real-time process tells a
*hung* parent from a live one.

A parent that dies is noticed by the kernel (``PR_SET_PDEATHSIG``) and by
``getppid()``; a parent that is alive but no longer reads the block ring nor
answers (stopped with SIGSTOP, stuck in a deadlock, starved of the GIL) is
not. So the parent beats: it stores a counter and its ``CLOCK_MONOTONIC``
time (one clock for every process of the machine) in a 16-byte segment, and
the child compares that time with its own clock. While a run plays, the
beat comes from the relay thread that drains the block ring (a parent whose
reader stops is hung); between runs, from a small beater thread.

The segment is two float64 words; each side writes only its own: the parent
the beat, the child nothing (it reads). A torn read is harmless: each word
is one aligned 8-byte store.
"""

from __future__ import annotations

import contextlib
import threading
import time
from multiprocessing import shared_memory

import numpy as np

from rigctl.runtime.shm_ring import attach_segment

__all__ = ["ParentBeat"]


class ParentBeat:
    """The beat segment: :meth:`create` in the parent, :meth:`attach` in the child."""

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self.shm = shm
        self.owner = owner
        self._words: np.ndarray = np.ndarray((2,), dtype=np.float64, buffer=shm.buf)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        #: While True the beater thread does not beat (a relay beats instead).
        self.paused = False

    @property
    def name(self) -> str:
        return self.shm.name

    @classmethod
    def create(cls) -> ParentBeat:
        beat = cls(shared_memory.SharedMemory(create=True, size=16), owner=True)
        beat.beat()
        return beat

    @classmethod
    def attach(cls, name: str) -> ParentBeat:
        return cls(attach_segment(name), owner=False)

    def beat(self) -> None:
        """One beat (the parent): the time, then the count."""
        w = self._words
        w[1] = time.monotonic()
        w[0] += 1.0

    @property
    def count(self) -> int:
        return int(self._words[0])

    def age(self) -> float:
        """Seconds since the last beat (the child)."""
        return time.monotonic() - float(self._words[1])

    def start_beating(self, period_s: float) -> None:
        """Beat from a daemon thread every ``period_s`` (s), unless :attr:`paused`."""
        if self._thread is not None:
            return

        def run() -> None:
            while not self._stop.wait(period_s):
                if not self.paused:
                    self.beat()

        self._stop.clear()
        self._thread = threading.Thread(target=run, name="rigctl-rt-beat", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
            self._thread = None
        self._words = np.zeros(2)
        shm = self.shm
        with contextlib.suppress(BufferError):  # a view still exported
            shm.close()
        if self.owner:
            with contextlib.suppress(FileNotFoundError):
                shm.unlink()
