"""What runs a drive for the service, behind a small interface.

:class:`Runner` is all the service asks of whatever moves the rig: play one
drive to the end (or to the controlled ramp home after an abort) and
return the :class:`~rigctl.runtime.play.PlayResult`; abort from any thread;
hold the rig supervised at rest between drives. :class:`InProcessRunner`
does it in this process with today's :func:`rigctl.runtime.play.play_drive`
and one driver instance for the service's whole life; a runner with the
real-time loop in its own process can replace it without changing the
service.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from drivers.base import State
from rigctl.errors import SafetyError
from rigctl.runtime.loop import PRE_MOTION_S, clock_for
from rigctl.runtime.play import PlayResult, play_drive
from rigctl.runtime.safety import Supervisor, TripRecord

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import RigConfig
    from rigctl.runtime.loop import BlockConsumer
    from rigctl.signals import TimeHistory

__all__ = ["InProcessRunner", "RestHold", "Runner"]


class Runner(Protocol):
    """The service's view of the rig's motion."""

    supervisor: Supervisor

    def run(
        self,
        drive: TimeHistory,
        *,
        consumers: Sequence[BlockConsumer] = (),
        metadata: dict[str, Any] | None = None,
        join: str | None = None,
    ) -> PlayResult:
        """Pre-flight, ramp in, play, ramp out (or home after an abort); blocks."""
        ...

    def abort(self, reason: str, source: str, details: dict[str, Any] | None = None) -> None:
        """Stop a running drive with the controlled ramp home (any thread)."""
        ...

    def hold_step(self) -> TripRecord | None:
        """One supervised cycle at rest (between drives)."""
        ...


class RestHold:
    """The supervised hold at rest: the driver INACTIVE (actuators held), one
    frame per call, checked by a :class:`Supervisor` armed with
    ``expect_active=False`` (sensor ranges and NaN, heartbeat, stroke,
    motion estimates, force and tracking against the rest position all
    active while nothing moves).

    Parameters
    ----------
    rig : RigConfig
    driver : RigDriver
        INACTIVE (or FAULT: frames are then read but not checked).
    """

    def __init__(self, rig: RigConfig, driver: RigDriver) -> None:
        self.rig = rig
        self.driver = driver
        self.supervisor = Supervisor(rig)
        self.cycles = 0
        self.armed = False
        self.values = np.full(len(driver.channels), np.nan)
        self.status = 0
        self._hold_sp = np.array([a.home_m for a in rig.actuators])
        self._t0 = time.monotonic()

    def arm(self) -> None:
        """Read :data:`~rigctl.runtime.loop.PRE_MOTION_S` of frames and arm the
        supervisor on their mean position.

        Raises
        ------
        SafetyError
            The driver reports a fault, or a sensor is bad, at rest.
        """
        drv, sup = self.driver, self.supervisor
        n = max(1, round(PRE_MOTION_S * self.rig.sample_rate_hz))
        rows = np.zeros((n, len(drv.channels)))
        ts = 0.0
        for i in range(n):
            frame = drv.exchange(self._hold_sp)
            if frame.status.is_fault:
                raise SafetyError(
                    f"driver reports {frame.status.describe()} at rest"
                    + (f" ({drv.fault_reason})" if drv.fault_reason else "")
                )
            rows[i] = frame.values
            ts = frame.timestamp
        bad = sup.sensor_fault(rows[-1])
        if bad is not None:
            raise SafetyError(f"{bad} at rest")
        rest = rows[:, sup._pos_idx].mean(axis=0)
        self._hold_sp = rest.copy()
        sup.arm(rows[-1], rest, self._now(), ts, expect_active=False, rest_position=rest)
        self.values = rows[-1].copy()
        self.armed = True

    def _now(self) -> float:
        return time.monotonic() - self._t0

    def step(self) -> TripRecord | None:
        """Exchange one frame and check it (when armed); a trip faults the driver."""
        frame = self.driver.exchange(self._hold_sp)
        self.values[:] = frame.values
        self.status = int(frame.status)
        self.cycles += 1
        if not self.armed or self.driver.state is not State.INACTIVE:
            return None
        now = self._now()
        trip = self.supervisor.check(
            frame.values,
            frame.timestamp,
            frame.status,
            self._hold_sp,
            now,
            cycle=self.cycles,
            now_s=now,
        )
        if trip is not None:
            self.armed = False
            self.driver.fault(f"supervisor trip at rest: {trip.message}")
        return trip

    def positions(self) -> dict[str, float | None]:
        """The latest actuator positions (m), None where NaN."""
        out = {}
        for j, act in enumerate(self.rig.actuators):
            v = float(self.values[self.supervisor._pos_idx[j]])
            out[act.name] = v if math.isfinite(v) else None
        return out


class InProcessRunner:
    """:class:`Runner` on :func:`~rigctl.runtime.play.play_drive` in this process.

    Parameters
    ----------
    rig : RigConfig
    driver : RigDriver
        The service's one driver (configured here if needed, never closed here).
    clock : {"virtual", "realtime"}, optional
        See :func:`rigctl.runtime.loop.clock_for` (checked now: a driver that
        cannot run on it is refused before anything moves).
    """

    def __init__(self, rig: RigConfig, driver: RigDriver, clock: str | None = None) -> None:
        self.rig = rig
        self.driver = driver
        self.clock = clock_for(driver, clock)
        self.supervisor = Supervisor(rig)
        if driver.state is State.UNCONFIGURED:
            driver.configure()
        self.hold = RestHold(rig, driver)

    def play_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`play_drive` for procedures that call it
        themselves (identification, iteration) with this runner's driver."""
        return {"supervisor": self.supervisor, "handle_signals": False, "clock": self.clock}

    def run(
        self,
        drive: TimeHistory,
        *,
        consumers: Sequence[BlockConsumer] = (),
        metadata: dict[str, Any] | None = None,
        join: str | None = None,
    ) -> PlayResult:
        self.hold.armed = False
        try:
            return play_drive(
                self.rig,
                drive,
                driver=self.driver,
                consumers=consumers,
                metadata=metadata,
                join=join,
                **self.play_options(),
            )
        finally:
            self.rearm()

    def rearm(self) -> None:
        """Arm the hold again after a drive (the rig has come to rest at home)."""
        self.hold = RestHold(self.rig, self.driver)
        if self.driver.state is State.INACTIVE:
            self.hold.arm()

    def abort(self, reason: str, source: str, details: dict[str, Any] | None = None) -> None:
        self.supervisor.request_abort(reason, source, details)

    def hold_step(self) -> TripRecord | None:
        return self.hold.step()
