"""The real-time loop in a process of its own: :class:`RealtimeRunner`.

In one process the loop shares the interpreter's GIL with the recorder, the
Zenoh publisher and the displays, and any of them can hold it for tens of
ms past a deadline. The runner moves the real-time part (driver exchange,
supervisor, setpoint stream, and optionally the supervised hold at rest
between runs) to a child process that does nothing else
(:mod:`rigctl.runtime.rtchild`) and keeps the consumers in the calling
process (:mod:`rigctl.runtime.rtrelay`)::

    child (real time)                         parent (this object)
    DriveLoop -> RingSink --block ring-->  relay thread -> BlockConsumers
    Supervisor <- SIGUSR1 <--command ring-- abort(), status()
               --reply ring-->               status()
               --control pipe (not RT)-->    run info, LoopResult, errors
               <--beat (shm)--               relay / beater thread

The rings are :class:`rigctl.runtime.shm_ring.ShmRing` segments (one
producer, one consumer, lock-free); a full block ring drops blocks on the
child's side and counts them, it never makes the loop wait. The child is
started with ``spawn`` (or ``forkserver``), never ``fork``: a forked copy
of a process with a Zenoh session or recorder threads inherits their locks
in whatever state they were, without the threads that would release them.

A long-running service keeps one runner, and so one open rig
(``docs/architecture.md``, "The process split", shows its use).

Failures: a child that dies makes :meth:`RealtimeRunner.run` finish the
consumers with an error (a recording is closed and readable) and raise
:class:`~rigctl.errors.RealtimeProcessError` (a CAN rig's own heartbeat
timeout holds it); a parent that dies, or hangs (no beat for
``parent_timeout_s``, :mod:`rigctl.runtime.rtbeat`), makes the child abort
the run with the ramp home (source ``"parent"``); an error in the child is
raised again here with its class and message.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import multiprocessing as mp
import os
import pickle
import threading
import time
from multiprocessing.connection import wait as mp_wait
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, cast

import numpy as np

from rigctl.errors import InputError, RealtimeProcessError
from rigctl.runtime.blocks import SampleBlock
from rigctl.runtime.rtbeat import ParentBeat
from rigctl.runtime.rtchild import COMMAND_SIGNAL, child_main
from rigctl.runtime.rterrors import rebuild_exception
from rigctl.runtime.rtrelay import Relay, requester_details, start_consumers
from rigctl.runtime.shm_ring import MESSAGE, ShmRing

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rigctl.config import RigConfig
    from rigctl.runtime.blocks import BlockConsumer, RunInfo
    from rigctl.runtime.clock import Clock
    from rigctl.runtime.results import LoopResult
    from rigctl.runtime.safety import Supervisor

__all__ = ["PROCESS_MODES", "RealtimeRunner"]

log = logging.getLogger(__name__)

#: play_drive's ``process`` choices.
PROCESS_MODES = ("separate", "inline")
#: Start methods that do not copy the parent's threads' locks (see module notes).
START_METHODS = ("spawn", "forkserver")
#: Longest wait for the child to import, create and configure its driver (s).
START_TIMEOUT_S = 60.0


class RealtimeRunner:
    """Runs drives through :class:`~rigctl.runtime.loop.DriveLoop` in a child process.

    Parameters
    ----------
    rig : RigConfig
        The child creates and configures the driver from ``rig.driver``
        (:meth:`start`) and keeps it across runs, INACTIVE between them (in
        FAULT after a trip: :meth:`reset`).
    clock : {"virtual", "realtime"} or Clock, optional
        As :func:`rigctl.runtime.clock.clock_for`, evaluated in the child.
    start_method : {"spawn", "forkserver"}
    ring_slots : int, optional
        Blocks the ring holds (default ``rig.recording.queue_blocks``): the
        parent may fall this many blocks behind before blocks are dropped.
    realtime_priority : int or None
        SCHED_FIFO priority of the loop (None: do not ask).
    lock_memory : bool
        ``mlockall`` in the child where permitted.
    journal : path, optional
        The child writes each run's summary, last setpoint and last reading
        there (JSON): the record of a run whose parent is gone.
    poll_s : float
        Sleep of the parent's relay thread when the ring is empty (s).
    hold_period_s : float, optional
        Between runs the child holds the rig supervised at rest, a frame every
        ``hold_period_s`` (:class:`~rigctl.runtime.resthold.RestHold`; see
        :meth:`status`, :meth:`rest_rows`). None: the driver just waits.
    parent_timeout_s : float, "rig" or None
        A parent that has not beaten (:mod:`rigctl.runtime.rtbeat`) for this
        long (s) is hung: the child aborts a running drive with the ramp home
        (source ``"parent"``) and, with a hold, holds. "rig" (default): the
        rig config's ``service.parent_timeout_s``. None: not watched.
    """

    def __init__(
        self,
        rig: RigConfig,
        *,
        clock: str | Clock | None = None,
        start_method: str = "spawn",
        ring_slots: int | None = None,
        realtime_priority: int | None = 10,
        lock_memory: bool = True,
        journal: str | Path | None = None,
        poll_s: float = 0.001,
        hold_period_s: float | None = None,
        parent_timeout_s: float | Literal["rig"] | None = "rig",
    ) -> None:
        if start_method not in START_METHODS:
            raise InputError(
                f"start_method must be one of {', '.join(START_METHODS)} "
                f"(fork would copy other threads' locks), got {start_method!r}"
            )
        self.rig = rig
        self.clock = clock
        self.start_method = start_method
        self.ring_slots = int(ring_slots or rig.recording.queue_blocks)
        self.realtime_priority = realtime_priority
        self.lock_memory = lock_memory
        self.journal = None if journal is None else str(journal)
        self.poll_s = float(poll_s)
        self.hold_period_s = hold_period_s
        self.parent_timeout_s = (
            rig.service.parent_timeout_s if parent_timeout_s == "rig" else parent_timeout_s
        )
        self.beat: ParentBeat | None = None
        self._process: Any = None
        self._conn: Any = None
        self._rings: dict[str, ShmRing] = {}
        self._cmd_lock = threading.Lock()
        self._status_lock = threading.Lock()
        self._ids = itertools.count(1)
        self._running = False
        #: What the child reported when it was ready (pid, memory locking).
        self.child_info: dict[str, Any] = {}

    # -- life cycle -----------------------------------------------------------------

    @property
    def pid(self) -> int | None:
        """The real-time process's pid (None before :meth:`start`)."""
        return None if self._process is None else self._process.pid

    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    def start(self) -> None:
        """Start the child: it imports rigctl, creates and configures the driver
        (nothing when it runs; a new child after one that died).

        Raises
        ------
        Exception
            The child's error (e.g. :class:`~rigctl.errors.ConfigError`,
            :class:`~rigctl.errors.CapabilityError`), raised again here.
        RealtimeProcessError
            The child died or did not get ready within :data:`START_TIMEOUT_S`.
        """
        if self._process is not None:
            if self._process.is_alive():
                return
            log.warning(
                "real-time process %d had died (exit code %s); starting a new one",
                self._process.pid,
                self._process.exitcode,
            )
            self._teardown()
        rig = self.rig
        rows = max(1, round(rig.monitoring.block_period_s * rig.sample_rate_hz))
        try:
            self._rings = {
                "blocks": ShmRing.create(
                    self.ring_slots, rows, len(rig.channels), len(rig.actuators)
                ),
                "commands": ShmRing.create(16, 0, 0, 0, message_bytes=4096),
                "replies": ShmRing.create(16, 0, 0, 0, message_bytes=4096),
            }
            self.beat = ParentBeat.create()
            # typeshed's BaseContext lacks Process; every concrete context has it
            ctx: Any = mp.get_context(self.start_method)
            parent_conn, child_conn = ctx.Pipe(duplex=True)
            options = {
                "parent_pid": os.getpid(),
                "clock": self.clock,
                "realtime_priority": self.realtime_priority,
                "lock_memory": self.lock_memory,
                "journal": self.journal,
                "hold_period_s": self.hold_period_s,
                "parent_timeout_s": self.parent_timeout_s,
            }
            names = {k: r.name for k, r in self._rings.items()}
            names["beat"] = self.beat.name
            proc = ctx.Process(
                target=child_main,
                args=(rig, child_conn, names, options),
                name="rigctl-rt",
                daemon=False,
            )
            proc.start()
            child_conn.close()
            self._process, self._conn = proc, parent_conn
            msg = self._recv(START_TIMEOUT_S, "starting")
        except BaseException:
            self._teardown()
            raise
        if msg[0] == "error":
            self._teardown()
            raise rebuild_exception(msg[1])
        self.child_info = dict(msg[1])
        if self.parent_timeout_s:
            # five beats a timeout: one late beat is never a hang
            self.beat.start_beating(max(0.005, self.parent_timeout_s / 5))
        log.info("real-time process %d ready (%s)", proc.pid, self.child_info.get("memory"))

    def close(self) -> None:
        """Ask the child to close the driver and exit; free the rings."""
        if self._process is None:
            return
        with contextlib.suppress(OSError, BrokenPipeError):
            self._conn.send(("close",))
        self._process.join(10.0)
        if self._process.is_alive():  # pragma: no cover - a child that hangs on close
            log.warning("real-time process %d did not exit; killing it", self._process.pid)
            self._process.kill()  # SIGTERM would only ask it for an abort
            self._process.join(5.0)
        self._teardown()

    def _teardown(self) -> None:
        if self._conn is not None:
            self._conn.close()
        self._conn = None
        if self._process is not None and not self._process.is_alive():
            self._process.join()
        self._process = None
        for ring in self._rings.values():
            ring.close()
        self._rings = {}
        if self.beat is not None:
            self.beat.close()
            self.beat = None

    def __enter__(self) -> RealtimeRunner:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _dead_error(self, when: str) -> RealtimeProcessError:
        proc = self._process
        code = proc.exitcode if proc is not None else None
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        return RealtimeProcessError(
            f"the real-time process (pid {self.pid}) died {when} ({how}); the rig is no "
            f"longer commanded (a rig with a heartbeat timeout holds itself)"
        )

    def _recv(self, timeout_s: float | None, when: str) -> tuple:
        """The next control message, or the child's death as an error."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            ready = mp_wait([self._conn, self._process.sentinel], timeout=left)
            if self._conn in ready:
                try:
                    return self._conn.recv()
                except (EOFError, OSError):
                    pass
            if ready:
                self._process.join(1.0)
                raise self._dead_error(when)
            if deadline is not None and time.monotonic() >= deadline:
                raise RealtimeProcessError(
                    f"the real-time process (pid {self.pid}) did not answer within "
                    f"{timeout_s:g} s while {when}"
                )

    # -- commands (any thread) ------------------------------------------------------

    def _command(self, cmd: dict[str, Any]) -> None:
        data = pickle.dumps(cmd, protocol=pickle.HIGHEST_PROTOCOL)
        with self._cmd_lock:
            ring = self._rings.get("commands")
            if ring is None or not self.alive():
                raise RealtimeProcessError("the real-time process is not running")
            deadline = time.monotonic() + 1.0
            while not ring.push_message(data):  # 16 slots: full only if the child is stuck
                if time.monotonic() > deadline:
                    raise RealtimeProcessError(
                        f"the real-time process (pid {self.pid}) takes no commands"
                    )
                time.sleep(0.001)
            os.kill(self._process.pid, COMMAND_SIGNAL)

    def abort(
        self,
        reason: str = "operator abort",
        source: str = "operator",
        details: dict[str, Any] | None = None,
    ) -> None:
        """Stop the running drive with the supervisor's ramp to home.

        Thread-safe (not from a signal handler: pass a supervisor as
        ``abort_source`` to :meth:`run` for that). The child applies it within
        one cycle of receiving it; between runs it stops the next run before
        motion, as :meth:`Supervisor.request_abort
        <rigctl.runtime.safety.Supervisor.request_abort>` does in process.
        """
        self._command(
            {
                "op": "abort",
                "reason": str(reason),
                "source": str(source),
                "details": None if details is None else dict(details),
            }
        )

    def status(self, timeout_s: float = 1.0) -> dict[str, Any]:
        """The child's state, answered from its signal handler.

        Returns
        -------
        dict
            ``pid``, ``threads`` (Python threads in the child: 1), ``running``,
            ``driver_state``, ``abort_requested``, ``blocks_published``,
            ``dropped_blocks``, ``gc_frozen`` (objects frozen), ``memory``.
        """
        with self._status_lock:  # one consumer of the reply ring at a time
            return self._status(timeout_s)

    def _status(self, timeout_s: float) -> dict[str, Any]:
        ident = next(self._ids)
        replies = self._rings["replies"]
        self._command({"op": "status", "id": ident})
        deadline = time.monotonic() + timeout_s
        scratch = SampleBlock(0, 0, 0, 1.0)
        while time.monotonic() < deadline:
            kind, data = replies.pop(scratch)
            if kind == MESSAGE:
                reply = pickle.loads(cast(bytes, data))  # a MESSAGE carries a payload
                if reply.get("id") == ident:
                    reply.pop("id")
                    return reply
                continue
            time.sleep(0.001)
        raise RealtimeProcessError(
            f"the real-time process (pid {self.pid}) did not answer a "
            f"status request within {timeout_s:g} s"
        )

    def reset(self) -> str:
        """``reset()`` the child's driver after a trip; returns its state name."""
        self.start()
        self._conn.send(("reset",))
        msg = self._recv(30.0, "resetting the driver")
        if msg[0] == "error":
            raise rebuild_exception(msg[1])
        return str(msg[1])

    def rest_rows(self, frames: int, timeout_s: float = 600.0) -> np.ndarray:
        """``frames`` supervised hold cycles at rest in the child (with
        ``hold_period_s``): every channel's readings, shape (frames,
        n_channels); :class:`~rigctl.errors.SafetyError` if the hold trips."""
        self.start()
        self._conn.send(("rest_rows", int(frames)))
        msg = self._recv(timeout_s, "reading at rest")
        if msg[0] == "error":
            raise rebuild_exception(msg[1])
        return np.asarray(msg[1])

    # -- a run ----------------------------------------------------------------------

    def run(
        self,
        drive: np.ndarray,
        consumers: Sequence[BlockConsumer] = (),
        *,
        join: str | None = None,
        metadata: dict[str, Any] | None = None,
        abort_source: Supervisor | None = None,
    ) -> LoopResult:
        """Play ``drive`` in the child; feed the blocks to ``consumers`` here.

        Parameters
        ----------
        drive : numpy.ndarray, shape (n_samples, n_actuators)
            Setpoints (m), as :meth:`DriveLoop.run <rigctl.runtime.loop.DriveLoop.run>`
            takes them (it checks them again in the child).
        consumers : sequence of BlockConsumer
            Started when the child has passed its pre-motion checks and
            before its motion schedule starts, given every block and event
            in order, finished with the run summary (as in process; its
            ``dropped_blocks`` counts the ring's drops and theirs).
        join : {"refuse", "ramp"}, optional
        metadata : dict, optional
            For the consumers' :class:`RunInfo`.
        abort_source : Supervisor, optional
            An abort requested on it (a signal handler, a remote abort) is
            passed on to the child; one pending before the run stops it
            before motion.

        Returns
        -------
        LoopResult
            The child's, with ``dropped_blocks`` and ``consumer_errors``
            covering the consumers here.

        Raises
        ------
        RealtimeProcessError
            The child died (the consumers are finished with an error first).
        Exception
            What the loop raised in the child (DriveLimitError, SafetyError...).
        """
        if self._running:
            raise RealtimeProcessError("this runner is already playing a drive")
        self.start()
        consumers = tuple(consumers)
        job = {
            "drive": np.ascontiguousarray(drive, dtype=np.float64),
            "join": join,
            "metadata": dict(metadata or {}),
            "abort": (
                None if abort_source is None or abort_source._abort is None else abort_source._abort
            ),
        }
        self._running = True
        try:
            return self._run(job, consumers, abort_source)
        finally:
            self._running = False

    def _run(
        self,
        job: dict[str, Any],
        consumers: tuple[BlockConsumer, ...],
        abort_source: Supervisor | None,
    ) -> LoopResult:
        with contextlib.suppress(OSError):  # a child that died just now: _recv says so
            self._conn.send(("run", job))
        msg = self._recv(None, "checking the drive")
        if msg[0] != "start":
            if msg[0] == "error":
                raise rebuild_exception(msg[1])
            raise RealtimeProcessError(f"unexpected message {msg[0]!r} from the real-time process")
        info: RunInfo = dataclasses.replace(msg[1], worker_priority=None)
        try:
            start_consumers(consumers, info)
        except BaseException as exc:
            with contextlib.suppress(OSError):
                self._conn.send(("start_failed", f"{type(exc).__name__}: {exc}"))
            with contextlib.suppress(RealtimeProcessError):
                self._recv(30.0, "refusing the run")  # the child's error, expected
            raise
        ring, beat = self._rings["blocks"], self.beat
        relay = Relay(ring, poll_s=self.poll_s, beat=beat, abort=self.abort, info=info,
                      consumers=consumers, abort_source=abort_source)  # fmt: skip
        relay.start()
        self._conn.send(("started", None))
        try:
            msg = self._recv(None, "playing a drive")
        except RealtimeProcessError as exc:
            relay.child_died(exc)  # the consumers are finished with the error
            self._teardown()  # the next run starts a new child
            raise
        kind, payload, summary = msg
        dropped = relay.finish(kind, payload, summary)
        if kind == "error":
            raise rebuild_exception(payload)
        result: LoopResult = payload
        errors = {**result.consumer_errors, **{c.name: repr(c.error) for c in consumers if c.error}}
        return dataclasses.replace(
            result,
            dropped_blocks=dropped,
            consumer_errors=errors,
            trip=requester_details(result.trip, abort_source),
        )
