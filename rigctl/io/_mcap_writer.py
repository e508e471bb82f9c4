"""The streaming :class:`McapWriter` of rigctl MCAP files (``write_mcap``, in
:mod:`rigctl.io._mcap_write_all`, writes whole files from memory through it).

The writer hands what it has written to the operating system whenever the
data time or the wall time since the last hand-over reaches
``chunk_period_s``: a process killed mid-recording loses at most that much,
and :func:`rigctl.io.mcap.recover` gets everything handed over back. Chunks
are independent of that period: an uncompressed chunk grows in place at each
hand-over and is closed once it holds ``chunk_size`` bytes (1 MiB by
default, some 16 s of the rig's 8 channels at 1 kHz), so a long recording
has few chunks and reads fast (:mod:`rigctl.io._mcap_records`). Memory use
does not depend on the record length apart from the summary's chunk index.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rigctl import __version__
from rigctl.errors import FormatError, InputError, SignalError
from rigctl.io._mcap_arrays import (
    ARRAY_SCHEMA_NAME,
    LAYOUT_ARRAYS,
    array_descriptor,
    encode_array,
)
from rigctl.io._mcap_records import RecordWriter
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
from rigctl.io._mcap_topics import PlainTopic, TimeHistoryTopic
from rigctl.signals import Channel, TimeHistory

__all__ = ["DEFAULT_BLOCK_PERIOD_S", "DEFAULT_CHUNK_SIZE", "McapWriter", "TimeHistoryTopic"]

#: Samples per message written by :func:`write_mcap`, as a duration (s): 0.1 s
#: is 100 samples at 1 kHz, few enough messages for speed, and fine enough that
#: a viewer stepping through messages sees the record move.
DEFAULT_BLOCK_PERIOD_S = 0.1

#: Name of the MCAP Metadata record holding the file-level metadata.
FILE_METADATA_NAME = "rigctl"

#: Uncompressed bytes at which a chunk is closed, as the ``mcap`` package's
#: writer does: large enough that reading costs little per chunk, small
#: enough that a viewer seeking in the file reads little it does not need.
DEFAULT_CHUNK_SIZE = 1024 * 1024

_COMPRESSION = {"none": "", "zstd": "zstd", "lz4": "lz4"}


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
    chunk_period_s : float or None, optional
        Everything written is handed to the operating system as soon as the
        data time or the wall time since the last hand-over reaches this (s),
        0 < period <= 1: a process killed at any moment loses at most the
        last ``chunk_period_s`` of data. None: handed over only when
        ``chunk_size`` bytes are waiting (files written from memory, where a
        crash leaves nothing worth keeping).
    compression : {"none", "zstd", "lz4"}, optional
        Chunk compression. Default "none": rig signals compress poorly and the
        CPU time is better spent elsewhere. A compressed chunk cannot grow, so
        with compression every hand-over closes a chunk (one chunk per
        ``chunk_period_s``).
    clock : callable or None, optional
        Wall clock (s) for the wall-time rule; None disables it (files written
        from memory, where only the data time matters).
    block_period_s : float or None, optional
        Consecutive blocks shorter than this (s) are merged into messages of up
        to this length, default :data:`DEFAULT_BLOCK_PERIOD_S`: the loop hands
        over 20-ms blocks, and one message per block would make the per-message
        cost dominate. Merged samples are written before every hand-over, so
        the crash guarantee is unchanged. None: one message per block.
    chunk_size : int, optional
        Uncompressed bytes at which the open chunk is closed at the next
        hand-over, default :data:`DEFAULT_CHUNK_SIZE`; 0 closes a chunk at
        every hand-over.

    Attributes
    ----------
    hand_overs : int
        Hand-overs to the operating system so far.
    chunks : int
        Chunks closed so far.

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
        chunk_period_s: float | None = 0.5,
        *,
        compression: str = "none",
        clock: Callable[[], float] | None = time.monotonic,
        block_period_s: float | None = DEFAULT_BLOCK_PERIOD_S,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
    ) -> None:
        if chunk_period_s is None:
            period = math.inf
            clock = None
        else:
            period = float(chunk_period_s)
            if not math.isfinite(period) or not 0 < period <= 1.0:
                raise InputError(f"chunk_period_s must be in (0, 1] s, got {chunk_period_s!r}")
        if block_period_s is not None and not (
            math.isfinite(block_period_s) and 0 < block_period_s <= period
        ):
            raise InputError(
                f"block_period_s must be None or in (0, chunk_period_s] s, got {block_period_s!r}"
            )
        self._block_period_s = block_period_s
        if compression not in _COMPRESSION:
            raise InputError(f"compression {compression!r} is not one of {', '.join(_COMPRESSION)}")
        if not isinstance(chunk_size, int) or chunk_size < 0:
            raise InputError(f"chunk_size must be an integer >= 0 (bytes), got {chunk_size!r}")
        self.path = Path(path)
        self.chunk_period_s = chunk_period_s
        self._period = period
        self._clock = clock
        try:
            # Unbuffered: each hand-over is one write to the operating system.
            self._stream = open(self.path, "wb", buffering=0)  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise FormatError(path, f"cannot create: {exc.strerror or exc}") from None
        self._rec = RecordWriter(
            self._stream, compression=_COMPRESSION[compression], chunk_size=chunk_size
        )
        # Bytes waiting in memory before a hand-over regardless of the period.
        self._memory_bound = max(chunk_size, 64 * 1024)
        self._rec.start(profile="", library=f"rigctl/{__version__}")
        if metadata:
            self._rec.add_metadata(
                FILE_METADATA_NAME, {str(k): json_dumps_strict(v) for k, v in metadata.items()}
            )
        self._topics: dict[str, TimeHistoryTopic | PlainTopic] = {}
        self._array_schema_id: int | None = None
        self._n_schemas = 0
        self._n_channels = 0
        self._block_schema_id: int | None = None
        self._json_schemas: dict[str, int] = {}
        self._data_time: float | None = None  # latest data time written (s)
        # Data time and wall time (s) at which the next hand-over is due.
        self._due_data = math.inf
        self._due_wall = clock() + period if clock else math.inf
        self._pending = 0
        self.hand_overs = 0
        self._closed = False
        self._rec.hand_over()  # the header and the file metadata are on disk from the start

    @property
    def chunks(self) -> int:
        return self._rec.chunks

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        self._n_schemas += 1
        self._rec.add_schema(self._n_schemas, name, encoding, data)
        return self._n_schemas

    def _channel(self, topic: str, encoding: str, schema_id: int, meta: dict[str, str]) -> int:
        self._n_channels += 1
        self._rec.add_channel(self._n_channels, schema_id, topic, encoding, meta)
        return self._n_channels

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
            self._block_schema_id = self._schema(
                SAMPLE_BLOCK_SCHEMA_NAME, "protobuf", sample_block_descriptor()
            )
        chan_meta = {
            LAYOUT_KEY: LAYOUT_TIME_HISTORY,
            "sample_rate_hz": repr(proto.sample_rate),
            "channels": json_dumps_strict([c.to_dict() for c in proto.channels]),
            # proto.metadata has ``created`` filled in: the time of recording.
            "metadata": json_dumps_strict(proto.metadata),
        }
        cid = self._channel(topic, "protobuf", self._block_schema_id, chan_meta)
        codec = BlockCodec(proto.sample_rate, proto.names, [c.unit for c in proto.channels])
        rows = None if self._block_period_s is None else self._block_period_s * proto.sample_rate
        handle = TimeHistoryTopic(
            topic, cid, proto.sample_rate, proto.channels, codec,
            max_rows=None if rows is None else max(1, round(rows)),
        )  # fmt: skip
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
            sid = self._schema(name, "jsonschema", text.encode())
            self._json_schemas[text] = sid
        cid = self._channel(topic, "json", sid, {LAYOUT_KEY: LAYOUT_RECORDS})
        self._topics[topic] = PlainTopic("records", cid)

    def add_array_topic(self, topic: str, metadata: Mapping[str, str] | None = None) -> None:
        """Declare an array topic: named float64 arrays (``rigctl.Float64Array``).

        Parameters
        ----------
        topic : str
            e.g. ``"/frf/arrays"``.
        metadata : mapping of str to str, optional
            More channel metadata (the layout key is set here).
        """
        self._check_new_topic(topic)
        if self._array_schema_id is None:
            self._array_schema_id = self._schema(ARRAY_SCHEMA_NAME, "protobuf", array_descriptor())
        meta = {**(metadata or {}), LAYOUT_KEY: LAYOUT_ARRAYS}
        cid = self._channel(topic, "protobuf", self._array_schema_id, meta)
        self._topics[topic] = PlainTopic("arrays", cid)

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
        if x.ndim == 1 and h.n_channels == 1:
            x = x.reshape(-1, 1)
        if x.ndim != 2 or x.shape[1] != h.n_channels:
            raise SignalError(
                f"topic {h.topic!r}: a block must have shape (n, {h.n_channels}), got {x.shape}"
            )
        t = float(start_time)
        if not math.isfinite(t):
            raise SignalError(f"topic {h.topic!r}: block start time {start_time!r} is not finite")
        n = len(x)
        if n == 0:
            return
        h.add(t, h.place(t, n), x, self._add_message)
        end = t + n / h.sample_rate
        if self._data_time is None:
            self._data_time = end
            # 1 ns of slack so that k blocks of period/k hand over despite
            # the round-off in k / rate.
            self._due_data = t + self._period - 1e-9
        elif end > self._data_time:
            self._data_time = end
        self._maybe_flush()

    def _add_message(self, h: TimeHistoryTopic, t: float, head: bytes, samples: Any) -> None:
        self._rec.add_message(h.channel_id, h.messages, _to_ns(t), head, samples)
        h.messages += 1
        self._pending += 1

    def _emit_all(self) -> None:
        for h in self._topics.values():
            if isinstance(h, TimeHistoryTopic):
                h.drain(self._add_message)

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
        t = log_time_s if log_time_s is not None else record.get("time_s")
        self._plain_message(topic, "records", t, json_dumps_strict(record).encode())

    def write_array(
        self, topic: str, name: str, array: Any, log_time_s: float | None = None
    ) -> None:
        """Append one named array to an array topic (declared on first use,
        see :meth:`add_array_topic`).

        Parameters
        ----------
        topic, name : str
        array : array_like
            Real values (float64; a complex array needs a trailing ``[re, im]``
            axis), any shape.
        log_time_s : float, optional
            Log time (s), default the latest data time written.
        """
        if self._closed:
            raise InputError(f"{self.path}: the writer is closed")
        if not isinstance(name, str):
            raise InputError(f"topic {topic!r}: an array name must be a string, got {name!r}")
        try:
            data = encode_array(name, array)
        except (TypeError, ValueError) as exc:
            raise InputError(f"topic {topic!r}, array {name!r}: {exc}") from None
        if topic not in self._topics:
            self.add_array_topic(topic)
        self._plain_message(topic, "arrays", log_time_s, data)

    def _plain_message(self, topic: str, kind: str, t: Any, data: bytes) -> None:
        entry = self._topics[topic]
        if not isinstance(entry, PlainTopic) or entry.kind != kind:
            what = entry.kind if isinstance(entry, PlainTopic) else "time-history"
            raise InputError(f"{self.path}: {topic!r} is a {what} topic, not a {kind} topic")
        if not isinstance(t, int | float) or isinstance(t, bool) or not math.isfinite(t):
            t = self._data_time or 0.0
        self._rec.add_message(entry.channel_id, entry.sequence, _to_ns(float(t)), data)
        entry.sequence += 1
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
        data_time = self._data_time
        if (
            (data_time is not None and data_time >= self._due_data)
            or (self._clock is not None and self._clock() >= self._due_wall)
            or self._rec.buffered_bytes >= self._memory_bound
        ):
            self.flush()

    def poll(self) -> None:
        """Hand over what is waiting if the wall-time rule says so (for idle callers)."""
        if self._closed:
            return
        waiting = any(isinstance(h, TimeHistoryTopic) and h.pend_n for h in self._topics.values())
        if self._pending or waiting:
            self._maybe_flush()

    def flush(self) -> None:
        """Hand everything written so far to the operating system now (the
        open chunk grows in place, see :class:`McapWriter`)."""
        if self._closed:
            return
        self._emit_all()
        if self._pending:
            self._rec.hand_over()
            self.hand_overs += 1
            self._pending = 0
        if self._data_time is not None:
            self._due_data = self._data_time + self._period - 1e-9
        if self._clock is not None:
            self._due_wall = self._clock() + self._period

    def close(self) -> None:
        """Write the last chunk, the summary and the footer; safe to call twice."""
        if self._closed:
            return
        self._emit_all()
        self._closed = True
        try:
            self._rec.finish()
        finally:
            self._stream.close()

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        # Even after an error the file is finished: what was written stays readable.
        self.close()
