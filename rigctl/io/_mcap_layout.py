"""The byte layout of one length of ``rigctl.SampleBlock`` message records,
learned from one record by :func:`learn_layout` (which bytes are the start
time, the first sample's index and each channel's values, and which must be
the same in every block), and the :class:`Run` of blocks a layout decodes
with one structured numpy view (:mod:`rigctl.io._mcap_blocks`)."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rigctl.io._mcap_schema import WireError, _iter_fields

__all__ = ["HEAD", "MAX_VARINT", "Layout", "Run", "learn_layout"]

# Message record: opcode and length (9 bytes), channel id (2), sequence (4),
# log and publish time (8 each); the message data follows.
HEAD = 31
# A varint of this many bytes holds 63 bits: larger first-sample indices
# are decoded one message at a time.
MAX_VARINT = 9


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


class Layout:
    """Where the fields of one length of ``rigctl.SampleBlock`` records are,
    learned from one record (see :func:`learn_layout`)."""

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


def learn_layout(
    record: memoryview, names: list[bytes], units: list[bytes], rate: float
) -> Layout | None:
    """The layout of one Message record (header included) holding a
    ``rigctl.SampleBlock`` of the topic's channels and rate, in either layout;
    None when the message is anything else (repeated fields, other channels
    or rate, values split over several fields...): then it is decoded alone."""
    data = record[HEAD:]
    regions = [(11, HEAD)]  # sequence, log time, publish time vary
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
                    regions.append((HEAD + a, HEAD + b))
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
                    regions.append((HEAD + seen[3][0], HEAD + seen[3][1]))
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
    if first_end - first_at > MAX_VARINT:
        return None
    layout = Layout()
    layout.size = len(record)
    layout.n = n
    mask = np.ones(len(record), bool)
    for a, b in regions:
        mask[a:b] = False
    layout.fixed_at = np.flatnonzero(mask)
    layout.fixed = np.frombuffer(record, np.uint8)[layout.fixed_at].copy()
    layout.first_len = first_end - first_at
    layout.first_at = HEAD + first_at
    layout.has_start = "start" in at
    layout.rows = "samples" in at
    spec: list[tuple[str, Any, int]] = []
    if layout.has_start:
        spec.append(("start", "<f8", HEAD + at["start"][0]))
    if layout.rows:
        spec.append(("samples", ("<f8", (n, n_chan)), HEAD + at["samples"][0]))
    spec += [(f"c{j}", ("<f8", (n,)), HEAD + a) for j, (a, _b) in enumerate(columns)]
    layout.dtype = np.dtype(
        {
            "names": [name for name, _, _ in spec],
            "formats": [fmt for _, fmt, _ in spec],
            "offsets": [off for _, _, off in spec],
            "itemsize": len(record),
        }
    )
    return layout
