"""The parent's side of a run in the real-time process: the relay thread
that drains the block ring into the consumers, beats the parent's heartbeat
(:mod:`rigctl.runtime.rtbeat`) and passes an abort requested on the
caller's supervisor on to the child (used by
:class:`rigctl.runtime.rtprocess.RealtimeRunner`)."""

from __future__ import annotations

import dataclasses
import logging
import pickle
import threading
import time
from typing import TYPE_CHECKING, Any, cast

from rigctl.errors import RealtimeProcessError
from rigctl.runtime.blocks import SampleBlock
from rigctl.runtime.shm_ring import BLOCK, FINISH, MESSAGE

if TYPE_CHECKING:
    from collections.abc import Callable

    from rigctl.runtime.blocks import BlockConsumer, RunInfo
    from rigctl.runtime.rtbeat import ParentBeat
    from rigctl.runtime.safety import Supervisor
    from rigctl.runtime.shm_ring import ShmRing
    from rigctl.runtime.trips import TripRecord

__all__ = ["Relay", "requester_details", "start_consumers"]

log = logging.getLogger(__name__)


def requester_details(
    trip: TripRecord | None, abort_source: Supervisor | None
) -> TripRecord | None:
    """The trip with the requester's own ``details`` dict when the abort
    came from ``abort_source``: the requester may complete that dict after
    its request (see :meth:`Supervisor.request_abort
    <rigctl.runtime.safety.Supervisor.request_abort>`), which the copy the
    child got cannot show; in process the trip holds the same dict."""
    pending = None if abort_source is None else abort_source._abort
    if (
        trip is None
        or trip.kind != "abort"
        or pending is None
        or pending[2] is None
        or (trip.message, trip.source) != (f"{pending[0]} (from {pending[1]})", pending[1])
    ):
        return trip
    return dataclasses.replace(trip, details=pending[2])


def start_consumers(consumers: tuple[BlockConsumer, ...], info: RunInfo) -> None:
    """Start every consumer; if one fails, finish those started and raise."""
    started: list[BlockConsumer] = []
    try:
        for c in consumers:
            c.start(info)
            started.append(c)
    except BaseException:
        for c in started:
            c.finish({"error": "run not started: a consumer failed to start"})
        raise


class Relay(threading.Thread):
    """The parent's side of the block ring: hands blocks and events to the
    consumers (whose own queues and threads do the work), and passes an
    abort requested on ``abort_source`` to the child."""

    def __init__(
        self,
        ring: ShmRing,
        *,
        poll_s: float,
        beat: ParentBeat | None,
        abort: Callable[[str, str, dict[str, Any] | None], None],
        info: RunInfo,
        consumers: tuple[BlockConsumer, ...],
        abort_source: Supervisor | None,
    ) -> None:
        super().__init__(name="rigctl-rt-relay", daemon=True)
        self.ring = ring
        self.consumers = consumers
        self.poll_s = poll_s
        self.block = SampleBlock(
            info.block_rows, len(info.channels), len(info.setpoint_channels), info.sample_rate
        )
        self.abort = abort
        self.beat = beat
        self.abort_source = abort_source
        self._abort_sent = abort_source is not None and abort_source.abort_requested
        self._halt = threading.Event()
        self.finished = threading.Event()
        self.last_time_s = 0.0
        self.dropped0 = ring.dropped
        self.blocks = 0

    @property
    def dropped(self) -> int:
        """Blocks the child dropped in this run (the ring was full)."""
        return self.ring.dropped - self.dropped0

    def _drain(self) -> bool:
        """Hand over everything published; True once the run's end was seen."""
        ring, block, consumers = self.ring, self.block, self.consumers
        while True:
            kind, data = ring.pop(block)
            if kind == 0:
                return False
            if kind == BLOCK:
                self.last_time_s = block.start_time + block.n / block.sample_rate
                self.blocks += 1
                for c in consumers:
                    c.offer(block)
            elif kind == MESSAGE:
                event = pickle.loads(cast(bytes, data))  # a MESSAGE carries a payload
                for c in consumers:
                    c.offer_event(event)
            elif kind == FINISH:
                return True

    def _forward_abort(self) -> None:
        src = self.abort_source
        if self._abort_sent or src is None or src._abort is None:
            return
        self._abort_sent = True
        reason, source, details = src._abort
        try:
            self.abort(reason, source, details)
        except RealtimeProcessError:
            log.warning("abort %r could not reach the real-time process", reason)

    def run(self) -> None:
        beat = self.beat
        if beat is not None:
            beat.paused = True  # the reader beats: a parent that stops reading is hung
        try:
            while not self._halt.is_set():
                if beat is not None:
                    beat.beat()
                self._forward_abort()
                if self._drain():
                    self.finished.set()
                    return
                time.sleep(self.poll_s)
            self._drain()  # what a dead child left
        except Exception:  # pragma: no cover - a bug here must not hang run()
            log.exception("real-time relay failed")
            self.finished.set()
        finally:
            if beat is not None:
                beat.paused = False

    def child_died(self, exc: RealtimeProcessError) -> None:
        """Finish the consumers after the child died: an ``error`` event and a
        summary with ``error`` (a recording is closed and readable)."""
        self.stop(wait_for_finish=False)
        consumers = self.consumers
        event = {
            "type": "error",
            "time_s": self.last_time_s,
            "reason": "rt_process_died",
            "message": str(exc),
            "source": "runner",
        }
        for c in consumers:
            c.offer_event(event)
        summary = {
            "error": str(exc),
            "tripped": True,
            "trip": event,
            "dropped_blocks": self.dropped + sum(c.dropped for c in consumers),
        }
        for c in consumers:
            c.finish(summary)

    def finish(self, kind: str, payload: Any, summary: dict[str, Any] | None) -> int:
        """Finish the consumers with the child's summary of a run that ended
        (``kind`` ``"result"`` or ``"error"``); the blocks dropped in all."""
        self.stop(wait_for_finish=True)
        consumers = self.consumers
        dropped = self.dropped + sum(c.dropped for c in consumers)
        summary = {**(summary or {"error": "loop failed"}), "dropped_blocks": dropped}
        if kind == "result" and summary.get("trip") is not None:
            trip = requester_details(payload.trip, self.abort_source)
            summary["trip"] = None if trip is None else trip.to_event()
        for c in consumers:
            c.finish(summary)
        return dropped

    def stop(self, wait_for_finish: bool) -> None:
        if wait_for_finish:
            # The child sent its result after the finish mark: it is there or coming.
            self.finished.wait(5.0)
        self._halt.set()
        self.join()
