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
writes its journal (if asked) and exits.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import gc
import os
import pickle
import signal
import threading
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from drivers.base import State, create_driver
from rigctl.errors import CapabilityError, DriverStateError, RigctlError
from rigctl.runtime.blocks import BlockConsumer, RunInfo, SampleBlock
from rigctl.runtime.clock import clock_for
from rigctl.runtime.loop import DriveLoop
from rigctl.runtime.safety import Supervisor
from rigctl.runtime.shm_ring import ShmRing

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

    from drivers.base import RigDriver
    from rigctl.config import RigConfig

__all__ = ["RingSink", "child_main", "exception_payload", "rebuild_exception"]

#: Signal that announces a command in the command ring.
COMMAND_SIGNAL = signal.SIGUSR1
#: Signal the kernel sends when the parent dies (PR_SET_PDEATHSIG).
PARENT_DEATH_SIGNAL = signal.SIGUSR2
#: How long the end of a run waits for room in a full ring (s): the parent
#: drains it within milliseconds unless it is gone.
FINISH_WAIT_S = 10.0
_PR_SET_PDEATHSIG = 1
_MCL_CURRENT, _MCL_FUTURE = 1, 2


def exception_payload(exc: BaseException) -> tuple[str, str, tuple, dict, str]:
    """What it takes to raise ``exc`` again in another process: class, args,
    attributes and the traceback text (any exception class, whatever its
    ``__init__`` takes)."""
    state: dict[str, Any] = {}
    for k, v in getattr(exc, "__dict__", {}).items():
        try:
            pickle.dumps(v)
        except Exception:
            continue
        state[k] = v
    args = exc.args
    try:
        pickle.dumps(args)
    except Exception:
        args = tuple(str(a) for a in args)
    tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return type(exc).__module__, type(exc).__qualname__, args, state, tb


def rebuild_exception(payload: tuple[str, str, tuple, dict, str]) -> BaseException:
    """The exception of :func:`exception_payload`, of the same class where it
    can be imported (else a :class:`RigctlError` naming it), with the child's
    traceback as a note."""
    import importlib

    module, qualname, args, state, tb = payload
    cls: Any = None
    with contextlib.suppress(Exception):
        cls = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
    if isinstance(cls, type) and issubclass(cls, BaseException):
        exc = cls.__new__(cls)
        exc.args = args
        with contextlib.suppress(Exception):
            exc.__dict__.update(state)
    else:
        exc = RigctlError(f"{module}.{qualname}: {args[0] if args else ''}")
    exc.add_note(f"raised in the real-time process:\n{tb}")
    return exc


