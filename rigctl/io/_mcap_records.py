"""The MCAP record layer of rigctl's writer: header, schemas, channels,
messages in chunks with their message indexes, metadata, and the summary and
footer of a finished file, laid out as the MCAP specification says
(https://mcap.dev/spec) and as the ``mcap`` package's own writer does.

rigctl writes its records itself rather than through :class:`mcap.writer.Writer`
for two reasons. Speed: a message costs a struct pack and a buffer append here,
against building record objects there (figures: ``tools/bench/mcap_io.py``,
``docs/notes/mcap-io.md``). And crash safety without small chunks:
an uncompressed chunk **grows in place**. Each :meth:`RecordWriter.hand_over`
appends the messages written since the last one to the file and then rewrites
the chunk's header to cover them, so the file always ends in a complete,
CRC-checked chunk (followed at most by whole message records, which the
specification allows outside chunks, when the process dies between the two
writes). A chunk is closed, and its message indexes written, at the first
hand-over after it reached ``chunk_size`` bytes. A compressed chunk cannot grow,
so with compression every hand-over closes the chunk.

Not thread-safe; one writer per file.
"""

from __future__ import annotations

import os
import struct
import zlib
from array import array
from collections.abc import Mapping
from typing import Any, BinaryIO

from rigctl.io._mcap_scan import (
    MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
)

__all__ = ["COMPRESSIONS", "RecordWriter"]

OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_STATISTICS = 0x0B
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E

#: Chunk compressions this writer knows (the MCAP names; "" is none).
COMPRESSIONS = ("", "zstd", "lz4")

# opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
# opcode, record length, start time, end time, uncompressed size, CRC,
# compression name length (0: none), records length
_PLAIN_CHUNK_HEAD = struct.Struct("<BQQQQIIQ")
_RECORD_HEAD = struct.Struct("<BQ")


def _string(s: str) -> bytes:
    raw = s.encode("utf-8")
    return struct.pack("<I", len(raw)) + raw


