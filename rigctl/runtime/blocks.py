"""Sample blocks and their non-real-time consumers.

Every ``block_period_s`` the drive loop calls :meth:`BlockConsumer.offer`,
which copies the block into one of the consumer's preallocated slots and
appends it to a deque (atomic, lock-free under the GIL) or, when the queue is
full, drops it and counts the drop: the loop never waits. The consumer's
worker thread polls the deque and calls :meth:`BlockConsumer.handle_block`
and :meth:`BlockConsumer.handle_event`. Re-exported by :mod:`rigctl.runtime.loop`.
"""

from __future__ import annotations

import collections
import contextlib
import os
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import Status

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rigctl.signals import Channel

__all__ = ["BlockConsumer", "RunInfo", "SampleBlock"]


class SampleBlock:
    """A block of consecutive cycles, all of one phase.

    Attributes
    ----------
    seq : int
        Block number in the run (0, 1, ...), gaps mean nothing (drops are
        per consumer and counted there).
    start_time : float
        Run time of the first row (s); row ``i`` is at ``start_time + i / sample_rate``.
    sample_rate : float
        Hz.
    values : numpy.ndarray, shape (n, n_channels)
        Measurements in the rig's channel order (a view into a reused slot:
        copy what you keep beyond ``handle_block``).
    setpoints : numpy.ndarray, shape (n, n_actuators)
        Setpoints sent (m).
    status : int
        OR of the frames' :class:`~drivers.base.Status` words.
    phase : str
        ``"ramp_in"``, ``"drive"``, ``"ramp_out"`` or ``"trip_ramp"``.
    """

    __slots__ = (
        "_setpoints",
        "_values",
        "n",
        "phase",
        "sample_rate",
        "seq",
        "start_time",
        "status",
    )

    def __init__(self, rows: int, n_channels: int, n_actuators: int, sample_rate: float) -> None:
        self._values = np.zeros((rows, n_channels))
        self._setpoints = np.zeros((rows, n_actuators))
        self.n = 0
        self.seq = 0
        self.start_time = 0.0
        self.sample_rate = float(sample_rate)
        self.status = 0
        self.phase = "ramp_in"

    @property
    def values(self) -> np.ndarray:
        return self._values[: self.n]

    @property
    def setpoints(self) -> np.ndarray:
        return self._setpoints[: self.n]

    def hand_over(self, consumers: Sequence[BlockConsumer]) -> None:
        """Offer the rows so far to every consumer (when there are any) and
        start the next block: ``seq`` counts on, ``n`` and ``status`` reset."""
        if self.n:
            for c in consumers:
                c.offer(self)
            self.seq += 1
        self.n = 0
        self.status = 0

    def append_rows(
        self,
        values: np.ndarray,
        setpoints: np.ndarray,
        statuses: np.ndarray,
        cycle: int,
        consumers: Sequence[BlockConsumer],
    ) -> None:
        """Append a speculative block's cycles (from ``cycle`` on) and hand
        full blocks to the consumers where the per-cycle path would."""
        rows, m, i = self._values.shape[0], values.shape[0], 0
        period = 1.0 / self.sample_rate  # the loop's period, the same float
        while i < m:
            n0 = self.n
            r = min(rows - n0, m - i)
            self._values[n0 : n0 + r] = values[i : i + r]
            self._setpoints[n0 : n0 + r] = setpoints[i : i + r]
            self.status |= Status(int(np.bitwise_or.reduce(statuses[i : i + r])))
            self.n = n0 + r
            i += r
            if self.n == rows:
                self.hand_over(consumers)
                self.start_time = (cycle + i) * period

    def copy_from(self, other: SampleBlock) -> None:
        n = other.n
        np.copyto(self._values[:n], other._values[:n])
        np.copyto(self._setpoints[:n], other._setpoints[:n])
        self.n = n
        self.seq = other.seq
        self.start_time = other.start_time
        self.sample_rate = other.sample_rate
        self.status = other.status
        self.phase = other.phase


@dataclass(frozen=True)
class RunInfo:
    """What a consumer learns before the first block of a run."""

    rig_name: str
    sample_rate: float
    channels: tuple[Channel, ...]
    setpoint_channels: tuple[Channel, ...]
    block_rows: int
    metadata: dict[str, Any] = field(default_factory=dict)
    #: SCHED_FIFO priority for the worker threads (None: normal scheduling).
    #: A worker that holds the GIL while the OS runs something else stalls
    #: the real-time loop (the GIL has no priority inheritance), so with a
    #: real-time loop the workers get a real-time priority just below it;
    #: they sleep almost all the time.
    worker_priority: int | None = None


