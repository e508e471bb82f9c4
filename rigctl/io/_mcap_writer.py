"""Writing rigctl MCAP files: the streaming :class:`McapWriter` and
:func:`write_mcap` for time histories held in memory.

The writer sits on the ``mcap`` package's :class:`mcap.writer.Writer` and
closes a chunk whenever the data time or the wall time since the last chunk
reaches ``chunk_period_s``: a process killed mid-recording loses at most the
open chunk, and :func:`rigctl.io.mcap.recover` gets every closed one back.
Memory use does not depend on the record length apart from the summary's
chunk index (one small entry per chunk).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from rigctl import __version__
from rigctl.errors import FormatError, InputError, SignalError
from rigctl.io._mcap_schema import (
    EVENT_SCHEMA,
    LAYOUT_KEY,
    LAYOUT_RECORDS,
    LAYOUT_TIME_HISTORY,
    RECORD_SCHEMA,
    SAMPLE_BLOCK_SCHEMA_NAME,
    BlockCodec,
    json_dumps_strict,
    sample_block_descriptor,
)
from rigctl.signals import Channel, TimeHistory

__all__ = ["DEFAULT_BLOCK_PERIOD_S", "McapWriter", "TimeHistoryTopic", "write_mcap"]

#: Samples per message written by :func:`write_mcap`, as a duration (s): 0.1 s
#: is 100 samples at 1 kHz, few enough messages for speed, and fine enough that
#: a viewer stepping through messages sees the record move.
DEFAULT_BLOCK_PERIOD_S = 0.1

#: Name of the MCAP Metadata record holding the file-level metadata.
FILE_METADATA_NAME = "rigctl"

_COMPRESSION = {
    "none": CompressionType.NONE,
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
}
# A chunk is closed by time long before this size at rig data rates; the size
# bound only protects memory if someone writes huge blocks.
_CHUNK_SIZE_LIMIT = 16 * 1024 * 1024
# How far a block start may be off the sample grid (in samples) before it is
# refused: float round-off of k / rate is many orders below this.
_GRID_TOLERANCE = 0.01


@dataclass
class TimeHistoryTopic:
    """A time-history topic of an open :class:`McapWriter` (returned by
    :meth:`McapWriter.add_time_history_topic`)."""

    topic: str
    channel_id: int
    sample_rate: float
    channels: tuple[Channel, ...]
    codec: BlockCodec
    #: Samples per message when short blocks are merged (None: no merging).
    max_rows: int | None = None
    t0: float | None = None
    next_sample: int = 0
    blocks: int = 0
    messages: int = 0
    samples: int = 0
    # Short blocks waiting to be merged into one message.
    pend_rows: np.ndarray | None = None
    pend_n: int = 0
    pend_t: float = 0.0
    pend_first: int = 0


def _to_ns(t_s: float) -> int:
    # MCAP times are unsigned nanoseconds; rigctl records start at t >= 0 s.
    return max(0, round(t_s * 1e9))


class McapWriter:
    """Streaming writer of a rigctl MCAP file.

    Parameters
    ----------
    path : str or Path
        File to create (overwritten).
    metadata : mapping, optional
        File-level metadata, stored as the MCAP Metadata record ``rigctl``
        (each value JSON-encoded).
    chunk_period_s : float, optional
        A chunk is closed (written to the file) as soon as the data time or the
        wall time since the last close reaches this (s), 0 < period <= 1.
    compression : {"none", "zstd", "lz4"}, optional
        Chunk compression. Default "none": rig signals compress poorly and the
        CPU time is better spent elsewhere.
    clock : callable or None, optional
        Wall clock (s) for the wall-time rule; None disables it (files written
        from memory, where only the data time matters).
    block_period_s : float or None, optional
        Consecutive blocks shorter than this (s) are merged into messages of up
        to this length, default :data:`DEFAULT_BLOCK_PERIOD_S`: the loop hands
        over 20-ms blocks, and one message per block would make the per-message
        cost dominate. Merged samples are written before any chunk closes, so
        the crash guarantee is unchanged. None: one message per block.

    Notes
    -----
    Not thread-safe: one thread (the recorder's worker) owns the writer. The
    wall-time rule is checked on every write; a caller that may go quiet for
    longer than the period calls :meth:`poll` from time to time.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Any] | None = None,
        chunk_period_s: float = 0.5,
        *,
        compression: str = "none",
        clock: Callable[[], float] | None = time.monotonic,
        block_period_s: float | None = DEFAULT_BLOCK_PERIOD_S,
    ) -> None:
        if block_period_s is not None and not (
            math.isfinite(block_period_s) and 0 < block_period_s <= chunk_period_s
        ):
            raise InputError(
                f"block_period_s must be None or in (0, chunk_period_s] s, got {block_period_s!r}"
            )
        self._block_period_s = block_period_s
        period = float(chunk_period_s)
        if not math.isfinite(period) or not 0 < period <= 1.0:
            raise InputError(f"chunk_period_s must be in (0, 1] s, got {chunk_period_s!r}")
        if compression not in _COMPRESSION:
            raise InputError(f"compression {compression!r} is not one of {', '.join(_COMPRESSION)}")
        self.path = Path(path)
        self.chunk_period_s = period
        self._clock = clock
        try:
            self._stream = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise FormatError(path, f"cannot create: {exc.strerror or exc}") from None
        self._writer = Writer(
            self._stream,
            chunk_size=_CHUNK_SIZE_LIMIT,
            compression=_COMPRESSION[compression],
            enable_crcs=True,
        )
        self._writer.start(profile="", library=f"rigctl/{__version__}; {LIBRARY_IDENTIFIER}")
        if metadata:
            self._writer.add_metadata(
                FILE_METADATA_NAME, {str(k): json_dumps_strict(v) for k, v in metadata.items()}
            )
        self._topics: dict[str, TimeHistoryTopic | tuple[int, list[int]]] = {}
        self._block_schema_id: int | None = None
        self._json_schemas: dict[str, int] = {}
        self._data_time: float | None = None  # latest data time written (s)
        self._flush_data_time: float | None = None
        self._flush_wall = clock() if clock else 0.0
        self._pending = 0
        self.chunks_flushed = 0
        self._closed = False

    # -- topics ---------------------------------------------------------------------

    def _check_new_topic(self, topic: str) -> None:
        if self._closed:
            raise InputError(f"{self.path}: the writer is closed")
        if not isinstance(topic, str) or not topic:
            raise InputError(f"topic must be a non-empty string, got {topic!r}")
        if topic in self._topics:
            raise InputError(f"{self.path}: topic {topic!r} is already declared")

    def add_time_history_topic(
        self,
        topic: str,
        sample_rate: float,
        channels: Sequence[Channel | str],
        metadata: Mapping[str, Any] | None = None,
    ) -> TimeHistoryTopic:
        """Declare a time-history topic; returns the handle for :meth:`write_block`.

        Parameters
        ----------
        topic : str
            e.g. ``"/samples"``.
        sample_rate : float
            Hz, finite and > 0.
        channels : sequence of Channel or str
            One per column of the blocks.
        metadata : mapping, optional
            The time history's metadata (JSON-encoded in the channel metadata).
        """
        self._check_new_topic(topic)
        # TimeHistory validates rate and channel names with the project's messages.
        proto = TimeHistory(sample_rate, channels, np.zeros((0, len(channels))), metadata)
        if self._block_schema_id is None:
            self._block_schema_id = self._writer.register_schema(
                SAMPLE_BLOCK_SCHEMA_NAME, "protobuf", sample_block_descriptor()
            )
        chan_meta = {
            LAYOUT_KEY: LAYOUT_TIME_HISTORY,
            "sample_rate_hz": repr(proto.sample_rate),
            "channels": json_dumps_strict([c.to_dict() for c in proto.channels]),
            # proto.metadata has ``created`` filled in: the time of recording.
            "metadata": json_dumps_strict(proto.metadata),
        }
        cid = self._writer.register_channel(topic, "protobuf", self._block_schema_id, chan_meta)
        codec = BlockCodec(proto.sample_rate, proto.names, [c.unit for c in proto.channels])
        handle = TimeHistoryTopic(topic, cid, proto.sample_rate, proto.channels, codec)
        if self._block_period_s is not None:
            handle.max_rows = max(1, round(self._block_period_s * proto.sample_rate))
            handle.pend_rows = np.empty((handle.max_rows, len(proto.channels)))
        self._topics[topic] = handle
        return handle

    def add_record_topic(self, topic: str, schema: Mapping[str, Any] | None = None) -> None:
        """Declare a record topic (JSON messages) with a JSON Schema.

        Parameters
        ----------
        topic : str
            e.g. ``"/events"``, ``"/summary"``.
        schema : mapping, optional
            JSON Schema of the records; default :data:`EVENT_SCHEMA` for
            ``"/events"``, else the generic :data:`RECORD_SCHEMA`. Its
            ``title`` is the MCAP schema name.
        """
        self._check_new_topic(topic)
        if schema is None:
            schema = EVENT_SCHEMA if topic == "/events" else RECORD_SCHEMA
        text = json_dumps_strict(schema)
        sid = self._json_schemas.get(text)
        if sid is None:
            name = str(schema.get("title", "rigctl.Record"))
            sid = self._writer.register_schema(name, "jsonschema", text.encode())
            self._json_schemas[text] = sid
        cid = self._writer.register_channel(topic, "json", sid, {LAYOUT_KEY: LAYOUT_RECORDS})
        self._topics[topic] = (cid, [0])

    # -- writing --------------------------------------------------------------------

    def write_block(self, topic: str | TimeHistoryTopic, start_time: float, samples: Any) -> None:
        """Append one block of samples to a time-history topic.

        Parameters
        ----------
        topic : str or TimeHistoryTopic
            A topic declared with :meth:`add_time_history_topic`.
        start_time : float
            Time of the block's first sample (s). The first block fixes the
            record's start; later blocks must lie on its sample grid, after the
            previous block (a gap, e.g. dropped blocks, is allowed).
        samples : array_like, shape (n, n_channels)
            float64 (NaN allowed: a failing sensor is still recorded).

        Raises
        ------
        SignalError
            For a wrong shape, a start off the sample grid or an overlap.
        """
        h = topic if isinstance(topic, TimeHistoryTopic) else self._topics.get(topic)
        if not isinstance(h, TimeHistoryTopic):
            raise InputError(f"{self.path}: {topic!r} is not a declared time-history topic")
        if self._closed:
            raise InputError(f"{self.path}: the writer is closed")
        x = np.asarray(samples, dtype=np.float64)
        if x.ndim == 1 and len(h.channels) == 1:
            x = x.reshape(-1, 1)
        if x.ndim != 2 or x.shape[1] != len(h.channels):
            raise SignalError(
                f"topic {h.topic!r}: a block must have shape (n, {len(h.channels)}), got {x.shape}"
            )
        t = float(start_time)
        if not math.isfinite(t):
            raise SignalError(f"topic {h.topic!r}: block start time {start_time!r} is not finite")
        n = x.shape[0]
        if n == 0:
            return
        if h.t0 is None:
            h.t0, first = t, 0
        else:
            pos = (t - h.t0) * h.sample_rate
            first = round(pos)
            if abs(pos - first) > _GRID_TOLERANCE:
                raise SignalError(
                    f"topic {h.topic!r}: block start {t!r} s is not on the sample grid of a "
                    f"record starting at {h.t0!r} s at {h.sample_rate:g} Hz"
                )
            if first < h.next_sample:
                raise SignalError(
                    f"topic {h.topic!r}: block at {t!r} s overlaps the previous block, which "
                    f"ends at {h.t0 + h.next_sample / h.sample_rate!r} s"
                )
        h.blocks += 1
        h.samples += n
        h.next_sample = first + n
        if h.max_rows is None or n >= h.max_rows:
            self._emit(h)
            self._add_message(h, t, first, x)
        else:
            if h.pend_n and (first != h.pend_first + h.pend_n or h.pend_n + n > h.max_rows):
                self._emit(h)
            if not h.pend_n:
                h.pend_t, h.pend_first = t, first
            h.pend_rows[h.pend_n : h.pend_n + n] = x
            h.pend_n += n
            if h.pend_n == h.max_rows:
                self._emit(h)
        end = t + n / h.sample_rate
        if self._flush_data_time is None:
            self._flush_data_time = t
        self._data_time = end if self._data_time is None else max(self._data_time, end)
        self._maybe_flush()

    def _add_message(self, h: TimeHistoryTopic, t: float, first: int, x: np.ndarray) -> None:
        ns = _to_ns(t)
        self._writer.add_message(h.channel_id, ns, h.codec.encode(t, first, x), ns, h.messages)
        h.messages += 1
        self._pending += 1

    def _emit(self, h: TimeHistoryTopic) -> None:
        """Write the merged short blocks of ``h`` as one message."""
        if h.pend_n:
            assert h.pend_rows is not None
            self._add_message(h, h.pend_t, h.pend_first, h.pend_rows[: h.pend_n])
            h.pend_n = 0

    def _emit_all(self) -> None:
        for h in self._topics.values():
            if isinstance(h, TimeHistoryTopic):
                self._emit(h)

    def write_record(
        self, topic: str, record: Mapping[str, Any], log_time_s: float | None = None
    ) -> None:
        """Append one record (a JSON object) to a record topic.

        The topic is declared on first use (see :meth:`add_record_topic`). The
        log time (s) is ``log_time_s``, else the record's ``time_s``, else the
        latest data time written. NaN and inf values are stored as ``null``.
        """
        if self._closed:
            raise InputError(f"{self.path}: the writer is closed")
        if not isinstance(record, Mapping):
            raise InputError(f"topic {topic!r}: a record must be a mapping, got {type(record)}")
        if topic not in self._topics:
            self.add_record_topic(topic)
        entry = self._topics[topic]
        if isinstance(entry, TimeHistoryTopic):
            raise InputError(f"{self.path}: {topic!r} is a time-history topic, not a record topic")
        cid, seq = entry
        t = log_time_s if log_time_s is not None else record.get("time_s")
        if not isinstance(t, int | float) or isinstance(t, bool) or not math.isfinite(t):
            t = self._data_time or 0.0
        ns = _to_ns(float(t))
        self._writer.add_message(cid, ns, json_dumps_strict(record).encode(), ns, seq[0])
        seq[0] += 1
        self._pending += 1
        self._maybe_flush()

    def write_time_history(
        self, topic: str, th: TimeHistory, block_samples: int | None = None
    ) -> TimeHistoryTopic:
        """Declare ``topic`` for ``th`` and write it in blocks of
        ``block_samples`` (default :data:`DEFAULT_BLOCK_PERIOD_S` of samples)."""
        h = self.add_time_history_topic(topic, th.sample_rate, th.channels, th.metadata)
        step = block_samples or max(1, round(DEFAULT_BLOCK_PERIOD_S * th.sample_rate))
        x = th.samples
        for i in range(0, th.n_samples, step):
            t = th.start_time + i / th.sample_rate if i else th.start_time
            self.write_block(h, t, x[i : i + step])
        return h

    # -- chunks and closing ---------------------------------------------------------

    def _maybe_flush(self) -> None:
        due = (
            self._data_time is not None
            and self._flush_data_time is not None
            # 1 ns of slack so that k blocks of period/k close a chunk despite
            # the round-off in k / rate.
            and self._data_time - self._flush_data_time >= self.chunk_period_s - 1e-9
        )
        if not due and self._clock is not None:
            due = self._clock() - self._flush_wall >= self.chunk_period_s
        if due:
            self.flush()

    def poll(self) -> None:
        """Close the open chunk if the wall-time rule says so (for idle callers)."""
        if self._closed:
            return
        waiting = any(isinstance(h, TimeHistoryTopic) and h.pend_n for h in self._topics.values())
        if self._pending or waiting:
            self._maybe_flush()

    def flush(self) -> None:
        """Close the open chunk now and hand it to the operating system."""
        if self._closed:
            return
        self._emit_all()
        if self._pending:
            self._writer.flush()
            self.chunks_flushed += 1
            self._pending = 0
        self._flush_data_time = self._data_time
        if self._clock is not None:
            self._flush_wall = self._clock()

    def close(self) -> None:
        """Write the last chunk, the summary and the footer; safe to call twice."""
        if self._closed:
            return
        self._emit_all()
        self._closed = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        # Even after an error the file is finished: what was written stays readable.
        self.close()


