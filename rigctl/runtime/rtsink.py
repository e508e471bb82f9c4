"""The real-time process's one consumer: :class:`RingSink` copies the loop's
blocks and events into the shared-memory block ring
(:class:`~rigctl.runtime.shm_ring.ShmRing`) and starts no thread."""

from __future__ import annotations

import collections
import os
import pickle
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import RigctlError
from rigctl.runtime.blocks import BlockConsumer

if TYPE_CHECKING:
    from multiprocessing.connection import Connection

    from rigctl.runtime.blocks import RunInfo, SampleBlock
    from rigctl.runtime.shm_ring import ShmRing

__all__ = ["FINISH_WAIT_S", "RingSink"]

#: How long the end of a run waits for room in a full ring (s): the parent
#: drains it within milliseconds unless it is gone.
FINISH_WAIT_S = 10.0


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
        Called from :meth:`offer` when the parent is gone.
    watch : callable, optional
        Called at every block (the parent's heartbeat check).

    Attributes
    ----------
    keep_alive : callable or None
        Called every ``keep_alive_period_s`` while :meth:`start` waits for
        the parent (one exchange with the driver, still INACTIVE): a rig with
        a heartbeat and frame counters (CAN) must not go unread while the
        parent opens its recording, or cycle 0 finds frames lost.
    """

    name = "rt-ring"

    def __init__(
        self,
        ring: ShmRing,
        conn: Connection,
        parent_pid: int,
        on_parent_gone: Any,
        watch: Any = None,
    ) -> None:
        super().__init__(capacity=1)
        self.ring = ring
        self.conn = conn
        self.parent_pid = parent_pid
        self.on_parent_gone = on_parent_gone
        self.watch = watch
        self.keep_alive: Any = None
        self.keep_alive_period_s = 0.01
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
            if self.keep_alive is not None:
                while not self.conn.poll(self.keep_alive_period_s):
                    self.keep_alive()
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
        if self.watch is not None:
            self.watch()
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
