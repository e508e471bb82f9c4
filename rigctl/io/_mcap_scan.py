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
from io import BufferedReader
from typing import BinaryIO

__all__ = [
    "MAGIC",
    "ChannelRec",
    "ChunkReader",
    "Corrupt",
    "MessageRec",
    "MetadataRec",
    "ScanStats",
    "SchemaRec",
    "check_magic",
    "chunk_payload",
    "scan",
    "scan_top",
]

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_DATA_END = 0x0F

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


def chunk_payload(body: memoryview, offset: int) -> memoryview:
    """The records of one chunk (decompressed), after checking its CRC.

    Parameters
    ----------
    body : memoryview
        The Chunk record after its opcode and length.
    offset : int
        Where the record starts in the file (bytes), for messages.

    Raises
    ------
    Corrupt
        For a damaged chunk.
    """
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
        raw: memoryview | bytes = data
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
    return raw


class ChunkReader:
    """Reads Chunk records one after another into one reused buffer.

    An uncompressed chunk is read in pieces and each piece is added to the
    CRC while it is still in the processor's cache: a chunk read whole and
    checked after runs at the speed of main memory, several times slower
    (``tools/bench/mcap_io.py``). Compressed chunks go through
    :func:`chunk_payload`.
    """

    _PIECE = 1 << 17

    def __init__(self) -> None:
        self._buf = bytearray()

    def read(self, f: BufferedReader, offset: int, length: int) -> memoryview:
        """The records of the chunk at ``offset`` (record length ``length``),
        CRC checked; valid until the next call. The file is left at the end
        of the record.

        Raises
        ------
        Corrupt
            For a damaged or truncated chunk.
        """
        f.seek(offset + 9)
        fixed = 8 + 8 + 8 + 4 + 4  # times, uncompressed size, CRC, compression length
        head = f.read(min(length, fixed))
        if len(head) < fixed:
            raise Corrupt("chunk record too short", offset)
        _t0, _t1, size, crc, name_len = struct.unpack("<QQQII", head)
        if name_len:
            return chunk_payload(memoryview(head + f.read(length - fixed)), offset)
        tail = f.read(8)
        if len(tail) < 8 or fixed + 8 > length:
            raise Corrupt("chunk record too short", offset)
        (records,) = struct.unpack("<Q", tail)
        if records != length - fixed - 8:
            raise Corrupt(f"field of {records} bytes runs past the end of its record", offset)
        if size > _MAX_CHUNK_UNCOMPRESSED:
            raise Corrupt(f"chunk claims {size} uncompressed bytes", offset)
        if size != records:
            raise Corrupt(f"chunk holds {records} bytes but declares {size}", offset)
        if len(self._buf) < records:
            self._buf = bytearray(records)  # a new one: views of the old stay valid
        view = memoryview(self._buf)[:records]
        check = 0
        for a in range(0, records, self._PIECE):
            piece = view[a : a + self._PIECE]
            if f.readinto(piece) != len(piece):
                raise Corrupt("file ends inside a chunk (truncated)", offset)
            check = zlib.crc32(piece, check)
        if crc and check != crc:
            raise Corrupt("chunk CRC mismatch (the chunk is damaged)", offset)
        return view


def _chunk_records(body: memoryview, offset: int) -> list:
    """The records inside one chunk, after checking its CRC."""
    raw = chunk_payload(body, offset)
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


def _iter_top(
    f: BinaryIO, start: int, stop: int, strict: bool, stats: ScanStats, *, skip: tuple = ()
):
    """Yield ``(offset, opcode, body, length)`` of the top-level records in
    ``[start, stop)``; records with an opcode in ``skip`` are not read (body
    None; the caller may read them, the next record is found regardless)."""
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
            yield pos, opcode, None, length
            f.seek(pos + 9 + length)  # wherever the caller left the file
        else:
            yield pos, opcode, memoryview(f.read(length)), length
        pos += 9 + length


def scan_top(
    f: BinaryIO,
    *,
    strict: bool = True,
    stats: ScanStats | None = None,
    stop: int | None = None,
    skip: tuple[int, ...] = (),
) -> Iterator[tuple[int, int, memoryview | None, int]]:
    """Yield ``(offset, opcode, body, length)`` of the top-level records of
    the data section after the Header, ending before the DataEnd record;
    chunks are not opened (see :func:`chunk_payload`, :class:`ChunkReader`),
    records with an opcode in ``skip`` are not read (``body`` None).
    ``strict``, ``stats`` and ``stop`` as for :func:`scan`."""
    stats = stats if stats is not None else ScanStats()
    check_magic(f)
    end = os.fstat(f.fileno()).st_size if stop is None else stop
    first = True
    for offset, opcode, body, length in _iter_top(f, len(MAGIC), end, strict, stats, skip=skip):
        if first:
            if opcode != OP_HEADER:
                raise Corrupt("the first record is not an MCAP Header", offset)
            first = False
            continue
        if opcode in (OP_DATA_END, OP_FOOTER):
            # A file without a summary has its footer right after DataEnd; a
            # footer here means a writer that skipped DataEnd.
            stats.reached_data_end = True
            return
        yield offset, opcode, body, length
    if strict and not stats.reached_data_end:
        raise Corrupt("the data section has no DataEnd record (unfinished file)")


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
    skip = (OP_MESSAGE_INDEX,) if chunks else (OP_CHUNK, OP_MESSAGE_INDEX)
    for offset, opcode, body, _ in scan_top(f, strict=strict, stats=stats, stop=stop, skip=skip):
        if body is None:
            continue
        if opcode == OP_CHUNK:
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