def _string_map(items: Mapping[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in items.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD_HEAD.pack(opcode, len(body)) + body


def _compress(kind: str, data: bytes) -> bytes:
    if kind == "zstd":
        import zstandard

        return zstandard.ZstdCompressor().compress(data)
    import lz4.frame

    return lz4.frame.compress(data)


class RecordWriter:
    """Writes the records of one MCAP file to a binary stream.

    Parameters
    ----------
    stream : binary file
        Opened for writing at offset 0, unbuffered (``open(path, "wb",
        buffering=0)``): every hand-over is one write to the operating system.
        It must support ``fileno()`` (the chunk header is rewritten in place
        with ``os.pwrite``).
    compression : {"", "zstd", "lz4"}
    chunk_size : int
        Bytes (uncompressed) at which the open chunk is closed at the next
        hand-over; 0 closes it at every hand-over.
    """

    def __init__(self, stream: BinaryIO, *, compression: str = "", chunk_size: int) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"unknown chunk compression {compression!r}")
        self._stream = stream
        self._fd = stream.fileno()
        self._compression = compression
        self.chunk_size = chunk_size
        self._pos = 0  # bytes in the file (what has been written)
        self._top = bytearray()  # top-level records not written yet
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._channel_ids: set[int] = set()
        self._metadata_index: list[bytes] = []
        self._chunk_index: list[bytes] = []
        self._message_count = 0
        self._counts: dict[int, int] = {}
        self._first_time: int | None = None
        self._last_time = 0
        self.chunks = 0
        self._new_chunk()

    def _new_chunk(self) -> None:
        self._open = False  # the chunk has a message
        self._recs = bytearray()  # records of the open chunk not written yet
        self._size = 0  # bytes of records in the open chunk
        self._start: int | None = None  # file offset of the chunk once on disk
        self._crc = 0
        self._t0 = 0
        self._t1 = 0
        self._index: dict[int, array] = {}

    # -- records before and between chunks ----------------------------------------

    def start(self, profile: str, library: str) -> None:
        """The magic and the Header record (written at the first hand-over)."""
        self._top += MAGIC + _record(OP_HEADER, _string(profile) + _string(library))

    def add_schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        """A Schema record; ids are the caller's (1, 2, ...)."""
        body = struct.pack("<H", schema_id) + _string(name) + _string(encoding)
        rec = _record(OP_SCHEMA, body + struct.pack("<I", len(data)) + data)
        self._schemas.append(rec)
        self._add_definition(rec)

    def add_channel(
        self,
        channel_id: int,
        schema_id: int,
        topic: str,
        message_encoding: str,
        metadata: Mapping[str, str],
    ) -> None:
        """A Channel record; ``metadata`` values are strings."""
        body = struct.pack("<HH", channel_id, schema_id) + _string(topic)
        rec = _record(OP_CHANNEL, body + _string(message_encoding) + _string_map(metadata))
        self._channels.append(rec)
        self._channel_ids.add(channel_id)
        self._add_definition(rec)

    def _add_definition(self, rec: bytes) -> None:
        # Inside the open chunk (the messages that follow may be read from it
        # alone), else at top level before the next chunk.
        if self._open:
            self._recs += rec
            self._size += len(rec)
        else:
            self._top += rec

    def add_metadata(self, name: str, metadata: Mapping[str, str]) -> None:
        """A Metadata record (top level: it closes the open chunk first)."""
        if self._open:
            self.hand_over(close=True)
        rec = _record(OP_METADATA, _string(name) + _string_map(metadata))
        offset = self._pos + len(self._top)
        self._top += rec
        self._metadata_index.append(
            _record(0x0D, struct.pack("<QQ", offset, len(rec)) + _string(name))
        )

    # -- messages --------------------------------------------------------------------

    def add_message(
        self, channel_id: int, sequence: int, log_time: int, data: bytes, more: Any = b""
    ) -> None:
        """A Message record in the open chunk: ``data`` followed by ``more``
        (bytes or a one-dimensional byte view, appended without an
        intermediate copy); ``log_time`` (ns) is also its publish time. Called
        once per stored block: keep it lean."""
        if not self._open:
            self._open = True
            self._t0 = self._t1 = log_time
        elif log_time < self._t0:
            self._t0 = log_time
        elif log_time > self._t1:
            self._t1 = log_time
        offset = self._size
        size = len(data) + len(more)
        recs = self._recs
        recs += _MESSAGE_HEAD.pack(
            OP_MESSAGE, 22 + size, channel_id, sequence & 0xFFFFFFFF, log_time, log_time
        )
        recs += data
        if more:
            recs += more
        self._size = offset + 31 + size
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = array("Q")
        index.append(log_time)
        index.append(offset)

    @property
    def buffered_bytes(self) -> int:
        """Bytes written since the last hand-over (held in memory)."""
        return len(self._recs) + len(self._top)

    # -- writing out ---------------------------------------------------------------

    def _write(self, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(data)
        while view:
            n = self._stream.write(view)
            view = view[n:]
        self._pos += len(data)

    def _chunk_head(self, records_len: int) -> bytes:
        return _PLAIN_CHUNK_HEAD.pack(
            OP_CHUNK, 8 + 8 + 8 + 4 + 4 + 8 + records_len,
            self._t0, self._t1, records_len, self._crc, 0, records_len,
        )  # fmt: skip

    def hand_over(self, close: bool = False) -> None:
        """Write everything added so far to the file (the operating system
        holds it from here on), closing the open chunk when it has reached
        ``chunk_size``, when it is compressed, or when ``close`` is true."""
        if self._recs:
            self._crc = zlib.crc32(self._recs, self._crc)
        close = close or self._compression != "" or self._size >= self.chunk_size
        if not self._open:
            # Definitions without a message yet stay at top level.
            self._top += self._recs
            self._new_chunk()
            if self._top:
                self._write(self._top)
                self._top = bytearray()
            return
        if self._compression:
            self._write_compressed_chunk()
        elif self._start is None:
            # The chunk's first piece: header and records in one write.
            self._start = self._pos + len(self._top)
            self._write(self._top + self._chunk_head(self._size) + self._recs)
            self._top = bytearray()
        elif self._recs:
            # Records first, then the header that covers them: a process that
            # dies between the two leaves a complete chunk followed by whole
            # message records, both readable.
            self._write(self._recs)
            os.pwrite(self._fd, self._chunk_head(self._size), self._start)
        self._recs = bytearray()
        if close:
            self._close_chunk()

    def _write_compressed_chunk(self) -> None:
        data = _compress(self._compression, bytes(self._recs))
        body = struct.pack("<QQQI", self._t0, self._t1, self._size, self._crc)
        body += _string(self._compression) + struct.pack("<Q", len(data))
        self._start = self._pos + len(self._top)
        self._write(self._top + _RECORD_HEAD.pack(OP_CHUNK, len(body) + len(data)) + body + data)
        self._top = bytearray()
        self._stored = len(data)

    def _close_chunk(self) -> None:
        assert self._start is not None
        chunk_len = self._pos - self._start
        index_start = self._pos
        offsets = bytearray()
        indexes = bytearray()
        for cid, entries in self._index.items():
            self._counts[cid] = self._counts.get(cid, 0) + len(entries) // 2
            self._message_count += len(entries) // 2
            offsets += struct.pack("<HQ", cid, index_start + len(indexes))
            pairs = entries.tobytes()
            indexes += _record(OP_MESSAGE_INDEX, struct.pack("<HI", cid, len(pairs)) + pairs)
        self._write(indexes)
        stored = self._stored if self._compression else self._size
        self._chunk_index.append(
            _record(
                OP_CHUNK_INDEX,
                struct.pack("<QQQQ", self._t0, self._t1, self._start, chunk_len)
                + struct.pack("<I", len(offsets))
                + offsets
                + struct.pack("<Q", len(indexes))
                + _string(self._compression)
                + struct.pack("<QQ", stored, self._size),
            )
        )
        if self._first_time is None or self._t0 < self._first_time:
            self._first_time = self._t0
        self._last_time = max(self._last_time, self._t1)
        self.chunks += 1
        self._new_chunk()

    # -- the end -------------------------------------------------------------------

    def finish(self) -> None:
        """Close the open chunk and write DataEnd, the summary and the footer."""
        self.hand_over(close=True)
        self._write(_record(OP_DATA_END, struct.pack("<I", 0)))  # no data-section CRC
        summary_start = self._pos
        summary = bytearray()
        groups: list[tuple[int, int, int]] = []

        def group(opcode: int, records: list[bytes]) -> None:
            start = summary_start + len(summary)
            for rec in records:
                summary.extend(rec)
            groups.append((opcode, start, summary_start + len(summary) - start))

        group(OP_SCHEMA, self._schemas)
        group(OP_CHANNEL, self._channels)
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(self._counts.items()))
        stats = struct.pack(
            "<QHIIIIQQI",
            self._message_count, len(self._schemas), len(self._channels), 0,
            len(self._metadata_index), self.chunks, self._first_time or 0, self._last_time,
            len(counts),
        )  # fmt: skip
        group(OP_STATISTICS, [_record(OP_STATISTICS, stats + counts)])
        group(OP_CHUNK_INDEX, self._chunk_index)
        group(OP_METADATA_INDEX, self._metadata_index)
        offsets_start = summary_start + len(summary)
        for opcode, start, length in groups:
            summary += _record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, start, length))
        footer_head = struct.pack("<BQQQ", OP_FOOTER, 20, summary_start, offsets_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._write(summary + footer_head + struct.pack("<I", crc) + MAGIC)
