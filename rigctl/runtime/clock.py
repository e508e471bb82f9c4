"""Clocks of the drive loop, the choice of one from the driver's
capabilities, and the real-time scheduling set-up.

:class:`RealTimeClock` sleeps to absolute deadlines (``next += period``),
wakes early and spins the last ~200 us; a cycle that starts a whole period
late counts the missed deadlines as overruns and skips them (no burst to
catch up). :class:`HardwareClock` never sleeps: a hardware-timed driver's
exchange blocks until its own next sample, so the driver paces the loop.
:class:`VirtualClock` never sleeps either (a simulation in virtual time).
:func:`clock_for` is the one place a clock is chosen, from the driver's
declared :class:`~drivers.base.Capabilities` (never its name), and refuses a
clock the driver cannot run on. :func:`enter_realtime` pins the loop's
thread to one CPU and asks for SCHED_FIFO, quietly doing without what the
system does not permit. Re-exported by :mod:`rigctl.runtime.loop`.
"""

from __future__ import annotations

import contextlib
import os
import time
from typing import TYPE_CHECKING, Any

from rigctl.errors import CapabilityError, InputError

if TYPE_CHECKING:
    from drivers.base import RigDriver

__all__ = [
    "CLOCK_KINDS",
    "Clock",
    "HardwareClock",
    "RealTimeClock",
    "VirtualClock",
    "clock_for",
    "enter_realtime",
    "leave_realtime",
]

#: The clocks a caller may ask for by name.
CLOCK_KINDS = ("virtual", "realtime")


class Clock:
    """Paces the loop. ``wait()`` returns when the next cycle may start and
    gives its lateness (s); ``now()`` is the run time (s) since ``start()``.

    Attributes
    ----------
    kind : str
        ``"virtual"``, ``"realtime"`` or ``"hardware"`` (what a run reports).
    realtime : bool
        The run is bound to the wall clock: the loop prepares for it (a
        garbage collection before the schedule starts, CPU pinning,
        SCHED_FIFO, a short GIL switch interval).
    requires : str or None
        The :class:`~drivers.base.Capabilities` field a driver must declare to
        run on this clock. A clock that does not sleep needs a driver that
        either is a simulation or paces itself; a clock of unknown kind is
        taken for virtual time (the safe assumption).
    """

    kind = "virtual"
    realtime = False
    requires: str | None = "virtual_time"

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

    kind = "virtual"
    requires = "virtual_time"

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

    kind = "realtime"
    realtime = True
    requires = None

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


class HardwareClock(Clock):
    """The driver's clock paces the loop: ``wait()`` never sleeps, the
    hardware-timed driver's exchange blocks until its next sample.

    The hardware's oscillator drifts from ``time.perf_counter`` (tens of ppm),
    so an absolute wall-clock schedule would report a growing lateness on a
    rig that keeps perfect time. Lateness is therefore measured from the
    previous cycle's start: how much longer than one period the loop took to
    come back for the next sample (0 when it was back in time; a buffered
    backend that returns early does not make the next cycle "early").
    Whole periods beyond that count as overruns, the samples the hardware
    clocked while the loop was away.
    """

    kind = "hardware"
    realtime = True
    requires = "hardware_timed"

    def start(self, period_s: float) -> None:
        super().start(period_s)
        self._t0 = time.perf_counter()
        self._prev: float | None = None

    def wait(self) -> float:
        now = time.perf_counter()
        prev, self._prev = self._prev, now
        if prev is None:
            return 0.0
        late = now - prev - self.period_s
        if late <= 0.0:
            return 0.0
        self.overruns += int(late / self.period_s)
        return late

    def now(self) -> float:
        return time.perf_counter() - self._t0


def clock_for(driver: RigDriver, requested: str | Clock | None = None) -> Clock:
    """The clock to run ``driver`` on, from its declared capabilities.

    Call it before the driver is configured: a refusal then leaves the rig
    untouched.

    Parameters
    ----------
    driver : RigDriver
    requested : {"virtual", "realtime"} or Clock, optional
        None: virtual time for a driver that declares ``virtual_time``, the
        driver's own clock for one that declares ``hardware_timed``, the wall
        clock otherwise. ``"realtime"`` paces any driver by the wall clock (a
        simulation too), through its own clock when it is hardware-timed.
        ``"virtual"`` needs ``virtual_time``. A :class:`Clock` is used as
        given once the driver is known to be able to run on it.

    Raises
    ------
    CapabilityError
        The driver cannot run on the requested clock (nothing has moved).
    InputError
        An unknown clock name.
    DriverError
        The driver's capabilities are unsound.
    """
    caps = driver.check_capabilities()
    if isinstance(requested, Clock):
        clock = requested
    elif requested is None:
        clock = (
            VirtualClock()
            if caps.virtual_time
            else HardwareClock()
            if caps.hardware_timed
            else RealTimeClock()
        )
    elif requested == "virtual":
        clock = VirtualClock()
    elif requested == "realtime":
        clock = HardwareClock() if caps.hardware_timed else RealTimeClock()
    else:
        raise InputError(f"clock must be 'virtual' or 'realtime', got {requested!r}")
    need = clock.requires
    if need is not None and not getattr(caps, need):
        name = driver.driver_name
        if need == "virtual_time":
            raise CapabilityError(
                f"driver {name!r} cannot run in virtual time: it does not declare the "
                f"virtual_time capability, so its rig moves on the wall clock and a loop that "
                f"does not sleep would play the drive faster than real time; nothing moved "
                f"(use the real-time clock: --realtime or no clock option)"
            )
        raise CapabilityError(
            f"driver {name!r} cannot run on a {clock.kind} clock: it does not declare the "
            f"{need} capability; nothing moved"
        )
    return clock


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
