"""Bulk decoding of a time-history topic: :func:`iter_runs` and :func:`assemble`.

A topic's blocks are stored as consecutive Message records of equal length
(rigctl's codec writes every block of a length alike, and so does any
encoder that writes the fields of each block in one order). Decoding them
one Protobuf message at a time costs a few numpy calls per channel per
block. Instead, the layout of one message is learned by parsing it field by
field (:class:`~rigctl.io._mcap_layout.Layout`): which bytes are the start time, the first sample's
index and each channel's values, and which bytes must be the same in every
block (tags, lengths, names, units, the rate). A run of messages of that
length is then checked against the fixed bytes and decoded with one
structured numpy view over the chunk; any message that does not match is
decoded alone by :func:`rigctl.io._mcap_schema.decode_sample_block`, so
every valid Protobuf encoding is still read, only slower. A chunk's CRC is
checked before any of its messages is used (:func:`chunk_payload`).
"""

from __future__ import annotations

import itertools
import struct
from collections.abc import Generator, Iterator
from io import BufferedReader
from pathlib import Path

import numpy as np

from rigctl.errors import FormatError
from rigctl.io._mcap_layout import HEAD, Layout, Run, learn_layout
from rigctl.io._mcap_scan import (
    OP_CHANNEL,
    OP_CHUNK,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    ChannelRec,
    ChunkReader,
    Corrupt,
    _parse,
    scan_top,
)
from rigctl.io._mcap_schema import WireError, decode_sample_block

__all__ = ["OutOfOrder", "Run", "assemble", "assemble_sorted", "iter_runs"]

_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_CHANNEL = struct.Struct("<H")
_OP_ATTACHMENT = 0x09


class OutOfOrder(Exception):
    """A block before the end of the previous one: out of order or overlapping."""


class _TopicDecoder:
    """Turns the message records of one topic into :class:`Run` s."""

    def __init__(self, path: str | Path, ch: ChannelRec, rate: float, chans: tuple) -> None:
        self.path = path
        self.ch = ch
        self.rate = rate
        self.names = [c.name for c in chans]
        self._names_b = [n.encode() for n in self.names]
        self._units_b = [c.unit.encode() for c in chans]
        self._layouts: dict[int, Layout | None] = {}
        self.count = 0  # messages decoded so far

    def _learned(self, raw: memoryview, at: int, size: int) -> Layout | None:
        layout = learn_layout(raw[at : at + size], self._names_b, self._units_b, self.rate)
        self._layouts[size] = layout
        return layout

    def decode(self, raw: memoryview, at: int, k: int, size: int) -> Iterator[Run]:
        """The ``k`` message records of ``size`` bytes at ``raw[at:]``."""
        cached = size in self._layouts
        layout = self._layouts[size] if cached else self._learned(raw, at, size)
        run = layout.decode(raw, at, k) if layout else None
        if run is None and cached:
            # The cached layout came from other blocks: learn this run's.
            layout = self._learned(raw, at, size)
            run = layout.decode(raw, at, k) if layout else None
        if run is not None:
            run.index = self.count
            self.count += k
            yield run
            return
        for i in range(k):
            yield self._alone(raw[at + i * size + HEAD : at + (i + 1) * size])

    def _alone(self, data: memoryview) -> Run:
        """One message decoded field by field, with the checks that name what
        is wrong with it."""
        i, topic = self.count, self.ch.topic
        try:
            block = decode_sample_block(data)
        except WireError as exc:
            raise FormatError(self.path, f"topic {topic!r}, block {i}: {exc}") from None
        if block.names != self.names:
            raise FormatError(
                self.path,
                f"topic {topic!r}, block {i}: channels {block.names} differ from the "
                f"topic's {self.names}",
            )
        if block.sample_rate != self.rate:
            raise FormatError(
                self.path,
                f"topic {topic!r}, block {i}: sample rate {block.sample_rate!r} Hz differs "
                f"from the topic's {self.rate!r} Hz",
            )
        self.count += 1
        x = block.samples
        first, start = np.array([block.first_sample]), np.array([block.start_time])
        return Run(i, first, start, len(x), x.reshape(1, *x.shape))

    def chunk(self, raw: memoryview, offset: int) -> Iterator[Run]:
        """The topic's runs in one chunk's records (``offset``: the chunk's, for messages)."""
        cid = self.ch.id
        end = len(raw)
        pos = 0
        run_at = run_k = run_size = 0
        while pos < end:
            if pos + 9 > end:
                raise Corrupt("chunk ends inside a record header", offset)
            opcode, length = _RECORD_HEAD.unpack_from(raw, pos)
            stop = pos + 9 + length
            if stop > end:
                raise Corrupt("a record runs past the end of its chunk", offset)
            if opcode == OP_MESSAGE:
                if length < 22:
                    raise Corrupt("message record too short", offset)
                if _MESSAGE_CHANNEL.unpack_from(raw, pos + 9)[0] == cid:
                    size = 9 + length
                    if run_k and size == run_size and pos == run_at + run_k * size:
                        run_k += 1
                    else:
                        if run_k:
                            yield from self.decode(raw, run_at, run_k, run_size)
                        run_at, run_k, run_size = pos, 1, size
            elif opcode == OP_CHANNEL:
                self.check_channel(_parse(opcode, raw[pos + 9 : stop]))
            pos = stop
        if run_k:
            yield from self.decode(raw, run_at, run_k, run_size)

    def check_channel(self, rec: object) -> None:
        if isinstance(rec, ChannelRec) and rec.id == self.ch.id and rec != self.ch:
            raise Corrupt(
                f"the data section and the summary disagree about topic {self.ch.topic!r}"
            )