class BlockConsumer:
    """Non-real-time receiver of sample blocks and events.

    Subclasses override :meth:`handle_block`, :meth:`handle_event` and
    optionally :meth:`on_start` / :meth:`on_finish`; the handlers run in the
    consumer's worker thread, ``on_start``/``on_finish`` in the thread that
    runs the loop, before the first and after the last block.

    Parameters
    ----------
    capacity : int
        Blocks that may wait in the queue; more are dropped (and counted).
    poll_s : float
        Sleep of the idle worker (s). Polling keeps the loop's side free of
        locks and condition variables.
    """

    name = "consumer"

    def __init__(self, capacity: int = 256, poll_s: float = 0.005) -> None:
        if capacity < 1:
            raise ValueError(f"consumer capacity must be >= 1 block, got {capacity}")
        self.capacity = int(capacity)
        self.poll_s = float(poll_s)
        self.dropped = 0
        self.delivered = 0
        self.error: BaseException | None = None
        self._queue: collections.deque[Any] = collections.deque()
        self._slots: list[SampleBlock] = []
        self._write = 0
        self._stopping = False
        self._thread: threading.Thread | None = None
        self._priority: int | None = None

    # -- called by the loop ----------------------------------------------------------

    def start(self, info: RunInfo) -> None:
        """Preallocate the slots and start the worker (before the first cycle)."""
        # capacity queued + 1 in hand + 1 being written: a slot is never
        # overwritten while the worker may still read it.
        self._slots = [
            SampleBlock(
                info.block_rows, len(info.channels), len(info.setpoint_channels), info.sample_rate
            )
            for _ in range(self.capacity + 2)
        ]
        self._write = 0
        self.dropped = self.delivered = 0
        self._stopping = False
        self._queue.clear()
        self._priority = info.worker_priority
        self.on_start(info)
        self._thread = threading.Thread(target=self._work, name=f"rigctl-{self.name}", daemon=True)
        self._thread.start()

    def offer(self, block: SampleBlock) -> bool:
        """Queue a copy of ``block``; never blocks. Called in the real-time loop.

        Returns
        -------
        bool
            False when the queue was full and the block was dropped.
        """
        if len(self._queue) >= self.capacity:
            self.dropped += 1
            return False
        slot = self._slots[self._write]
        slot.copy_from(block)
        self._write = (self._write + 1) % len(self._slots)
        self._queue.append(slot)
        return True

    def offer_event(self, event: dict[str, Any]) -> None:
        """Queue an event (events are rare and never dropped)."""
        self._queue.append(event)

    def finish(self, summary: dict[str, Any]) -> None:
        """Drain the queue, stop the worker, then call :meth:`on_finish`."""
        self._stopping = True
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        self.on_finish(summary)

    def _work(self) -> None:
        if self._priority is not None:
            with contextlib.suppress(AttributeError, OSError):
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self._priority))
        queue = self._queue
        while True:
            try:
                item = queue.popleft()
            except IndexError:
                if self._stopping:
                    return
                if self.error is None:
                    try:
                        self.on_idle()
                    except Exception as exc:
                        self.error = exc
                time.sleep(self.poll_s)
                continue
            if self.error is not None:
                continue  # a failed consumer keeps draining so the loop is never held up
            try:
                if isinstance(item, dict):
                    self.handle_event(item)
                else:
                    self.handle_block(item)
                    self.delivered += 1
            except Exception as exc:
                self.error = exc

    # -- hooks -----------------------------------------------------------------------

    def on_start(self, info: RunInfo) -> None:
        """Prepare for a run (open files, sessions)."""

    def handle_block(self, block: SampleBlock) -> None:
        """Process one block (worker thread)."""

    def handle_event(self, event: dict[str, Any]) -> None:
        """Process one event dict (``"type"``, ``"time_s"``, ``"reason"``...; worker thread)."""

    def on_idle(self) -> None:
        """Called by the worker when its queue is empty (e.g. to flush by wall time)."""

    def on_finish(self, summary: dict[str, Any]) -> None:
        """Finish a run (close files); ``summary`` is the run summary."""
