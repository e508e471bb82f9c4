"""The rig side of live monitoring: a Zenoh session that publishes state,
sample blocks, iteration metrics and events, answers the ``info`` query and
listens for remote aborts.

:class:`Monitor` owns the session. Its :attr:`Monitor.consumer` is a
:class:`~rigctl.runtime.loop.BlockConsumer` for :func:`rigctl.runtime.play.play_drive`: the
loop only copies each block into the consumer's queue (plus one
``time.time()`` stamp), and the consumer's worker thread encodes and puts it.
A slow network therefore fills that queue and loses whole blocks, counted in
``consumer.dropped``; it never delays a cycle.

Remote abort: any message on ``<prefix>/cmd/abort`` calls
:meth:`rigctl.runtime.safety.Supervisor.request_abort` of the attached supervisor
(the controlled ramp to home) at once, with the fixed reason
:data:`ABORT_REASON` and source ``"zenoh"``; only then is the message read
(:mod:`rigctl.monitoring.abort`, bounded and unable to raise) and the sender's
claim, the authenticated identity and any parse error written into the
abort's ``details``. There is no command that starts motion.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from rigctl import __version__
from rigctl.monitoring.abort import describe_abort_request
from rigctl.monitoring.payload import (
    EVENT_FORMAT,
    ITERATION_FORMAT,
    STATE_FORMAT,
    SampleHeader,
    encode_json,
    encode_samples,
    rig_info,
)
from rigctl.monitoring.session import config_from_monitoring, rig_keys
from rigctl.runtime.loop import BlockConsumer, RunInfo, SampleBlock

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.runtime.safety import Supervisor

__all__ = ["ABORT_REASON", "HEARTBEAT_S", "Monitor", "ZenohPublisher"]

_log = logging.getLogger(__name__)

#: State is published on every change and at least this often (s).
HEARTBEAT_S = 1.0
#: The publisher's worker wakes this long after a block is due (s), and never
#: sleeps less than MIN_POLL_S (s).
WAKE_MARGIN_S = 0.001
MIN_POLL_S = 0.0005
_JSON = zenoh.Encoding.APPLICATION_JSON
#: The abort's reason, fixed: nothing read from the message can delay or fail it.
ABORT_REASON = "remote abort on cmd/abort"


class ZenohPublisher(BlockConsumer):
    """Consumer of the loop's sample blocks that publishes them through a
    :class:`Monitor` (one per monitor, reused run after run)."""

    name = "monitor"

    def __init__(self, monitor: Monitor, capacity: int = 256, poll_s: float = 0.005) -> None:
        super().__init__(capacity=capacity, poll_s=poll_s)
        self.monitor = monitor
        self.published = 0
        # Wall time of each queued block's last sample, FIFO like the queue.
        self._stamps: collections.deque[float] = collections.deque()
        self._header: SampleHeader | None = None
        self._rows = np.zeros((0, 0))
        self._n_values = 0
        self._last_state = 0.0
        self._period_s = 0.0
        self._last_stamp = 0.0

    def offer(self, block: SampleBlock) -> bool:
        """Queue ``block`` with its wall-clock stamp. Called in the real-time loop."""
        stamps = self._stamps
        stamps.append(time.time())  # before the block, so the worker always finds it
        if super().offer(block):
            return True
        stamps.pop()
        return False

    def on_start(self, info: RunInfo) -> None:
        self._stamps.clear()
        self.published = 0
        mon = self.monitor
        run, run_id = mon._begin_run(info)
        self._header = SampleHeader(
            info.rig_name,
            info.sample_rate,
            (*info.channels, *info.setpoint_channels),
            run,
            run_id,
        )
        self._n_values = len(info.channels)
        self._rows = np.zeros((info.block_rows, self._header.n_columns))
        self._last_state = time.monotonic()
        self._period_s = info.block_rows / info.sample_rate
        self._last_stamp = time.time()

    def handle_block(self, block: SampleBlock) -> None:
        assert self._header is not None
        wall = self._last_stamp = self._stamps.popleft()
        n, m = block.n, self._n_values
        rows = self._rows[:n]
        rows[:, :m] = block.values
        rows[:, m:] = block.setpoints
        header = self._header.header_bytes(
            block.seq, block.start_time, n, phase=block.phase, status=block.status, wall_time_s=wall
        )
        self.monitor._put_samples(encode_samples(header, rows))
        self.published += 1
        self.monitor._block_published(block, n, self.dropped)
        self.on_idle()

    def handle_event(self, event: dict[str, Any]) -> None:
        self.monitor.publish_event(event)

    def on_idle(self) -> None:
        # Sleep until just after the next block is due rather than polling at a
        # fixed rate: every wake-up takes the GIL, and the real-time loop pays
        # for each hand-over (measured: 5-ms polling raised the loop's p99
        # lateness from ~6 us to ~45 us; one wake-up per block leaves it).
        period = self._period_s
        if period > 0:
            late = (time.time() - self._last_stamp - WAKE_MARGIN_S) % period
            self.poll_s = max(MIN_POLL_S, period - late)
        now = time.monotonic()
        if now - self._last_state >= HEARTBEAT_S:
            self._last_state = now
            self.monitor.publish_state()

    def on_finish(self, summary: dict[str, Any]) -> None:
        self.monitor._end_run(summary, self.published, self.dropped, self.error)


class Monitor:
    """A rig's Zenoh session: publishers, the ``info`` queryable and the
    remote-abort subscriber.

    Parameters
    ----------
    rig : RigConfig
    config : zenoh.Config, optional
        Default: :func:`~rigctl.monitoring.session.config_from_monitoring` of
        ``rig.monitoring``.
    activity : str
        What the process is for (``"play"``, ``"identify"``, ``"iterate"``),
        shown in the state.
    supervisor : Supervisor, optional
        Receives remote aborts; see :meth:`attach`.
    capacity : int
        Blocks the loop may queue for the publisher before dropping.

    Raises
    ------
    ConfigError
        For monitoring settings Zenoh cannot use.
    zenoh.ZError
        When the session cannot be opened (an endpoint already in use).
    """

    def __init__(
        self,
        rig: RigConfig,
        config: zenoh.Config | None = None,
        *,
        activity: str = "",
        supervisor: Supervisor | None = None,
        capacity: int = 256,
    ) -> None:
        self.rig = rig
        self.keys = rig_keys(rig)
        #: Why the monitor is not publishing (None: it is); the NullMonitor's twin.
        self.error: str | None = None
        self._lock = threading.Lock()
        self._supervisor = supervisor
        self._abort_handlers: list[Callable[[str, str], None]] = []
        self.abort_requests: list[dict[str, Any]] = []
        self._state: dict[str, Any] = {
            "format": STATE_FORMAT,
            "rig": rig.name,
            "software_version": __version__,
            "state": "idle",
            "lifecycle": "INACTIVE",
            "activity": activity,
            "phase": None,
            "run": 0,
            "run_id": None,
            "time_s": 0.0,
            "seq": None,
            "blocks_published": 0,
            "dropped_blocks": 0,
            "iteration": None,
            "reason": "started",
        }
        self._run = 0
        self._running = False
        self._closed = False
        self._session = zenoh.open(config or config_from_monitoring(rig.monitoring))
        try:
            s = self._session
            reliable = zenoh.CongestionControl.BLOCK
            self._pub_samples = s.declare_publisher(
                self.keys.samples,
                encoding=zenoh.Encoding.APPLICATION_OCTET_STREAM,
                congestion_control=reliable,
                priority=zenoh.Priority.DATA_HIGH,
                express=True,
            )
            self._pub_state = s.declare_publisher(
                self.keys.state, encoding=_JSON, congestion_control=reliable, express=True
            )
            self._pub_events = s.declare_publisher(
                self.keys.events,
                encoding=_JSON,
                congestion_control=reliable,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
                express=True,
            )
            self._pub_iteration = s.declare_publisher(
                self.keys.iteration, encoding=_JSON, congestion_control=reliable
            )
            self._info = rig_info(rig, key_prefix=self.keys.prefix, version=__version__)
            self._queryable = s.declare_queryable(self.keys.info, self._on_query)
            self._abort_sub = s.declare_subscriber(self.keys.abort, self._on_abort)
        except BaseException:
            self._session.close()
            raise
        self.consumer = ZenohPublisher(self, capacity=capacity)
        self._stop = threading.Event()
        self._heartbeat = threading.Thread(
            target=self._beat, name="rigctl-monitor-heartbeat", daemon=True
        )
        self.publish_state()
        self._heartbeat.start()

    # -- public API ---------------------------------------------------------------------

    @property
    def consumers(self) -> tuple[BlockConsumer, ...]:
        """What to pass as ``play_drive(..., consumers=...)``."""
        return (self.consumer,)

    @property
    def enabled(self) -> bool:
        return True

    @property
    def session(self) -> zenoh.Session:
        """The Zenoh session (a service declares its command queryables on it)."""
        return self._session

    def attach(self, supervisor: Supervisor | None) -> None:
        """Send remote aborts to ``supervisor`` from now on (None: detach)."""
        self._supervisor = supervisor

    def add_abort_handler(self, handler: Callable[[str, str], None]) -> None:
        """Also call ``handler(sender, reason)`` on a remote abort (from a Zenoh
        thread: keep it short), e.g. to stop an iteration between plays."""
        self._abort_handlers.append(handler)

    def set_activity(self, activity: str) -> None:
        """Say what the process is doing (``"iterate 3/8"``); publishes the state."""
        self.publish_state(activity=activity, reason="activity")

    def publish_state(self, **changes: Any) -> None:
        """Publish the state, after applying ``changes`` (keys of the state object)."""
        with self._lock:
            if self._closed:
                return
            self._state["reason"] = "heartbeat"  # why this message: overridden by changes
            self._state.update(changes)
            self._state["wall_time_s"] = time.time()
            payload = encode_json(self._state)
            self._state.pop("summary", None)  # a run summary goes out once
        self._pub_state.put(payload)

    def publish_event(self, event: Mapping[str, Any]) -> None:
        """Publish one event dict (``"type"``: trip, abort, warning, state...)."""
        ev = dict(event)
        with self._lock:
            if self._closed:
                return
            body = {
                "format": EVENT_FORMAT,
                "rig": self.rig.name,
                "run": self._state["run"],
                "run_id": self._state["run_id"],
                "wall_time_s": time.time(),
                **ev,
            }
        self._pub_events.put(encode_json(body))
        kind = ev.get("type")
        if kind == "state" and ev.get("reason"):
            self.publish_state(phase=ev["reason"], reason="phase")
        elif kind in ("trip", "abort") and self._running:
            self.publish_state(
                state="tripped" if kind == "trip" else "aborting",
                reason=str(ev.get("reason", kind)),
            )

    def publish_iteration(self, metrics: Mapping[str, Any]) -> None:
        """Publish per-iteration metrics (``"iteration"``, ``"iterations"``,
        error figures...); the latest also goes into the state."""
        body = {
            "format": ITERATION_FORMAT,
            "rig": self.rig.name,
            "wall_time_s": time.time(),
            **dict(metrics),
        }
        with self._lock:
            if self._closed:
                return
        self._pub_iteration.put(encode_json(body))
        self.publish_state(iteration=dict(metrics), reason="iteration")

    def close(self) -> None:
        """Publish a last state, undeclare everything and close the session.
        Safe to call twice."""
        if self._closed:
            return
        self._stop.set()
        self._heartbeat.join(timeout=5.0)
        with contextlib.suppress(Exception):
            self.publish_state(state="offline", reason="closed")
        with self._lock:
            self._closed = True
        for entity in (
            self._abort_sub,
            self._queryable,
            self._pub_samples,
            self._pub_state,
            self._pub_events,
            self._pub_iteration,
        ):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._session.close()

    def __enter__(self) -> Monitor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the consumer's side ----------------------------------------------------------

    def _begin_run(self, info: RunInfo) -> tuple[int, str]:
        self._run += 1
        run_id = uuid.uuid4().hex
        self._running = True
        self.publish_state(
            state="running",
            lifecycle="ACTIVE",
            phase="ramp_in",
            run=self._run,
            run_id=run_id,
            seq=None,
            blocks_published=0,
            dropped_blocks=0,
            time_s=0.0,
            reason="run started",
            drive_duration_s=info.metadata.get("drive_duration_s"),
        )
        return self._run, run_id

    def _put_samples(self, payload: bytes) -> None:
        self._pub_samples.put(payload)

    def _block_published(self, block: SampleBlock, n: int, dropped: int) -> None:
        with self._lock:
            st = self._state
            st["seq"] = block.seq
            st["blocks_published"] += 1
            st["dropped_blocks"] = dropped
            st["time_s"] = block.start_time + n / block.sample_rate

    def _end_run(
        self, summary: dict[str, Any], published: int, dropped: int, error: BaseException | None
    ) -> None:
        self._running = False
        trip = summary.get("trip") or {}
        if "error" in summary:
            state, lifecycle = "failed", "INACTIVE"
        elif trip.get("type") == "trip":
            state, lifecycle = "tripped", "FAULT"
        elif trip.get("type") == "abort":
            state, lifecycle = "aborted", "INACTIVE"
        else:
            state, lifecycle = "finished", "INACTIVE"
        self.publish_state(
            state=state,
            lifecycle=lifecycle,
            phase=None,
            blocks_published=published,
            dropped_blocks=dropped,
            reason="run ended",
            summary={
                **summary,
                "monitor_published_blocks": published,
                "monitor_dropped_blocks": dropped,
                "monitor_error": None if error is None else repr(error),
            },
        )

    # -- Zenoh callbacks (Zenoh's threads) ----------------------------------------------

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            if not self._running:  # during a run the consumer's worker keeps time
                with contextlib.suppress(Exception):
                    self.publish_state()

    def _on_query(self, query: zenoh.Query) -> None:
        with self._lock:
            info = {**self._info, "state": dict(self._state)}
        with contextlib.suppress(Exception):
            query.reply(self.keys.info, encode_json(info), encoding=_JSON)

    def _on_abort(self, sample: zenoh.Sample) -> None:
        # Abort first, with a fixed reason and nothing read from the message;
        # then describe the request. Nothing may escape into Zenoh, which would
        # only print "callback error" on stderr.
        details: dict[str, Any] = {"status": "pending"}
        sup = self._supervisor
        abort_error = None
        try:
            if sup is not None:
                sup.request_abort(ABORT_REASON, "zenoh", details)
        except Exception as exc:  # logged loudly below, never swallowed
            abort_error = f"{type(exc).__name__}: {exc}"
            _log.critical(
                "remote abort could NOT be passed to the supervisor: %s", abort_error, exc_info=True
            )
        try:
            self._describe_abort(sample, details, sup, abort_error)
        except Exception:
            _log.exception("remote abort requested, but describing it failed")

    def _describe_abort(
        self,
        sample: zenoh.Sample,
        details: dict[str, Any],
        sup: Supervisor | None,
        abort_error: str | None,
    ) -> None:
        claim, full = describe_abort_request(
            sample, self._session, usrpwd=self.rig.monitoring.auth_dictionary_file is not None
        )
        details.update(full)  # one call: a copy taken meanwhile is old or new, never half
        record = {
            "type": "warning",
            "reason": "remote_abort_request",
            "source": "zenoh",
            "sender": claim.sender,
            "message": ABORT_REASON,
            "time_s": None,
            "run_active": self._running,
            "supervisor_attached": sup is not None,
            "abort_error": abort_error,
            **full,
        }
        if record["parse_error"]:
            _log.warning(
                "remote abort with an unreadable request (%s); aborted anyway",
                record["parse_error"],
            )
        self.abort_requests.append(record)
        for handler in list(self._abort_handlers):
            try:
                handler(claim.sender, claim.reason)
            except Exception:
                _log.exception("remote abort handler %r failed", handler)
        try:
            self.publish_event(record)
        except Exception:
            _log.exception("could not publish the remote abort acknowledgement")