def write_mcap(
    path: str | Path,
    histories: Mapping[str, TimeHistory],
    records: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
    metadata: Mapping[str, Any] | None = None,
    *,
    block_samples: int | None = None,
    compression: str = "none",
) -> None:
    """Write time histories and records held in memory to one MCAP file.

    Parameters
    ----------
    path : str or Path
        File to create.
    histories : mapping of topic to TimeHistory
        e.g. ``{"/target": target, "/drive": drive}``.
    records : mapping of topic to list of dict, optional
        e.g. ``{"/events": [...], "/metadata": [{...}]}``.
    metadata : mapping, optional
        File-level metadata (see :class:`McapWriter`).
    block_samples : int, optional
        Samples per message; default 0.1 s worth.
    compression : {"none", "zstd", "lz4"}
        Chunk compression.

    Notes
    -----
    Blocks of all topics and the records are written in time order, so the
    chunks of the file follow the time axis as viewers expect.
    """
    for topic, th in histories.items():
        if not isinstance(th, TimeHistory):
            raise InputError(f"histories[{topic!r}] must be a TimeHistory, got {type(th)}")
    if block_samples is not None and (not isinstance(block_samples, int) or block_samples < 1):
        raise InputError(f"block_samples must be a positive integer, got {block_samples!r}")
    with McapWriter(
        path, metadata, 0.5, compression=compression, clock=None, block_period_s=None
    ) as w:
        # (time, order, action) so that equal times keep declaration order.
        plan: list[tuple[float, int, Callable[[], None]]] = []
        for topic, th in histories.items():
            h = w.add_time_history_topic(topic, th.sample_rate, th.channels, th.metadata)
            step = block_samples or max(1, round(DEFAULT_BLOCK_PERIOD_S * th.sample_rate))
            for i in range(0, th.n_samples, step):
                t = th.start_time + i / th.sample_rate if i else th.start_time
                block = th.samples[i : i + step]
                plan.append((t, len(plan), lambda h=h, t=t, b=block: w.write_block(h, t, b)))
        for topic, recs in (records or {}).items():
            w.add_record_topic(topic)
            for rec in recs:
                t = rec.get("time_s") if isinstance(rec, Mapping) else None
                key = t if isinstance(t, int | float) and math.isfinite(t) else 0.0
                plan.append(
                    (float(key), len(plan), lambda tp=topic, r=rec, k=key: w.write_record(tp, r, k))
                )
        plan.sort(key=lambda p: (p[0], p[1]))
        for _, _, act in plan:
            act()
