"""The subscriber side of live monitoring, used by ``rigctl monitor``.

:class:`MonitorClient` subscribes to everything under a rig's prefix and
hands the decoded messages to the caller's thread through a bounded queue.
zenoh-python runs a subscriber's callback on a thread of its own, fed by an
unbounded channel: a callback slower than the stream makes that channel grow
without limit and the subscriber falls behind, in order, with nothing to
tell it. The callback here therefore only queues the raw payload; decoding
happens in the caller's thread (:meth:`MonitorClient.get`), and when the
caller falls ``max_queued`` messages behind, the oldest sample block is
dropped and counted (:attr:`MonitorClient.dropped_blocks`), so the view
stays current and the caller can say that it dropped. :class:`LiveView` keeps what the terminal
view shows: the state, per-channel current value and min/max/RMS over the
last second, iteration progress, recent events, and the block sequence
bookkeeping (missing and out-of-order blocks per run). :class:`StreamRecorder`
writes the live stream into the MCAP layout of ``rigctl play -o``.
"""

from __future__ import annotations

import collections
import contextlib
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import FormatError
from rigctl.monitoring.payload import decode_json, decode_samples
from rigctl.signals import Channel

if TYPE_CHECKING:
    import zenoh

    from rigctl.io.mcap import McapWriter
    from rigctl.monitoring.session import KeyExpressions

__all__ = ["DEFAULT_MAX_QUEUED", "LiveView", "Message", "MonitorClient", "StreamRecorder", "drain"]

#: Recent events kept for the terminal view.
_EVENTS_SHOWN = 6
#: Default bound of a client's queue (messages): 20 s of sample blocks at the
#: default block period of 20 ms, about 60 MB of payload at the worst.
DEFAULT_MAX_QUEUED = 1000


class Message:
    """One received message: ``kind`` is the last key chunk (``"samples"``,
    ``"state"``, ``"events"``, ``"iteration"``), ``body`` the decoded JSON (the
    header for samples), ``rows`` the samples (else None), ``received_s`` the
    Unix time of arrival, ``queued_s`` the time it waited in the client's
    queue before the caller took it (s)."""

    __slots__ = ("body", "kind", "queued_s", "received_s", "rows")

    def __init__(
        self,
        kind: str,
        body: dict[str, Any],
        rows: np.ndarray | None,
        received_s: float,
        queued_s: float = 0.0,
    ) -> None:
        self.kind, self.body, self.rows, self.received_s = kind, body, rows, received_s
        self.queued_s = queued_s


