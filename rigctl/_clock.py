"""Clocks of the drive loop and the real-time scheduling set-up.

:class:`RealTimeClock` sleeps to absolute deadlines (``next += period``),
wakes early and spins the last ~200 us; a cycle that starts a whole period
late counts the missed deadlines as overruns and skips them (no burst to
catch up). :class:`VirtualClock` never sleeps (the simulated rig in virtual
time). :func:`enter_realtime` pins the loop's thread to one CPU and asks for
SCHED_FIFO, quietly doing without what the system does not permit.
Re-exported by :mod:`rigctl.loop`.
"""

from __future__ import annotations

import contextlib
import os
import time
from typing import Any

__all__ = ["Clock", "RealTimeClock", "VirtualClock", "enter_realtime", "leave_realtime"]


class Clock:
    """Paces the loop. ``wait()`` returns when the next cycle may start and
    gives its lateness (s); ``now()`` is the run time (s) since ``start()``."""

    realtime = False

    def __init__(self) -> None:
        self.period_s = 1e-3
        self.overruns = 0

    def start(self, period_s: float) -> None:
        self.period_s = float(period_s)
        self.overruns = 0

    def wait(self) -> float:
        raise NotImplementedError

    def now(self) -> float:
        raise NotImplementedError


class VirtualClock(Clock):
    """Virtual time: no sleeping, cycle ``n`` starts at ``n * period``."""

    def start(self, period_s: float) -> None:
        super().start(period_s)
        self._cycles = -1

    def wait(self) -> float:
        self._cycles += 1
        return 0.0

    def now(self) -> float:
        return max(self._cycles, 0) * self.period_s

    def now_after(self, cycles: int) -> float:
        """What :meth:`now` will say after ``cycles`` more :meth:`wait` calls (s)."""
        return max(self._cycles + cycles, 0) * self.period_s

    def advance(self, cycles: int) -> None:
        """The same as ``cycles`` calls of :meth:`wait` (a block of cycles at once)."""
        self._cycles += cycles


class RealTimeClock(Clock):
    """Wall-clock pacing to absolute deadlines on ``time.perf_counter``.

    Parameters
    ----------
    spin_s : float
        Wake this long (s) before each deadline and spin to it: the OS sleep
        overshoots by tens of microseconds, the spin does not.
    """

    realtime = True

    def __init__(self, spin_s: float = 200e-6) -> None:
        super().__init__()
        self.spin_s = float(spin_s)

    def start(self, period_s: float) -> None:
        super().start(period_s)
        self._t0 = time.perf_counter()
        self._next = self._t0

    def wait(self) -> float:
        deadline = self._next
        now = time.perf_counter()
        if now < deadline:
            if deadline - now > self.spin_s:
                time.sleep(deadline - now - self.spin_s)
            now = time.perf_counter()
            while now < deadline:
                now = time.perf_counter()
        lateness = now - deadline
        nxt = deadline + self.period_s
        if now >= nxt:  # whole periods missed: count them, skip them
            missed = int((now - deadline) / self.period_s)
            self.overruns += missed
            nxt = deadline + (missed + 1) * self.period_s
        self._next = nxt
        return lateness

    def now(self) -> float:
        return time.perf_counter() - self._t0


def enter_realtime(priority: int) -> tuple[Any, Any, str]:
    """Pin the calling thread to one CPU and ask for SCHED_FIFO; quietly skip
    what the system does not permit. Returns what to restore and a description."""
    affinity = policy = None
    done = []
    try:
        affinity = os.sched_getaffinity(0)
        cpu = max(affinity)
        os.sched_setaffinity(0, {cpu})
        done.append(f"pinned to cpu {cpu}")
    except (AttributeError, OSError, ValueError):
        affinity = None
        done.append("not pinned")
    try:
        policy = os.sched_getscheduler(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        done.append(f"SCHED_FIFO {priority}")
    except (AttributeError, OSError):
        policy = None
        done.append("SCHED_OTHER (SCHED_FIFO not permitted)")
    return affinity, policy, ", ".join(done)


def leave_realtime(saved: tuple[Any, Any, str]) -> None:
    affinity, policy, _ = saved
    if policy is not None:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, policy, os.sched_param(0))
    if affinity is not None:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, affinity)
