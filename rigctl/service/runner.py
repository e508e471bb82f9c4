"""What moves the rig for the service, behind a small interface.

:class:`Runner` is all the service asks of whatever moves the rig: play one
drive to the end (or to the controlled ramp home after an abort) and
return the :class:`~rigctl.runtime.play.PlayResult`; abort from any thread;
hold the rig supervised at rest between drives and report on it.

Two runners:

* :class:`~rigctl.service.rtrunner.RealtimeServiceRunner` (the default for a
  driver the service makes from the configuration on a real-time clock):
  the driver lives in a real-time process of its own
  (:class:`~rigctl.runtime.rtprocess.RealtimeRunner`) for the service's
  whole life, which also holds the rig at rest between drives;
* :class:`InProcessRunner`: :func:`~rigctl.runtime.play.play_drive` and the
  :class:`~rigctl.runtime.resthold.RestHold` in the service's own process,
  for a driver handed in as an object, a ``process_bound`` driver and
  virtual time (no deadline to keep).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

from drivers.base import State
from rigctl.runtime.loop import clock_for
from rigctl.runtime.play import PlayResult, play_drive
from rigctl.runtime.resthold import RestHold
from rigctl.runtime.safety import Supervisor, TripRecord

if TYPE_CHECKING:
    import numpy as np

    from drivers.base import RigDriver
    from rigctl.config import RigConfig
    from rigctl.runtime.loop import BlockConsumer
    from rigctl.signals import TimeHistory

__all__ = ["InProcessRunner", "RestHold", "Runner"]


class Runner(Protocol):
    """The service's view of the rig's motion (all but :meth:`abort` are
    called from the service's rig thread only)."""

    supervisor: Supervisor
    #: ``"virtual"``, ``"realtime"`` or ``"hardware"``.
    clock_kind: str
    #: ``"inline"`` (this process) or ``"separate"`` (a real-time process).
    process: str

    def state(self) -> State:
        """The driver's life-cycle state."""
        ...

    def fault_reason(self) -> str:
        """Why the driver is in FAULT ("" otherwise)."""
        ...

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
        """Called every ``service.hold_period_s`` between drives: a trip at rest
        seen since the last call, or None."""
        ...

    def hold_info(self) -> dict[str, Any]:
        """``armed``, ``cycles`` and ``positions_m`` of the hold at rest."""
        ...

    def rest_rows(self, frames: int) -> np.ndarray:
        """``frames`` supervised hold cycles: every channel, shape (frames, n)."""
        ...

    def settle(self) -> None:
        """After a job: the hold armed again (a failed arm faults the driver)."""
        ...

    def reset(self) -> str:
        """FAULT -> INACTIVE when the driver agrees, the hold re-armed; the state name."""
        ...

    def identify_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`rigctl.iteration.identify.identify_rig`."""
        ...

    def session_options(self) -> dict[str, Any]:
        """``driver``, ``play_options`` and ``rest`` of
        :func:`rigctl.iteration.run.run_session` (``driver`` None and ``rest``
        the hold's readings when the rig is in another process)."""
        ...

    def close(self) -> None:
        """Close the driver (the rig stays held by its own controller)."""
        ...


class InProcessRunner:
    """:class:`Runner` on :func:`~rigctl.runtime.play.play_drive` in this process.

    Parameters
    ----------
    rig : RigConfig
    driver : RigDriver
        The service's one driver (configured here if needed; closed by :meth:`close`).
    clock : {"virtual", "realtime"}, optional
        See :func:`rigctl.runtime.loop.clock_for` (checked now: a driver that
        cannot run on it is refused before anything moves).
    """

    process = "inline"

    def __init__(self, rig: RigConfig, driver: RigDriver, clock: str | None = None) -> None:
        self.rig = rig
        self.driver = driver
        self.clock = clock_for(driver, clock)
        self.clock_kind = self.clock.kind
        self.supervisor = Supervisor(rig)
        if driver.state is State.UNCONFIGURED:
            driver.configure()
        self.hold = RestHold(rig, driver)

    def state(self) -> State:
        return self.driver.state

    def fault_reason(self) -> str:
        return self.driver.fault_reason

    def play_options(self) -> dict[str, Any]:
        """Keyword arguments of :func:`play_drive` for procedures that call it
        themselves (identification, iteration) with this runner's driver."""
        return {"supervisor": self.supervisor, "handle_signals": False, "clock": self.clock}

    def identify_options(self) -> dict[str, Any]:
        return {"driver": self.driver, **self.play_options()}

    def session_options(self) -> dict[str, Any]:
        return {"driver": self.driver, "play_options": self.play_options(), "rest": None}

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
            self.settle()

    def settle(self) -> None:
        # a fresh supervisor on the rest position the rig came back to
        self.hold.rearm()

    def rearm(self) -> None:
        """Arm the hold again (the rig has come to rest at home)."""
        self.hold.rearm()

    def reset(self) -> str:
        if self.driver.state is State.FAULT:
            self.driver.reset()  # DriverStateError when the backend refuses
        self.hold.rearm()
        return self.driver.state.name

    def abort(self, reason: str, source: str, details: dict[str, Any] | None = None) -> None:
        self.supervisor.request_abort(reason, source, details)

    def hold_step(self) -> TripRecord | None:
        return self.hold.step()

    def hold_info(self) -> dict[str, Any]:
        hold = self.hold
        return {"armed": hold.armed, "cycles": hold.cycles, "positions_m": hold.positions()}

    def rest_rows(self, frames: int) -> np.ndarray:
        return self.hold.read(frames, self.rig.service.hold_period_s)

    def close(self) -> None:
        self.driver.close()
