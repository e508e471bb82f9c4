"""The supervised hold at rest: what keeps a rig watched while nothing moves.

Between drives a long-running controller (``rigctl serve``) keeps the
driver INACTIVE (the actuators held) and still reads and checks one frame
every hold period: sensor NaN and ranges, the driver heartbeat, stroke, the
motion estimates, force and tracking against the rest position stay active
while nothing moves. :class:`RestHold` is that hold; it runs wherever the
driver lives (the service's process, or the real-time process of
:mod:`rigctl.runtime.rtchild`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from drivers.base import State
from rigctl.errors import SafetyError
from rigctl.runtime.loop import PRE_MOTION_S
from rigctl.runtime.safety import Supervisor

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import RigConfig
    from rigctl.runtime.trips import TripRecord

__all__ = ["RestHold"]


class RestHold:
    """The driver INACTIVE (actuators held), one frame per :meth:`step`,
    checked by a :class:`Supervisor` armed with ``expect_active=False``.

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
                why = drv.fault_reason or getattr(drv, "status_reason", "")
                raise SafetyError(
                    f"driver reports {frame.status.describe()} at rest (frame {i} of the arming)"
                    + (f" ({why})" if why else "")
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

    def rearm(self) -> None:
        """Arm again after a drive (the rig has come to rest at home), with a
        fresh supervisor; an arm that fails puts the driver in FAULT."""
        self.supervisor = Supervisor(self.rig)
        self.armed = False
        self._hold_sp = np.array([a.home_m for a in self.rig.actuators])
        if self.driver.state is not State.INACTIVE:
            return
        try:
            self.arm()
        except SafetyError as exc:
            self.driver.fault(str(exc))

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

    def read(
        self, frames: int, period_s: float, sleep: Callable[[float], None] = time.sleep
    ) -> np.ndarray:
        """``frames`` supervised hold cycles, ``period_s`` apart.

        Returns
        -------
        numpy.ndarray, shape (frames, n_channels)
            Every channel's reading (channel units), NaN where none.

        Raises
        ------
        SafetyError
            The hold tripped (the rig is not at rest).
        """
        rows = np.full((int(frames), len(self.values)), np.nan)
        for k in range(int(frames)):
            trip = self.step()
            if trip is not None:
                raise SafetyError(f"the rig tripped at rest ({trip.message})")
            rows[k] = self.values
            sleep(period_s)
        return rows

    def positions(self) -> dict[str, float | None]:
        """The latest actuator positions (m), None where NaN."""
        out = {}
        for j, act in enumerate(self.rig.actuators):
            v = float(self.values[self.supervisor._pos_idx[j]])
            out[act.name] = v if math.isfinite(v) else None
        return out
