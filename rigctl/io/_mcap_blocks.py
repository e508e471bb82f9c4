"""Bulk decoding of a time-history topic: :func:`iter_runs` and :func:`assemble`.

A topic's blocks are stored as consecutive Message records of equal length
(rigctl's codec writes every block of a length alike, and so does any
encoder that writes the fields of each block in one order). Decoding them
one Protobuf message at a time costs a few numpy calls per channel per
block. Instead, the layout of one message is learned by parsing it field by
field (:class:`_Layout`): which bytes are the start time, the first sample's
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
from dataclasses import dataclass
from io import BufferedReader
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from rigctl.errors import FormatError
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
from rigctl.io._mcap_schema import WireError, _iter_fields, decode_sample_block

__all__ = ["OutOfOrder", "Run", "assemble", "assemble_sorted", "iter_runs"]

# Message record: opcode and length (9 bytes), channel id (2), sequence (4),
# log and publish time (8 each); the message data follows.
_HEAD = 31
_RECORD_HEAD = struct.Struct("<BQ")
_MESSAGE_CHANNEL = struct.Struct("<H")
_OP_ATTACHMENT = 0x09
# A varint of this many bytes holds 63 bits: larger first-sample indices
# are decoded one message at a time.
_MAX_VARINT = 9


@dataclass
class Run:
    """Consecutive stored blocks of one topic, all of ``n`` samples.

    Attributes
    ----------
    index : int
        Number of the run's first block among the topic's messages (file order).
    first : numpy.ndarray of int64, shape (k,)
        Index of each block's first sample in the record.
    start : numpy.ndarray of float64, shape (k,)
        Time of each block's first sample (s).
    n : int
        Samples per channel in each block.
    values : numpy.ndarray, shape (k, n, n_channels), or list of (k, n) arrays
        The float64 samples (views into the chunk when possible): one array
        for layout ``time_history/2``, one per channel for ``/1``.
    """

    index: int
    first: np.ndarray
    start: np.ndarray
    n: int
    values: np.ndarray | list[np.ndarray]

    def copy_into(self, out: np.ndarray, i0: int = 0, i1: int | None = None) -> None:
        """Copy blocks ``i0:i1`` into ``out`` of shape (i1 - i0, n, n_channels)."""
        if isinstance(self.values, np.ndarray):
            out[...] = self.values[i0:i1]
        else:
            for j, col in enumerate(self.values):
                out[:, :, j] = col[i0:i1]

    def samples(self) -> np.ndarray:
        """The blocks as a new array of shape (k, n, n_channels)."""
        if isinstance(self.values, np.ndarray):
            return self.values.copy()
        out = np.empty((len(self.first), self.n, len(self.values)))
        self.copy_into(out)
        return out


class OutOfOrder(Exception):
    """A block before the end of the previous one: out of order or overlapping."""


class _Layout:
    """Where the fields of one length of ``rigctl.SampleBlock`` records are,
    learned from one record (see :func:`_learn`)."""

    __slots__ = (
        "dtype", "first_at", "first_len", "fixed", "fixed_at", "has_start", "n", "rows", "size",
    )  # fmt: skip
    dtype: np.dtype[np.void]  # one record: start, samples or c0, c1, ... at their offsets
    first_at: int
    first_len: int
    fixed: npt.NDArray[np.uint8]
    fixed_at: npt.NDArray[np.intp]
    has_start: bool
    n: int
    rows: bool
    size: int

    def decode(self, raw: memoryview, at: int, k: int) -> Run | None:
        """The ``k`` records at ``raw[at:]`` as a run, or None when one of them
        differs from the learned layout in a fixed byte or a malformed varint."""
        size = self.size
        rows = np.frombuffer(raw, np.uint8, k * size, at).reshape(k, size)
        if not (rows[:, self.fixed_at] == self.fixed).all():
            return None
        if self.first_len:
            digits = rows[:, self.first_at : self.first_at + self.first_len]
            if not (digits[:, -1] < 0x80).all() or not (digits[:, :-1] >= 0x80).all():
                return None
            first = (digits[:, 0] & 0x7F).astype(np.int64)
            for i in range(1, self.first_len):
                first |= (digits[:, i] & 0x7F).astype(np.int64) << (7 * i)
        else:
            first = np.zeros(k, np.int64)  # proto3 leaves a zero out
        recs = np.frombuffer(raw, self.dtype, k, at)
        start = recs["start"] if self.has_start else np.zeros(k)
        if self.rows:
            values: np.ndarray | list[np.ndarray] = recs["samples"]
        else:
            values = [recs[name] for name in self.dtype.names or () if name[0] == "c"]
        return Run(0, first, start, self.n, values)


_SCALARS = {(1, 1): "start", (2, 1): "rate", (3, 0): "first", (4, 0): "n", (6, 2): "samples"}


def _learn(
    record: memoryview, names: list[bytes], units: list[bytes], rate: float
) -> _Layout | None:
    """The layout of one Message record (header included) holding a
    ``rigctl.SampleBlock`` of the topic's channels and rate, in either layout;
    None when the message is anything else (repeated fields, other channels
    or rate, values split over several fields...): then it is decoded alone."""
    data = record[_HEAD:]
    regions = [(11, _HEAD)]  # sequence, log time, publish time vary
    at: dict[str, tuple[int, int]] = {}
    n_declared: int | None = None
    columns: list[tuple[int, int]] = []
    n_chan = 0
    try:
        for field, wire, value, a, b in _iter_fields(data, 0, len(data)):
            key = _SCALARS.get((field, wire))
            if key is not None:
                if key in at:
                    return None
                at[key] = (a, b)
                if key == "rate" and struct.unpack_from("<d", data, a)[0] != rate:
                    return None
                if key == "n":
                    n_declared = value
                elif key != "rate":
                    regions.append((_HEAD + a, _HEAD + b))
            elif field == 5 and wire == 2:
                seen: dict[int, tuple[int, int]] = {}
                for cf, cw, _cv, ca, cb in _iter_fields(data, a, b):
                    if cf in (1, 2, 3):
                        if cf in seen or cw != 2:
                            return None
                        seen[cf] = (ca, cb)
                name = bytes(data[slice(*seen[1])]) if 1 in seen else b""
                unit = bytes(data[slice(*seen[2])]) if 2 in seen else b""
                if n_chan >= len(names) or name != names[n_chan] or unit != units[n_chan]:
                    return None
                n_chan += 1
                if 3 in seen:
                    columns.append(seen[3])
                    regions.append((_HEAD + seen[3][0], _HEAD + seen[3][1]))
            elif field in (1, 2, 3, 4, 5, 6):
                return None  # a known field with an unexpected wire type
    except WireError:
        return None
    if n_chan != len(names) or not n_chan:
        return None
    if "samples" in at:  # layout /2: every channel's name and unit, no values
        if columns:
            return None
        width = at["samples"][1] - at["samples"][0]
        n, rest = divmod(width, 8 * n_chan)
    else:  # layout /1: each channel's values
        widths = {b - a for a, b in columns}
        if len(columns) != n_chan or len(widths) != 1:
            return None
        n, rest = divmod(widths.pop(), 8)
    if n == 0 or rest or (n_declared is not None and n_declared != n):
        return None
    first_at, first_end = at.get("first", (0, 0))
    if first_end - first_at > _MAX_VARINT:
        return None
    layout = _Layout()
    layout.size = len(record)
    layout.n = n
    mask = np.ones(len(record), bool)
    for a, b in regions:
        mask[a:b] = False
    layout.fixed_at = np.flatnonzero(mask)
    layout.fixed = np.frombuffer(record, np.uint8)[layout.fixed_at].copy()
    layout.first_len = first_end - first_at
    layout.first_at = _HEAD + first_at
    layout.has_start = "start" in at
    layout.rows = "samples" in at
    spec: list[tuple[str, Any, int]] = []
    if layout.has_start:
        spec.append(("start", "<f8", _HEAD + at["start"][0]))
    if layout.rows:
        spec.append(("samples", ("<f8", (n, n_chan)), _HEAD + at["samples"][0]))
    spec += [(f"c{j}", ("<f8", (n,)), _HEAD + a) for j, (a, _b) in enumerate(columns)]
    layout.dtype = np.dtype(
        {
            "names": [name for name, _, _ in spec],
            "formats": [fmt for _, fmt, _ in spec],
            "offsets": [off for _, _, off in spec],
            "itemsize": len(record),
        }
    )
    return layout


class _TopicDecoder:
    """Turns the message records of one topic into :class:`Run` s."""

    def __init__(self, path: str | Path, ch: ChannelRec, rate: float, chans: tuple) -> None:
        self.path = path
        self.ch = ch
        self.rate = rate
        self.names = [c.name for c in chans]
        self._names_b = [n.encode() for n in self.names]
        self._units_b = [c.unit.encode() for c in chans]
        self._layouts: dict[int, _Layout | None] = {}
        self.count = 0  # messages decoded so far

    def _learned(self, raw: memoryview, at: int, size: int) -> _Layout | None:
        layout = _learn(raw[at : at + size], self._names_b, self._units_b, self.rate)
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
            yield self._alone(raw[at + i * size + _HEAD : at + (i + 1) * size])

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