def iter_runs(
    f: BufferedReader, path: str | Path, ch: ChannelRec, *, rate: float, chans: tuple, data_end: int
) -> Generator[Run, None, None]:
    """The runs of blocks of one time-history topic, in file order.

    Parameters
    ----------
    f : binary file
        The MCAP file, seekable.
    path : str or Path
        For messages.
    ch : ChannelRec
        The topic's channel (from the summary).
    rate : float
        Its sample rate (Hz); chans its channel descriptions.
    data_end : int
        Where the data section ends (bytes).

    Notes
    -----
    The values of a run are views of a buffer that the next chunk reuses:
    use a run before asking for the next one (:meth:`Run.samples` copies).

    Raises
    ------
    FormatError
        For a damaged file or a block that does not belong to the topic.
    """
    dec = _TopicDecoder(path, ch, rate, chans)
    chunks = ChunkReader()
    skip = (OP_CHUNK, OP_MESSAGE_INDEX, OP_METADATA, _OP_ATTACHMENT)
    try:
        for offset, opcode, body, length in scan_top(f, stop=data_end, skip=skip):
            if opcode == OP_CHUNK:
                yield from dec.chunk(chunks.read(f, offset, length), offset)
            elif body is None:  # a record of a kind in ``skip``: not read
                continue
            elif opcode == OP_MESSAGE:  # a message outside chunks (allowed, rare)
                if len(body) < 22:
                    raise Corrupt("message record too short", offset)
                if _MESSAGE_CHANNEL.unpack_from(body)[0] == ch.id:
                    record = memoryview(_RECORD_HEAD.pack(opcode, len(body)) + bytes(body))
                    yield from dec.decode(record, 0, 1, len(record))
            elif opcode == OP_CHANNEL:
                dec.check_channel(_parse(opcode, body))
    except Corrupt as exc:
        raise FormatError(path, exc.problem) from None


