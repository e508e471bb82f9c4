"""The real-time process: what runs in the child that
:class:`rigctl.runtime.rtprocess.RealtimeRunner` starts.

The child does nothing but the real-time part of a run: it creates the
driver from the :class:`~rigctl.config.RigConfig` (so a rig is opened by one
process only), and for each job runs :class:`~rigctl.runtime.loop.DriveLoop`
with the supervisor, the pre-flight and the trip ramp exactly as in process.
Its one consumer is :class:`RingSink`, which copies every block into the
shared-memory ring and starts no thread: the child has no Python thread but
its main one. Commands (abort, status) arrive in a second ring, announced
by SIGUSR1, and are handled in the signal handler, i.e. in the loop's own
thread between two bytecodes, within one cycle even while it sleeps.

A parent that dies is noticed in three ways: ``PR_SET_PDEATHSIG`` (Linux)
sends SIGUSR2, every block checks ``os.getppid()``, and between jobs the
control pipe reaches its end. During a run either of the first two requests
an abort (source ``"parent"``): the supervisor ramps the rig home, the child
writes its journal (if asked) and exits. A parent that hangs (alive, but its
heartbeat in shared memory, :mod:`rigctl.runtime.rtbeat`, older than
``parent_timeout_s``) aborts a run the same way, checked at every block; the
child then goes on holding.

With ``hold_period_s`` (a service) the child also holds the rig supervised
at rest between jobs (:class:`~rigctl.runtime.resthold.RestHold`, one frame
every ``hold_period_s`` while it waits for the next request), pinned and
SCHED_FIFO where permitted, and answers ``rest_rows`` and ``reset`` requests.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import pickle
import signal
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from drivers.base import State, create_driver
from rigctl.errors import CapabilityError, DriverStateError
from rigctl.runtime.blocks import SampleBlock
from rigctl.runtime.clock import clock_for, enter_realtime
from rigctl.runtime.loop import DriveLoop
from rigctl.runtime.resthold import RestHold
from rigctl.runtime.rtbeat import ParentBeat
from rigctl.runtime.rterrors import exception_payload, rebuild_exception
from rigctl.runtime.rtsink import RingSink
from rigctl.runtime.safety import Supervisor
from rigctl.runtime.shm_ring import ShmRing

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

    from drivers.base import RigDriver
    from rigctl.config import RigConfig

__all__ = ["RingSink", "child_main", "exception_payload", "rebuild_exception"]  # re-exported

#: Signal that announces a command in the command ring.
COMMAND_SIGNAL = signal.SIGUSR1
#: Signal the kernel sends when the parent dies (PR_SET_PDEATHSIG).
PARENT_DEATH_SIGNAL = signal.SIGUSR2
_PR_SET_PDEATHSIG = 1
_MCL_CURRENT, _MCL_FUTURE = 1, 2


class _Child:
    """State of the real-time process (one per process)."""

    def __init__(
        self, rig: RigConfig, conn: Connection, names: dict[str, str], options: dict[str, Any]
    ) -> None:
        self.rig = rig
        self.conn = conn
        self.options = options
        self.parent_pid = int(options["parent_pid"])
        self.ring = ShmRing.attach(names["blocks"])
        self.commands = ShmRing.attach(names["commands"])
        self.replies = ShmRing.attach(names["replies"])
        self.supervisor = Supervisor(rig)
        self.beat = ParentBeat.attach(names["beat"]) if names.get("beat") else None
        self.parent_timeout_s = options.get("parent_timeout_s")
        self.parent_hung = False
        self.sink = RingSink(
            self.ring, conn, self.parent_pid, self._parent_gone, watch=self._watch_parent
        )
        self.driver: RigDriver | None = None
        #: The supervised hold at rest between jobs (``options["hold_period_s"]``).
        self.hold: RestHold | None = None
        self.hold_trips = 0
        self.hold_trip: dict[str, Any] | None = None
        self.clock_kind = ""
        self.running = False
        self._in_handler = False
        self._again = False
        self._no_block = SampleBlock(0, 0, 0, 1.0)  # commands carry no block
        self.memory = "memory not locked"
        self.scheduling = "normal scheduling"

    # -- signals (run in the main thread, between bytecodes) ----------------------

    def _parent_gone(self) -> None:
        self.supervisor.request_abort("the parent process is gone", "parent")

    def _watch_parent(self) -> None:
        """A parent that has not beaten for ``parent_timeout_s`` is hung: a run
        is aborted (the ramp home, source ``"parent"``), once per hang."""
        if self.beat is None or not self.parent_timeout_s:
            return
        age = self.beat.age()
        hung = age > self.parent_timeout_s
        if hung and not self.parent_hung and self.running:
            self.supervisor.request_abort(
                f"the parent process has not beaten for {age:.2f} s (hung: it neither reads "
                f"the samples nor answers)",
                "parent",
            )
        self.parent_hung = hung

    def on_parent_signal(self, _signum: int, _frame: object) -> None:
        # PR_SET_PDEATHSIG fires when the parent *thread* that started us ends:
        # only a parent process that is gone counts.
        if os.getppid() != self.parent_pid:
            self._parent_gone()

    def on_interrupt(self, signum: int, _frame: object) -> None:
        # Ctrl-C reaches the whole process group: the same controlled abort as
        # in process (the parent says so on the terminal).
        self.supervisor.request_abort(f"operator abort ({signal.Signals(signum).name})", "signal")

    def on_command(self, _signum: int, _frame: object) -> None:
        if self._in_handler:  # a signal that interrupts this handler: loop once more
            self._again = True
            return
        self._in_handler = True
        try:
            self._again = True
            while self._again:
                self._again = False
                while True:
                    kind, data = self.commands.pop(self._no_block)
                    if kind == 0:
                        break
                    self._command(pickle.loads(cast(bytes, data)))  # commands carry a payload
        finally:
            self._in_handler = False

    def _command(self, cmd: dict[str, Any]) -> None:
        op = cmd.get("op")
        if op == "abort":
            self.supervisor.request_abort(
                cmd.get("reason", "operator abort"),
                cmd.get("source", "operator"),
                cmd.get("details"),
            )
        elif op == "status":
            self.replies.push_message(pickle.dumps({"id": cmd.get("id"), **self.status()}))

    def status(self) -> dict[str, Any]:
        drv = self.driver
        return {
            "pid": os.getpid(),
            "threads": threading.active_count(),
            "running": self.running,
            "driver_state": None if drv is None else drv.state.name,
            "abort_requested": self.supervisor.abort_requested,
            "blocks_published": self.ring.published,
            "dropped_blocks": self.ring.dropped,
            "gc_frozen": gc.get_freeze_count(),
            "memory": self.memory,
            "fault_reason": None if drv is None else drv.fault_reason or None,
            "parent_hung": self.parent_hung,
            "parent_beat_age_s": None if self.beat is None else self.beat.age(),
            "hold": self.hold_status(),
        }

    def hold_status(self) -> dict[str, Any] | None:
        hold = self.hold
        if hold is None:
            return None
        return {
            "armed": hold.armed,
            "cycles": hold.cycles,
            "positions_m": hold.positions(),
            "trips": self.hold_trips,
            "last_trip": self.hold_trip,
        }

    # -- set-up -------------------------------------------------------------------

    def install(self) -> None:
        signal.signal(COMMAND_SIGNAL, self.on_command)
        signal.signal(PARENT_DEATH_SIGNAL, self.on_parent_signal)
        signal.signal(signal.SIGINT, self.on_interrupt)
        signal.signal(signal.SIGTERM, self.on_interrupt)
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(PARENT_DEATH_SIGNAL), 0, 0, 0)
        if os.getppid() != self.parent_pid:  # died before prctl
            self._parent_gone()

    def lock_memory(self) -> None:
        """mlockall: no page of the process may be paged out (or, for later
        allocations, be faulted in during a cycle); skipped when not permitted."""
        if not self.options.get("lock_memory", True):
            return
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
                self.memory = "memory locked"
            else:
                self.memory = f"memory not locked ({os.strerror(ctypes.get_errno())})"

    def open_driver(self) -> None:
        driver = create_driver(self.rig)
        try:
            # refused before the driver is configured: the rig is untouched
            self.clock_kind = clock_for(driver, self.options.get("clock")).kind
            if driver.check_capabilities().process_bound:
                raise CapabilityError(
                    f"driver {driver.driver_name!r} declares process_bound: it reaches its "
                    f"rig only from the process that made it, not from a real-time process "
                    f"of its own; nothing moved"
                )
            driver.configure()
        except BaseException:
            driver.close()
            raise
        self.driver = driver

    # -- jobs ---------------------------------------------------------------------

    def run(self, job: dict[str, Any]) -> None:
        driver = self.driver
        assert driver is not None
        if self.hold is not None:
            self.hold.armed = False
        if job.get("abort") is not None:
            reason, source, details = job["abort"]
            self.supervisor.request_abort(reason, source, details)
        loop = DriveLoop(
            self.rig,
            driver,
            supervisor=self.supervisor,
            clock=clock_for(driver, self.options.get("clock")),
            consumers=[self.sink],
            realtime_priority=self.options.get("realtime_priority", 10),
            metadata=job.get("metadata"),
        )
        self.running = True
        self.sink.summary = None
        msg: tuple
        try:
            result = loop.run(job["drive"], join=job.get("join"))
            self._journal(self.sink.summary)
            msg = ("result", result, self.sink.summary)
        except BaseException as exc:
            self._journal(self.sink.summary, error=exc)
            msg = ("error", exception_payload(exc), self.sink.summary)
        finally:
            self.running = False
            if self.supervisor.abort_requested:
                # The abort was this run's: a later job starts clean (an abort
                # that arrives between jobs still stops the next one).
                self.supervisor.clear_abort()
            if self.hold is None:
                gc.collect()  # between jobs, not during one
            else:
                gc.collect(1)  # the young generations only: the held rig waits for no sweep
                self.hold.rearm()
        self._hold_while_parent_hung()
        self._send(msg)

    def _hold_while_parent_hung(self) -> None:
        """Before the result goes into the control pipe (which a hung parent
        does not empty: the send would block), hold the rig until the parent
        beats again or is gone."""
        hold = self.hold
        if hold is None or self.beat is None:
            return
        period = float(self.options["hold_period_s"])
        self._watch_parent()
        while self.parent_hung and os.getppid() == self.parent_pid:
            trip = hold.step()
            if trip is not None:
                self.hold_trips += 1
                self.hold_trip = trip.to_event()
            time.sleep(period)
            self._watch_parent()

    def _send(self, msg: tuple) -> None:
        with contextlib.suppress(BrokenPipeError, OSError, EOFError):
            self.conn.send(msg)

    def _journal(self, summary: dict[str, Any] | None, error: BaseException | None = None) -> None:
        """Write what the run ended with to ``options["journal"]`` (atomic):
        the record of a run whose parent, and so recording, is gone."""
        path = self.options.get("journal")
        if not path:
            return
        from rigctl.jsonsafe import dumps_strict

        record = {
            "summary": summary,
            "error": None if error is None else f"{type(error).__name__}: {error}",
            "parent_alive": self.sink.parent_alive(),
            "last_setpoint_m": self.sink.last_setpoint.tolist(),
            "last_values": self.sink.last_values.tolist(),
            "driver_state": None if self.driver is None else self.driver.state.name,
            "pid": os.getpid(),
        }
        target = Path(path)
        tmp = target.with_name(target.name + ".tmp")
        with contextlib.suppress(OSError):
            tmp.write_text(dumps_strict(record) + "\n")
            os.replace(tmp, target)

    def _next_message(self) -> tuple:
        """The next control message; with a hold, one supervised hold cycle
        every ``hold_period_s`` while none comes."""
        conn, hold = self.conn, self.hold
        if hold is None:
            return conn.recv()
        period = float(self.options["hold_period_s"])
        next_t = time.monotonic()
        while True:
            if conn.poll(max(0.0, next_t - time.monotonic())):
                return conn.recv()
            trip = hold.step()
            if trip is not None:
                self.hold_trips += 1
                self.hold_trip = trip.to_event()
            self._watch_parent()  # at rest: reported in status, nothing to stop
            next_t = max(next_t + period, time.monotonic() - period)

    def _reply(self, op: str, arg: Any) -> None:
        """A request between jobs that is answered with ``("ok", value)``."""
        try:
            drv = self.driver
            assert drv is not None
            if op == "reset":
                if drv.state is not State.INACTIVE:
                    drv.reset()
                if self.hold is not None:
                    self.hold.rearm()
                value: Any = drv.state.name
            else:  # rest_rows
                if self.hold is None:
                    raise DriverStateError("this real-time process holds no rig at rest")
                value = self.hold.read(int(arg), float(self.options["hold_period_s"]))
            self._send(("ok", value))
        except Exception as exc:
            self._send(("error", exception_payload(exc), None))

    def serve(self) -> None:
        while True:
            try:
                msg = self._next_message()
            except (EOFError, OSError):
                return  # the parent is gone between jobs: nothing moves
            op = msg[0]
            if op == "run":
                self.run(msg[1])
            elif op in ("reset", "rest_rows"):
                self._reply(op, msg[1] if len(msg) > 1 else None)
            elif op == "close":
                return
            else:
                self._send(
                    (
                        "error",
                        exception_payload(
                            DriverStateError(f"unknown request {op!r} to the real-time process")
                        ),
                        None,
                    )
                )

    def close(self) -> None:
        if self.driver is not None:
            with contextlib.suppress(Exception):
                self.driver.close()
        for ring in (self.ring, self.commands, self.replies):
            ring.close()
        if self.beat is not None:
            self.beat.close()


def child_main(
    rig: RigConfig, conn: Connection, names: dict[str, str], options: dict[str, Any]
) -> None:
    """Entry point of the real-time process (spawned by
    :class:`~rigctl.runtime.rtprocess.RealtimeRunner`)."""
    child = _Child(rig, conn, names, options)
    child.install()
    holding = bool(options.get("hold_period_s"))
    try:
        if holding:
            # A held rig is exchanged with from its configuration on: the
            # start-up's pauses (collection, mlockall) come before it, since a
            # rig with a heartbeat would count the frames lost in them.
            gc.collect()
            gc.freeze()
            child.lock_memory()
        try:
            child.open_driver()
        except BaseException as exc:
            child._send(("error", exception_payload(exc), None))
            return
        if holding:
            assert child.driver is not None
            prio = options.get("realtime_priority", 10)
            if prio is not None and child.clock_kind != "virtual":
                # The hold keeps a rig with a heartbeat and frame counters (CAN)
                # read for the service's whole life: pinned and SCHED_FIFO like
                # the loop (where permitted), or a loaded machine's scheduling
                # gaps lose its frames (a socket buffer holds some 50 ms).
                child.scheduling = enter_realtime(int(prio))[2]
            hold = child.hold = RestHold(rig, child.driver)
            hold.rearm()
            child.sink.keep_alive = lambda: hold.driver.exchange(hold._hold_sp)
            child.sink.keep_alive_period_s = float(options["hold_period_s"])
        else:
            # Start-up done (imports, driver, plant): collect once, then freeze
            # what is left so no later collection walks it.
            gc.collect()
            gc.freeze()
            child.lock_memory()
        child._send(
            (
                "ready",
                {
                    "pid": os.getpid(),
                    "memory": child.memory,
                    "clock": child.clock_kind,
                    "scheduling": child.scheduling,
                },
            )
        )
        child.serve()
    finally:
        child.close()