class RingSink(BlockConsumer):
    """The child's one consumer: copies blocks and events into the ring.

    No worker thread: :meth:`offer` copies a block straight into a ring slot
    (or drops and counts it when the parent has not freed one) and never
    waits. Events are never dropped: one that finds the ring full waits in
    a short list and goes before the next block (which is dropped while an
    event still waits, to keep the order). At every block it also checks that
    the parent is alive (see the module notes).

    Parameters
    ----------
    ring : ShmRing
        The producer side of the block ring.
    conn : Connection
        The control pipe: :meth:`start` sends the run's :class:`RunInfo` and
        waits for the parent to have started its consumers (before the
        motion schedule starts, as the loop starts its own consumers).
    on_parent_gone : callable
        Called once, from :meth:`offer`, when the parent is gone.
    """

    name = "rt-ring"

    def __init__(
        self, ring: ShmRing, conn: Connection, parent_pid: int, on_parent_gone: Any
    ) -> None:
        super().__init__(capacity=1)
        self.ring = ring
        self.conn = conn
        self.parent_pid = parent_pid
        self.on_parent_gone = on_parent_gone
        self._events: collections.deque[bytes] = collections.deque()
        self._dropped0 = 0
        self.blocks = 0
        self.last_setpoint = np.full(ring.n_actuators, np.nan)
        self.last_values = np.full(ring.n_channels, np.nan)
        #: The run's summary, as the loop gave it to :meth:`finish`.
        self.summary: dict[str, Any] | None = None

    def parent_alive(self) -> bool:
        return os.getppid() == self.parent_pid

    def start(self, info: RunInfo) -> None:
        self._events.clear()
        self.summary = None
        self._dropped0 = self.ring.dropped
        self.dropped = self.blocks = 0
        self.last_setpoint[:] = np.nan
        self.last_values[:] = np.nan
        self.conn.send(("start", info))
        try:
            reply = self.conn.recv()
        except (EOFError, OSError) as exc:
            raise RigctlError("the parent process went away before the run started") from exc
        if reply[0] != "started":
            raise RigctlError(f"the parent's consumers did not start: {reply[1]}")

    def _push_events(self) -> bool:
        events, push = self._events, self.ring.push_message
        while events:
            if not push(events[0]):
                return False
            events.popleft()
        return True

    def offer(self, block: SampleBlock) -> bool:
        if os.getppid() != self.parent_pid:
            self.on_parent_gone()
        n = block.n
        if n:
            self.last_setpoint[:] = block._setpoints[n - 1]
            self.last_values[:] = block._values[n - 1]
        if self._events and not self._push_events():
            self.ring._hdr[9] += 1  # counted with the ring's own drops
            ok = False
        else:
            ok = self.ring.push_block(block)
        self.blocks += ok
        self.dropped = self.ring.dropped - self._dropped0
        return ok

    def offer_event(self, event: dict[str, Any]) -> None:
        data = pickle.dumps(event, protocol=pickle.HIGHEST_PROTOCOL)
        if len(data) > self.ring.payload_bytes:
            short = {k: event.get(k) for k in ("type", "time_s", "reason", "message", "source")}
            short["truncated"] = True
            data = pickle.dumps(short, protocol=pickle.HIGHEST_PROTOCOL)
        self._events.append(data)
        self._push_events()

    def finish(self, summary: dict[str, Any]) -> None:
        self.summary = summary
        # Not real time any more: wait (briefly) for room for what is left.
        deadline = time.monotonic() + FINISH_WAIT_S
        while not (self._push_events() and self.ring.push_finish()):
            if time.monotonic() > deadline or not self.parent_alive():
                break
            time.sleep(0.001)
        self.dropped = self.ring.dropped - self._dropped0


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
        self.sink = RingSink(self.ring, conn, self.parent_pid, self._parent_gone)
        self.driver: RigDriver | None = None
        self.clock_kind = ""
        self.running = False
        self._in_handler = False
        self._again = False
        self._no_block = SampleBlock(0, 0, 0, 1.0)  # commands carry no block
        self.memory = "memory not locked"

    # -- signals (run in the main thread, between bytecodes) ----------------------

    def _parent_gone(self) -> None:
        self.supervisor.request_abort("the parent process is gone", "parent")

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
        try:
            result = loop.run(job["drive"], join=job.get("join"))
        except BaseException as exc:
            self._journal(self.sink.summary, error=exc)
            self._send(("error", exception_payload(exc), self.sink.summary))
            return
        finally:
            self.running = False
            if self.supervisor.abort_requested:
                # The abort was this run's: a later job starts clean (an abort
                # that arrives between jobs still stops the next one).
                self.supervisor.clear_abort()
            gc.collect()  # between jobs, not during one
        self._journal(self.sink.summary)
        self._send(("result", result, self.sink.summary))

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

    def serve(self) -> None:
        conn = self.conn
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return  # the parent is gone between jobs: nothing moves
            op = msg[0]
            if op == "run":
                self.run(msg[1])
            elif op == "reset":
                try:
                    assert self.driver is not None
                    if self.driver.state is not State.INACTIVE:
                        self.driver.reset()
                    self._send(("ok", self.driver.state.name))
                except Exception as exc:
                    self._send(("error", exception_payload(exc), None))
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


def child_main(
    rig: RigConfig, conn: Connection, names: dict[str, str], options: dict[str, Any]
) -> None:
    """Entry point of the real-time process (spawned by
    :class:`~rigctl.runtime.rtprocess.RealtimeRunner`)."""
    child = _Child(rig, conn, names, options)
    child.install()
    try:
        try:
            child.open_driver()
        except BaseException as exc:
            child._send(("error", exception_payload(exc), None))
            return
        # Start-up done (imports, driver, plant): collect once, then freeze
        # what is left so no later collection walks it.
        gc.collect()
        gc.freeze()
        child.lock_memory()
        child._send(
            ("ready", {"pid": os.getpid(), "memory": child.memory, "clock": child.clock_kind})
        )
        child.serve()
    finally:
        child.close()