class MonitorClient:
    """Subscribe to one rig's live data.

    Parameters
    ----------
    config : zenoh.Config
    keys : KeyExpressions
    max_queued : int
        Messages the client holds for a caller that has not taken them yet
        (>= 1). When a new message arrives with the queue full, the oldest
        queued sample block is dropped (or, with no block queued, the oldest
        message), so a caller that cannot keep up sees the newest data and
        loses the oldest, counted in :attr:`dropped_blocks` and
        :attr:`dropped_other`.

    Attributes
    ----------
    dropped_blocks : int
        Sample blocks dropped because the queue was full.
    dropped_other : int
        Other messages (state, events, iteration) dropped for the same reason.
    decode_errors : int
        Payloads that did not decode (``last_decode_error`` says why).
    """

    def __init__(
        self, config: zenoh.Config, keys: KeyExpressions, *, max_queued: int = DEFAULT_MAX_QUEUED
    ) -> None:
        import zenoh

        if not isinstance(max_queued, int) or max_queued < 1:
            raise ValueError(f"max_queued must be an integer >= 1, got {max_queued!r}")
        self.keys = keys
        self.max_queued = max_queued
        self.dropped_blocks = self.dropped_other = 0
        self.decode_errors = 0
        self.last_decode_error = ""
        self._queue: collections.deque[tuple[str, bytes, float]] = collections.deque()
        self._ready = threading.Condition()
        self._session = zenoh.open(config)
        try:
            self._sub = self._session.declare_subscriber(keys.all, self._on_sample)
        except BaseException:
            self._session.close()
            raise
        self._closed = False

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Zenoh's callback thread: as little work as possible (no decoding).
        now = time.time()
        kind = str(sample.key_expr).rsplit("/", 1)[-1]
        if kind in ("abort", "info"):
            return  # commands and the queryable are not monitor data
        self._push(kind, sample.payload.to_bytes(), now)

    def _push(self, kind: str, data: bytes, received_s: float) -> None:
        with self._ready:
            q = self._queue
            if len(q) >= self.max_queued:
                victim = next((i for i, m in enumerate(q) if m[0] == "samples"), 0)
                if q[victim][0] == "samples":
                    self.dropped_blocks += 1
                else:
                    self.dropped_other += 1
                del q[victim]
            q.append((kind, data, received_s))
            self._ready.notify()

    @property
    def queued(self) -> int:
        """Messages waiting for the caller."""
        return len(self._queue)

    def get(self, timeout_s: float) -> Message | None:
        """The next message, decoded, or None when none arrives within
        ``timeout_s``. Payloads that do not decode are counted in
        :attr:`decode_errors` and skipped."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._ready:
                while not self._queue:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return None
                    self._ready.wait(left)
                kind, data, received = self._queue.popleft()
            queued = max(0.0, time.time() - received)
            try:
                if kind == "samples":
                    header, rows = decode_samples(data)
                    return Message(kind, header, rows, received, queued)
                return Message(kind, decode_json(data, f"{kind} payload"), None, received, queued)
            except FormatError as exc:
                self.decode_errors += 1
                self.last_decode_error = str(exc)

    def query_info(self, timeout_s: float = 1.0) -> dict[str, Any] | None:
        """Ask the rig's ``info`` queryable; None when nobody answers in time."""
        with contextlib.suppress(Exception):
            for reply in self._session.get(self.keys.info, timeout=timeout_s):
                if reply.ok is not None:
                    return decode_json(reply.ok.payload.to_bytes(), "info reply")
        return None

    def send_abort(self, sender: str, reason: str = "") -> None:
        """Ask the rig for a controlled ramp-down (``<prefix>/cmd/abort``)."""
        import json

        self._session.put(self.keys.abort, json.dumps({"sender": sender, "reason": reason}))

    def close(self) -> None:
        """Undeclare the subscriber and close the session; safe twice."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(Exception):
            self._sub.undeclare()
        self._session.close()


class LiveView:
    """What the live view shows, updated message by message.

    Parameters
    ----------
    window_s : float
        Length of the statistics window (s).
    """

    def __init__(self, window_s: float = 1.0) -> None:
        self.window_s = float(window_s)
        self.state: dict[str, Any] = {}
        self.info: dict[str, Any] | None = None
        self.iteration: dict[str, Any] | None = None
        self.events: collections.deque[dict[str, Any]] = collections.deque(maxlen=_EVENTS_SHOWN)
        self.blocks = self.missing = self.out_of_order = self.events_seen = 0
        #: Blocks and other messages the client dropped because this view fell
        #: behind (set by the caller from :class:`MonitorClient`); the dropped
        #: blocks are also counted in ``missing``.
        self.dropped_blocks = self.dropped_other = 0
        #: How long the last block waited in the client's queue (s).
        self.queued_s = 0.0
        self.runs: list[str] = []
        self.latency_s: list[float] = []
        self._run_id: str | None = None
        self._next_seq = 0
        self._channels: list[dict[str, Any]] = []
        self._ring = np.zeros((0, 0))
        self._head = self._filled = 0
        self._last = np.zeros(0)

    def on_samples(
        self, header: dict[str, Any], rows: np.ndarray, received_s: float, queued_s: float = 0.0
    ) -> dict:
        """Account for one block (``queued_s``: the time it waited in the
        client's queue); returns its ``--json`` summary."""
        self.queued_s = float(queued_s)
        run_id = header.get("run_id")
        seq = int(header["seq"])
        gap = 0
        if run_id != self._run_id:
            self._run_id = run_id
            self.runs.append(str(run_id))
            self._channels = list(header["channels"])
            n = max(1, round(self.window_s * float(header["sample_rate_hz"])))
            self._ring = np.zeros((n, len(self._channels)))
            self._head = self._filled = 0
            self._next_seq = 0
        if seq > self._next_seq:
            gap = seq - self._next_seq
            self.missing += gap
        elif seq < self._next_seq:
            self.out_of_order += 1
        self._next_seq = max(self._next_seq, seq + 1)
        self.blocks += 1
        ring, size = self._ring, self._ring.shape[0]
        take = rows[-size:]
        idx = (self._head + np.arange(len(take))) % size
        ring[idx] = take
        self._head = (self._head + len(take)) % size
        self._filled = min(size, self._filled + len(take))
        if len(rows):
            self._last = rows[-1].copy()
        latency = received_s - float(header["wall_time_s"]) if "wall_time_s" in header else None
        if latency is not None:
            self.latency_s.append(latency)
        return {
            "kind": "samples",
            "run": header.get("run"),
            "run_id": run_id,
            "seq": seq,
            "start_time_s": header["start_time_s"],
            "n_samples": header["n_samples"],
            "phase": header.get("phase"),
            "status": header.get("status"),
            "missing_before": gap,
            "latency_s": latency,
            "queued_s": self.queued_s,
            "last": {c["name"]: float(v) for c, v in zip(self._channels, self._last, strict=False)},
        }

    def on_state(self, body: dict[str, Any]) -> bool:
        """Take a state message; True when something other than time and
        counters changed (the ``--json`` output prints only changes)."""
        keys = ("state", "lifecycle", "activity", "phase", "run_id")
        changed = any(self.state.get(k) != body.get(k) for k in keys) or "summary" in body
        self.state = body
        if body.get("iteration"):
            self.iteration = body["iteration"]
        return changed

    def on_event(self, body: dict[str, Any]) -> None:
        self.events.append(body)
        self.events_seen += 1

    def on_iteration(self, body: dict[str, Any]) -> None:
        self.iteration = body

    def statistics(self) -> list[dict[str, Any]]:
        """Per channel: name, unit, current value, min, max and RMS over the window."""
        window = self._ring[: self._filled] if self._filled else self._ring[:0]
        out = []
        for j, c in enumerate(self._channels):
            col = window[:, j] if len(window) else np.zeros(0)
            finite = col[np.isfinite(col)]
            out.append(
                {
                    "name": c["name"],
                    "unit": c.get("unit", ""),
                    "value": float(self._last[j]) if j < len(self._last) else float("nan"),
                    "min": float(finite.min()) if finite.size else float("nan"),
                    "max": float(finite.max()) if finite.size else float("nan"),
                    "rms": float(np.sqrt(np.mean(finite**2))) if finite.size else float("nan"),
                }
            )
        return out

    def render(self, prefix: str) -> str:
        """The terminal view as plain text (no colour, no cursor tricks)."""
        st = self.state
        lines = [f"rigctl monitor: {prefix}"]
        if not st and not self.blocks:
            lines.append("waiting for the rig...")
            return "\n".join(lines) + "\n"
        lines.append(
            f"state {st.get('state', '?')}  lifecycle {st.get('lifecycle', '?')}  "
            f"phase {st.get('phase') or '-'}  activity {st.get('activity') or '-'}  "
            f"run {st.get('run', '-')}  t = {float(st.get('time_s') or 0.0):.2f} s"
        )
        lat = (
            f", latency p50 {1e3 * float(np.median(self.latency_s[-100:])):.1f} ms"
            if self.latency_s
            else ""
        )
        lines.append(
            f"blocks received {self.blocks}, missing {self.missing}, out of order "
            f"{self.out_of_order}{lat}"
        )
        if self.dropped_blocks or self.dropped_other:
            lines.append(
                f"DROPPED here {self.dropped_blocks} blocks"
                + (f" and {self.dropped_other} other messages" if self.dropped_other else "")
                + " (of the missing ones): this monitor fell behind the stream "
                f"(the last block waited {self.queued_s:.2f} s)"
            )
        if self.iteration:
            it = self.iteration
            done, total = it.get("iteration"), it.get("iterations")
            extra = ", ".join(
                f"{k} {_metric(v)}"
                for k, v in it.items()
                if k not in ("format", "rig", "wall_time_s", "iteration", "iterations")
                and not isinstance(v, list)
            )
            lines.append(
                f"iteration {done}"
                + (f"/{total}" if total else "")
                + (f": {extra}" if extra else "")
            )
        stats = self.statistics()
        if stats:
            w = max(len(s["name"]) for s in stats)
            lines.append(
                f"{'channel':<{w}}  {'unit':<6} {'value':>12} {'min':>12} {'max':>12} "
                f"{'rms (1 s)':>12}"
            )
            for s in stats:
                lines.append(
                    f"{s['name']:<{w}}  {s['unit']:<6} {s['value']:>12.5g} "
                    f"{s['min']:>12.5g} {s['max']:>12.5g} {s['rms']:>12.5g}"
                )
        if self.events:
            lines.append("events:")
            for ev in self.events:
                t = ev.get("time_s")
                when = f"t = {t:.3f} s" if isinstance(t, int | float) else "-"
                lines.append(
                    f"  {ev.get('type', '?'):<8} {when:<12} {ev.get('reason', '')}"
                    + (f" ({ev['source']})" if ev.get("source") else "")
                    + (f": {ev['message']}" if ev.get("message") else "")
                )
        return "\n".join(lines) + "\n"


def _metric(v: Any) -> str:
    """A metric for the view: numbers to 4 digits, per-channel dicts inline."""
    if isinstance(v, dict):
        return "(" + ", ".join(f"{k} {_metric(x)}" for k, x in v.items()) + ")"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


class StreamRecorder:
    """Write the live stream as a recording: ``/samples`` (every column of
    the blocks), ``/events`` and, when the run's final state arrives,
    ``/summary``. The first run goes to ``path``; later runs (an iteration
    plays many) to ``<stem>-2.mcap``, ``<stem>-3.mcap``...

    Parameters
    ----------
    path : str or Path
    metadata : dict, optional
        File metadata (merged with the rig name and sample rate).
    """

    def __init__(self, path: str | Path, metadata: dict[str, Any] | None = None) -> None:
        self.path = Path(path)
        self.metadata = dict(metadata or {})
        self.files: list[Path] = []
        self.samples_written = 0
        self._writer: McapWriter | None = None
        self._run_id: object = None
        self._pending_events: list[dict[str, Any]] = []

    def _open(self, header: dict[str, Any]) -> None:
        from rigctl.io.mcap import McapWriter

        self.close()
        n = len(self.files) + 1
        p = self.path
        path = p if n == 1 else p.with_name(f"{p.stem}-{n}{p.suffix}")
        meta = {
            "rig": header.get("rig"),
            "sample_rate_hz": header["sample_rate_hz"],
            "source": "rigctl monitor",
            "run_id": header.get("run_id"),
            **self.metadata,
        }
        writer = McapWriter(path, meta)
        channels = [Channel.from_dict(c) for c in header["channels"]]
        writer.add_time_history_topic("/samples", float(header["sample_rate_hz"]), channels, meta)
        writer.add_record_topic("/events")
        self._writer = writer
        self.files.append(path)
        self._run_id = header.get("run_id")

    def on_samples(self, header: dict[str, Any], rows: np.ndarray) -> None:
        if self._writer is None or header.get("run_id") != self._run_id:
            self._open(header)
        assert self._writer is not None
        self._writer.write_block("/samples", float(header["start_time_s"]), rows)
        self.samples_written += len(rows)
        for ev in self._pending_events:
            self.on_event(ev)
        self._pending_events.clear()

    def on_event(self, body: dict[str, Any]) -> None:
        if self._writer is None or (body.get("run_id") not in (None, self._run_id)):
            # An event of a run whose first block has not arrived yet.
            self._pending_events.append(body)
            return
        ev = {
            k: v
            for k, v in body.items()
            if k not in ("format", "rig", "run", "run_id", "wall_time_s")
        }
        t = ev.get("time_s")
        self._writer.write_record(
            "/events", ev, log_time_s=t if isinstance(t, int | float) else None
        )

    def on_state(self, body: dict[str, Any]) -> None:
        summary = body.get("summary")
        if summary is not None and self._writer is not None and body.get("run_id") == self._run_id:
            self._writer.add_record_topic("/summary")
            self._writer.write_record("/summary", {**summary, "source": "rigctl monitor"})
            self.close()

    def poll(self) -> None:
        if self._writer is not None:
            self._writer.poll()

    def close(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()


def drain(client: MonitorClient, timeout_s: float) -> Message | None:
    """The next message, or None after ``timeout_s`` (:meth:`MonitorClient.get`)."""
    return client.get(timeout_s)
