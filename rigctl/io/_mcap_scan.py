"""Sequential, bounds-checked reading of MCAP records.

The readers of :mod:`rigctl.io.mcap` and :func:`rigctl.io.mcap.recover` walk
the data section record by record with this scanner rather than with the
``mcap`` package's readers, for two reasons: every length in the file is
checked against the bytes actually there (a truncated or bit-flipped file
gives a precise :class:`Corrupt` instead of whatever exception a short read
happens to cause), and recovery needs to know exactly which chunks were
complete. Chunks are checked against their CRC before any message in them is
used. Record layouts follow the MCAP specification (https://mcap.dev/spec).
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

__all__ = [
    "MAGIC",
    "ChannelRec",
    "Corrupt",
    "MessageRec",
    "MetadataRec",
    "ScanStats",
    "SchemaRec",
    "check_magic",
    "read_footer",
    "read_summary",
    "scan",
]

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_METADATA = 0x0C
OP_DATA_END = 0x0F

_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
# rigctl's chunks stay far below this (they close by time); a larger size is
# a damaged length field, and believing it would allocate that much memory.
_MAX_CHUNK_UNCOMPRESSED = 1 << 28


class Corrupt(Exception):
    """A record that cannot be read; ``problem`` says what, ``offset`` where (bytes)."""

    def __init__(self, problem: str, offset: int | None = None) -> None:
        self.problem = problem if offset is None else f"{problem} (at byte {offset})"
        self.offset = offset
        super().__init__(self.problem)


@dataclass
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass
class MessageRec:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: memoryview


@dataclass
class MetadataRec:
    name: str
    metadata: dict[str, str]


@dataclass
class ScanStats:
    """What a lenient scan found: complete chunks, chunks dropped (CRC or
    decoding failure) and why the scan stopped."""

    chunks: int = 0
    bad_chunks: int = 0
    problems: list[str] = field(default_factory=list)
    reached_data_end: bool = False
    stopped_at: int | None = None


class _Cursor:
    """Reads little-endian fields from a bytes-like object, never past ``end``."""

    __slots__ = ("buf", "end", "pos")

    def __init__(self, buf: memoryview, pos: int = 0, end: int | None = None) -> None:
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > self.end:
            raise Corrupt(f"field of {n} bytes runs past the end of its record")
        out = self.buf[self.pos : self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        raw = self.take(self.u32())
        try:
            return bytes(raw).decode("utf-8")
        except UnicodeDecodeError:
            raise Corrupt("a string field is not valid UTF-8") from None

    def string_map(self) -> dict[str, str]:
        size = self.u32()
        sub = _Cursor(self.buf, self.pos, self.pos + size)
        self.take(size)
        out: dict[str, str] = {}
        while sub.pos < sub.end:
            key = sub.string()
            out[key] = sub.string()
        return out


def _parse(opcode: int, body: memoryview):
    """Parse one record body (after opcode and length); unknown opcodes -> None."""
    c = _Cursor(body)
    if opcode == OP_MESSAGE:
        if len(body) < 22:
            raise Corrupt("message record too short")
        channel_id, sequence, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
        return MessageRec(channel_id, sequence, log_time, publish_time, body[22:])
    if opcode == OP_SCHEMA:
        sid = c.u16()
        name = c.string()
        encoding = c.string()
        data = bytes(c.take(c.u32()))
        return SchemaRec(sid, name, encoding, data)
    if opcode == OP_CHANNEL:
        cid = c.u16()
        schema_id = c.u16()
        topic = c.string()
        encoding = c.string()
        return ChannelRec(cid, schema_id, topic, encoding, c.string_map())
    if opcode == OP_METADATA:
        name = c.string()
        return MetadataRec(name, c.string_map())
    return None


def _chunk_records(body: memoryview, offset: int) -> list:
    """The records inside one chunk, after checking its CRC."""
    c = _Cursor(body)
    c.u64()  # message_start_time
    c.u64()  # message_end_time
    uncompressed_size = c.u64()
    crc = c.u32()
    compression = c.string()
    data = c.take(c.u64())
    if uncompressed_size > _MAX_CHUNK_UNCOMPRESSED:
        raise Corrupt(f"chunk claims {uncompressed_size} uncompressed bytes", offset)
    if compression == "":
        raw = data
    elif compression == "zstd":
        import zstandard

        # Streaming decompression: the output grows with the data actually
        # there, never with a (possibly damaged) size in the frame header.
        try:
            raw = zstandard.ZstdDecompressor().decompressobj().decompress(bytes(data))
        except zstandard.ZstdError as exc:
            raise Corrupt(f"zstd chunk does not decompress: {exc}", offset) from None
    elif compression == "lz4":
        import lz4.frame

        try:
            raw = lz4.frame.LZ4FrameDecompressor().decompress(
                bytes(data), max_length=uncompressed_size + 1
            )
        except RuntimeError as exc:
            raise Corrupt(f"lz4 chunk does not decompress: {exc}", offset) from None
    else:
        raise Corrupt(f"chunk compression {compression!r} is not supported", offset)
    raw = memoryview(raw).cast("B")
    if len(raw) != uncompressed_size:
        raise Corrupt(f"chunk holds {len(raw)} bytes but declares {uncompressed_size}", offset)
    if crc and zlib.crc32(raw) != crc:
        raise Corrupt("chunk CRC mismatch (the chunk is damaged)", offset)
    out = []
    pos = 0
    while pos < len(raw):
        if pos + 9 > len(raw):
            raise Corrupt("chunk ends inside a record header", offset)
        opcode, length = struct.unpack_from("<BQ", raw, pos)
        if pos + 9 + length > len(raw):
            raise Corrupt("a record runs past the end of its chunk", offset)
        rec = _parse(opcode, raw[pos + 9 : pos + 9 + length])
        if rec is not None:
            out.append(rec)
        pos += 9 + length
    return out


def check_magic(f: BinaryIO) -> None:
    """Raise :class:`Corrupt` unless the stream starts with the MCAP magic."""
    f.seek(0)
    head = f.read(len(MAGIC))
    if head != MAGIC:
        raise Corrupt("not an MCAP file (the first 8 bytes are not the MCAP magic)")


def read_footer(f: BinaryIO) -> tuple[int, int] | None:
    """``(summary_start, footer_offset)`` of a finished file, or None when the
    file has no footer (unfinished, truncated)."""
    size = os.fstat(f.fileno()).st_size
    if size < 2 * len(MAGIC) + _FOOTER_LEN:
        return None
    f.seek(size - len(MAGIC) - _FOOTER_LEN)
    tail = f.read(len(MAGIC) + _FOOTER_LEN)
    if tail[-len(MAGIC) :] != MAGIC:
        return None
    opcode, length, summary_start, _offsets, _crc = struct.unpack_from("<BQQQI", tail, 0)
    if opcode != OP_FOOTER or length != 20:
        return None
    footer_offset = size - len(MAGIC) - _FOOTER_LEN
    if summary_start > footer_offset:
        raise Corrupt(f"footer points to a summary at byte {summary_start}, past the footer")
    return summary_start, footer_offset


def _iter_top(
    f: BinaryIO, start: int, stop: int, strict: bool, stats: ScanStats, *, skip: tuple = ()
):
    """Yield ``(offset, opcode, body)`` of the top-level records in ``[start, stop)``;
    records with an opcode in ``skip`` are seeked over and yield no body."""
    pos = start
    f.seek(pos)
    while pos < stop:
        head = f.read(9)
        if len(head) < 9:
            if strict:
                raise Corrupt("file ends inside a record header (truncated)", pos)
            stats.problems.append(f"file ends inside a record header at byte {pos}")
            stats.stopped_at = pos
            return
        opcode, length = struct.unpack("<BQ", head)
        if pos + 9 + length > stop:
            if strict:
                raise Corrupt(
                    f"record of {length} bytes (opcode 0x{opcode:02x}) runs past the end of "
                    "the file (truncated)",
                    pos,
                )
            stats.problems.append(
                f"record at byte {pos} (opcode 0x{opcode:02x}) is cut off by the end of the file"
            )
            stats.stopped_at = pos
            return
        if opcode in skip:
            f.seek(length, os.SEEK_CUR)
            yield pos, opcode, None
        else:
            yield pos, opcode, memoryview(f.read(length))
        pos += 9 + length


def scan(
    f: BinaryIO,
    *,
    strict: bool = True,
    stats: ScanStats | None = None,
    stop: int | None = None,
    chunks: bool = True,
) -> Iterator[SchemaRec | ChannelRec | MessageRec | MetadataRec]:
    """Yield the schema, channel, message and metadata records of the data
    section in file order, chunks expanded, ending at the DataEnd record.

    Parameters
    ----------
    f : binary file
        Opened for reading, seekable.
    strict : bool
        True: raise :class:`Corrupt` at the first problem. False (recovery):
        skip damaged chunks, stop quietly at a truncation; ``stats`` tells.
    stats : ScanStats, optional
        Filled with chunk counts and problems.
    stop : int, optional
        Byte offset where the data section ends at the latest (the summary
        start), default the end of the file.
    chunks : bool
        False: skip chunks without reading them (for the metadata records,
        which live outside chunks).
    """
    stats = stats if stats is not None else ScanStats()
    check_magic(f)
    end = os.fstat(f.fileno()).st_size if stop is None else stop
    first = True
    skip = () if chunks else (OP_CHUNK,)
    for offset, opcode, body in _iter_top(f, len(MAGIC), end, strict, stats, skip=skip):
        if first and opcode != OP_HEADER:
            raise Corrupt("the first record is not an MCAP Header", offset)
        first = False
        if opcode == OP_DATA_END:
            stats.reached_data_end = True
            return
        if opcode == OP_FOOTER:
            # A file without a summary has its footer right after DataEnd; a
            # footer here means a writer that skipped DataEnd.
            stats.reached_data_end = True
            return
        if opcode == OP_CHUNK:
            if not chunks:
                continue
            try:
                records = _chunk_records(body, offset)
            except Corrupt as exc:
                if strict:
                    raise
                stats.bad_chunks += 1
                stats.problems.append(exc.problem)
                continue
            stats.chunks += 1
            yield from records
            continue
        try:
            rec = _parse(opcode, body)
        except Corrupt as exc:
            if strict:
                raise Corrupt(exc.problem, offset) from None
            stats.problems.append(f"{exc.problem} (at byte {offset})")
            continue
        if rec is not None:
            yield rec
    if strict and not stats.reached_data_end:
        raise Corrupt("the data section has no DataEnd record (unfinished file)")


def read_summary(f: BinaryIO) -> tuple[dict[int, SchemaRec], dict[int, ChannelRec]] | None:
    """Schemas and channels from the summary section of a finished file, or
    None when the file has no footer or the footer names no summary."""
    footer = read_footer(f)
    if footer is None or footer[0] == 0:
        return None
    summary_start, footer_offset = footer
    schemas: dict[int, SchemaRec] = {}
    channels: dict[int, ChannelRec] = {}
    for offset, opcode, body in _iter_top(f, summary_start, footer_offset, True, ScanStats()):
        if opcode in (OP_SCHEMA, OP_CHANNEL):
            try:
                rec = _parse(opcode, body)
            except Corrupt as exc:
                raise Corrupt(f"summary: {exc.problem}", offset) from None
            if isinstance(rec, SchemaRec):
                schemas[rec.id] = rec
            elif isinstance(rec, ChannelRec):
                channels[rec.id] = rec
    return schemas, channels