def assemble(
    runs: Iterator[Run],
    *,
    n_channels: int,
    rate: float,
    messages: int,
    max_samples: int,
    max_gap_s: float,
    gaps: str,
    topic: str,
    path: str | Path,
) -> tuple[np.ndarray, float, list[list[float]]]:
    """Place the runs of a topic in one array, in file order.

    Parameters
    ----------
    messages, max_samples : int
        The topic's message count (0: unknown) and a bound on its samples:
        room for ``messages`` blocks of the first block's length, at most
        ``max_samples``, is allocated at first (the array grows if needed).
    max_gap_s, gaps
        Missing samples are NaN-filled up to ``max_gap_s`` (s), or refused
        (``gaps="error"``).

    Returns
    -------
    samples : numpy.ndarray, shape (n, n_channels)
        From the first stored block's first sample to the last one's end.
    start_time : float
        Time of the first stored block (s); 0 for an empty topic.
    holes : list of [t_start, t_stop]
        The gaps (s).

    Raises
    ------
    OutOfOrder
        For a block that starts before the previous one ends (the caller
        sorts the blocks, or reports an overlap).
    FormatError
        For a gap that is refused.
    """
    out = np.empty((0, n_channels))
    base: int | None = None
    t0 = 0.0
    pos = 0  # end of the samples placed so far, relative to base
    holes: list[list[float]] = []
    for run in runs:
        n = run.n
        if base is None:
            base, t0 = int(run.first[0]), float(run.start[0])
            capacity = min(messages * n, max_samples // max(1, n_channels))
            out = np.empty((max(capacity, len(run.first) * n), n_channels))
        rel = run.first - base
        breaks = np.flatnonzero(np.diff(rel) != n) + 1 if len(rel) > 1 else ()
        bounds = [0, *breaks, len(rel)]
        for i0, i1 in itertools.pairwise(bounds):
            a = int(rel[i0])
            if a < pos:
                raise OutOfOrder
            if a > pos:
                if gaps == "error" or (a - pos) / rate > max_gap_s:
                    raise FormatError(
                        path,
                        f"topic {topic!r}: samples {pos + base} to {a + base - 1} are missing "
                        f"({(a - pos) / rate:.6g} s)",
                    )
                holes.append([t0 + pos / rate, t0 + a / rate])
            b = a + (i1 - i0) * n
            if b > len(out):
                grown = np.empty((max(b, len(out) + len(out) // 2), n_channels))
                grown[:pos] = out[:pos]
                out = grown
            if a > pos:
                out[pos:a] = np.nan
            run.copy_into(out[a:b].reshape(i1 - i0, n, n_channels), i0, i1)
            pos = b
    return out[:pos], t0, holes


def assemble_sorted(
    f: BufferedReader,
    path: str | Path,
    ch: ChannelRec,
    *,
    rate: float,
    chans: tuple,
    data_end: int,
    gaps: str,
    max_gap_s: float,
) -> tuple[np.ndarray, float, list[list[float]]]:
    """:func:`assemble` for blocks stored out of order (another writer's
    file): all blocks in memory, sorted by their first sample."""
    blocks = [
        (int(run.first[i]), float(run.start[i]), x)
        for run in iter_runs(f, path, ch, rate=rate, chans=chans, data_end=data_end)
        for i, x in enumerate(run.samples())
    ]
    blocks.sort(key=lambda b: b[0])
    t0, base = blocks[0][1], blocks[0][0]
    parts: list[np.ndarray] = []
    holes: list[list[float]] = []
    pos = base
    for first, _start, x in blocks:
        if first < pos:
            raise FormatError(
                path,
                f"topic {ch.topic!r}: the block at sample {first} overlaps the previous one, "
                f"which ends at sample {pos}",
            )
        if first > pos:
            if gaps == "error" or (first - pos) / rate > max_gap_s:
                raise FormatError(
                    path,
                    f"topic {ch.topic!r}: samples {pos} to {first - 1} are missing "
                    f"({(first - pos) / rate:.6g} s)",
                )
            parts.append(np.full((first - pos, len(chans)), np.nan))
            holes.append([t0 + (pos - base) / rate, t0 + (first - base) / rate])
        parts.append(x)
        pos = first + len(x)
    return np.concatenate(parts, axis=0), t0, holes
