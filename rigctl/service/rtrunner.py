"""The service's runner with the rig in a real-time process of its own.

:class:`RealtimeServiceRunner` keeps one
:class:`~rigctl.runtime.rtprocess.RealtimeRunner` for the service's whole
life: its child process creates and configures the driver, plays every
drive, and between drives holds the rig supervised at rest itself (the
driver heartbeat, sensor checks and limits keep running there whatever the
service's process does: a stall of the Zenoh handlers, an upload, a slow
recorder). The service's process only asks: it reads the hold's state with
:meth:`~rigctl.runtime.rtprocess.RealtimeRunner.status`, and aborts through
this runner's :attr:`supervisor`, which the run's relay passes on to the
child within a millisecond. Identification and iteration sessions play
through the child the same way; a session's zeroing reads the child's hold
(:meth:`rest_rows`).

The child watches the service's heartbeat (:mod:`rigctl.runtime.rtbeat`):
a service that stops (SIGSTOP, a deadlock) for ``parent_timeout_s`` has a
running drive ramped home (source ``"parent"``); a service that dies the
same, and the child then exits.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

from drivers.base import State
from rigctl.errors import RealtimeProcessError
from rigctl.runtime.play import PlayResult, play_drive
from rigctl.runtime.rtprocess import RealtimeRunner
from rigctl.runtime.safety import Supervisor, TripRecord
from rigctl.runtime.zeroing import RestSource

if TYPE_CHECKING:
    import numpy as np

    from rigctl.config import RigConfig
    from rigctl.runtime.loop import BlockConsumer
    from rigctl.signals import TimeHistory

__all__ = ["STATUS_PERIOD_S", "RealtimeServiceRunner"]

_log = logging.getLogger(__name__)

#: How often the service asks the real-time process how its hold is (s).
STATUS_PERIOD_S = 0.1


def trip_from_event(event: dict[str, Any]) -> TripRecord:
    """The :class:`TripRecord` of :meth:`TripRecord.to_event`'s dict."""
    return TripRecord(
        kind=str(event.get("type", "trip")),
        reason=str(event.get("reason", "")),
        message=str(event.get("message", "")),
        time_s=float(event.get("time_s") or 0.0),
        cycle=int(event.get("cycle") or 0),
        channel=event.get("channel"),
        value=event.get("value"),
        limit=event.get("limit"),
        source=str(event.get("source", "supervisor")),
        details=event.get("details"),
    )


class RealtimeServiceRunner:
    """The service's :class:`~rigctl.service.runner.Runner` on a real-time process.

    Parameters
    ----------
    rig : RigConfig
        The child makes the driver from ``rig.driver``.
    clock : {"realtime"} or None
        As :func:`rigctl.runtime.clock.clock_for` (evaluated in the child).
    parent_timeout_s : float or "rig"
        See :class:`~rigctl.runtime.rtprocess.RealtimeRunner` (default: the
        rig config's ``service.parent_timeout_s``).
    **options
        More :class:`RealtimeRunner` keyword arguments (``realtime_priority``...).

    Raises
    ------
    Exception
        What the child raised making or configuring the driver.
    """

    process = "separate"

    def __init__(
        self,
        rig: RigConfig,
        clock: str | None = None,
        *,
        parent_timeout_s: float | Literal["rig"] = "rig",
        **options: Any,
    ) -> None:
        self.rig = rig
        self.supervisor = Supervisor(rig)
        self.rt = RealtimeRunner(
            rig,
            clock=clock,
            hold_period_s=rig.service.hold_period_s,
            parent_timeout_s=parent_timeout_s,
            **options,
        )
        self.rt.start()
        self.clock_kind = str(self.rt.child_info.get("clock"))
        self._status: dict[str, Any] = {}
        self._status_t = -1.0
        self._trips_seen = 0
        self.refresh()

    @property
    def pid(self) -> int | None:
        """The real-time process's pid."""
        return self.rt.pid

    def refresh(self) -> dict[str, Any]:
        """The child's status, asked now."""
        try:
            self._status = self.rt.status(timeout_s=2.0)
        except RealtimeProcessError as exc:
            if self.rt.alive() and self._status:
                _log.warning("%s; its last status stands", exc)  # slow, not gone
            else:  # dead: no driver state anyone can vouch for
                self._status = {"driver_state": State.FAULT.name, "fault_reason": str(exc)}
        self._status_t = time.monotonic()
        return self._status

    def _recent(self) -> dict[str, Any]:
        if time.monotonic() - self._status_t > STATUS_PERIOD_S:
            return self.refresh()
        return self._status

    def state(self) -> State:
        return State[str(self._recent().get("driver_state") or "FAULT")]

    def fault_reason(self) -> str:
        return str(self._recent().get("fault_reason") or "")

    def run(
        self,
        drive: TimeHistory,
        *,
        consumers: Sequence[BlockConsumer] = (),
        metadata: dict[str, Any] | None = None,
        join: str | None = None,
    ) -> PlayResult:
        try:
            return play_drive(
                self.rig,
                drive,
                consumers=consumers,
                metadata=metadata,
                join=join,
                **self.play_options(),
            )
        finally:
            self.settle()

    def play_options(self) -> dict[str, Any]:
        return {"runner": self.rt, "supervisor": self.supervisor, "handle_signals": False}

    def identify_options(self) -> dict[str, Any]:
        return self.play_options()

    def session_options(self) -> dict[str, Any]:
        # No driver here: the session plays through the child, zeroes from its
        # supervised hold and takes no state snapshots (rigctl.iteration.run).
        return {
            "driver": None,
            "play_options": self.play_options(),
            "rest": RestSource(self.rest_rows, self.rig.service.hold_period_s),
        }

    def settle(self) -> None:
        # The child re-arms its hold after every run; what it found is in its status.
        self.refresh()
        self._trips_seen = int((self._status.get("hold") or {}).get("trips", 0))

    def reset(self) -> str:
        state = self.rt.reset()
        self.settle()
        return state

    def abort(self, reason: str, source: str, details: dict[str, Any] | None = None) -> None:
        # The run's relay passes it on to the child; a later run starts clean
        # because the service clears this supervisor when it takes a job.
        self.supervisor.request_abort(reason, source, details)

    def hold_step(self) -> TripRecord | None:
        st = self._recent()
        hold = st.get("hold") or {}
        trips = int(hold.get("trips", 0))
        if trips > self._trips_seen and hold.get("last_trip"):
            self._trips_seen = trips
            return trip_from_event(hold["last_trip"])
        return None

    def hold_info(self) -> dict[str, Any]:
        hold = self._recent().get("hold") or {}
        return {
            "armed": bool(hold.get("armed")),
            "cycles": hold.get("cycles"),
            "positions_m": hold.get("positions_m"),
        }

    def rest_rows(self, frames: int) -> np.ndarray:
        return self.rt.rest_rows(frames)

    def close(self) -> None:
        self.rt.close()
