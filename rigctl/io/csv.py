"""CSV time-history files: a time column and one column per channel.

The layout a spreadsheet or a plotting tool reads directly::

    time,middle_lvdt,rear_lvdt
    s,m,m
    0.0,0.0012,-0.0003
    0.001,0.0013,-0.0002

Row 1 names the columns (the first is ``time``), row 2 gives the units (the
time unit is ``s``; a file without a unit row is accepted when row 2 is
numeric). A road profile (``metadata["axis"] == "distance"``, see
:mod:`rigctl.io.erd`) has a first column ``distance`` in ``m`` instead.
Samples are written with :func:`repr`, the shortest text that reads back as
the same float64, so write -> read is exact.

Optional comment rows before the header keep what plain CSV cannot hold;
other programs see them as comments and rigctl writes them:
``#kind,<kind per channel>``, ``#description,<text per channel>`` and
``#sample_rate_hz,<rate>`` (the rate recomputed from a printed time column can
miss the original by an ulp). Other ``#`` rows are ignored.
"""

from __future__ import annotations

import csv as _csv
import io
import math
import os
from pathlib import Path

import numpy as np

from rigctl.errors import FormatError, SignalError
from rigctl.io._text import read_text
from rigctl.signals import CHANNEL_KINDS, Channel, TimeHistory

__all__ = ["read_csv", "write_csv"]

_TIME_NAMES = ("time", "time_s", "t")
#: First-column name of a road profile (metres along the road).
_DISTANCE_NAME = "distance"


def read_csv(path: str | os.PathLike[str]) -> TimeHistory:
    """Read a CSV time history.

    Parameters
    ----------
    path : path-like
        A ``.csv`` file with a time column (s) and named channel columns.

    Returns
    -------
    TimeHistory
        Sample rate from the time column (Hz), start time its first value (s).

    Raises
    ------
    FormatError
        Naming the file and the line: no time column, a missing or extra
        column, a value that is not a number or not finite, a time column
        that is not strictly increasing and uniform.
    """
    p = Path(path)
    text = read_text(p, encoding="utf-8-sig", kind="a CSV file", encoding_name="UTF-8")
    if "\0" in text:
        raise FormatError(p, "contains NUL bytes: not a text CSV file")
    try:
        rows = [(i, r) for i, r in enumerate(_csv.reader(io.StringIO(text)), start=1) if r]
    except _csv.Error as exc:
        raise FormatError(p, f"malformed CSV: {exc}") from None

    notes: dict[str, list[str]] = {}
    while rows and rows[0][1][0].lstrip().startswith("#"):
        _, row = rows.pop(0)
        notes[row[0].strip().lstrip("#").strip().lower()] = [c.strip() for c in row[1:]]
    if not rows:
        raise FormatError(p, "empty: no header row")
    line, header = rows.pop(0)
    header = [h.strip() for h in header]
    distance = header[0].lower() == _DISTANCE_NAME
    if header[0].lower() not in _TIME_NAMES and not distance:
        raise FormatError(
            p,
            f"line {line}: the first column is {header[0]!r}, expected a time column "
            f"({' or '.join(_TIME_NAMES)}) or {_DISTANCE_NAME!r} for a road profile",
        )
    names = header[1:]
    if not names:
        raise FormatError(p, f"line {line}: no channel columns after the time column")
    if any(not n for n in names):
        raise FormatError(p, f"line {line}: column {names.index('') + 2} has no name")
    width = len(header)

    units = [""] * len(names)
    if rows and not _numeric(rows[0][1]):
        line, unit_row = rows.pop(0)
        if len(unit_row) != width:
            raise FormatError(
                p, f"line {line}: the unit row has {len(unit_row)} columns, the header {width}"
            )
        time_unit = unit_row[0].strip()
        want = "m" if distance else "s"
        if time_unit not in (want, ""):
            raise FormatError(p, f"line {line}: {header[0]} unit {time_unit!r} is not {want!r}")
        units = [u.strip() for u in unit_row[1:]]

    for line, row in rows:
        if len(row) != width:
            raise FormatError(p, f"line {line}: {len(row)} columns, the header has {width}")
    try:
        values = np.array([r for _, r in rows], dtype=np.float64).reshape(len(rows), width)
    except ValueError:
        _raise_bad_cell(p, rows, header)
    if not np.isfinite(values).all():
        k, j = np.argwhere(~np.isfinite(values))[0]
        raise FormatError(
            p,
            f"line {rows[k][0]}, column {header[j]!r}: value {rows[k][1][j].strip()!r} is "
            f"not finite",
        )

    channels = _channels(p, names, units, notes)
    metadata: dict[str, str] = {"source": str(p), "format": "csv"}
    if distance:
        metadata.update(axis="distance", x_unit="m")
    try:
        th = TimeHistory.from_time_column(values[:, 0], channels, values[:, 1:], metadata)
    except SignalError as exc:
        raise FormatError(p, str(exc)) from None
    if notes.get("sample_rate_hz"):
        th = _with_noted_rate(p, th, notes["sample_rate_hz"][0])
    return th


def _raise_bad_cell(path: Path, rows: list[tuple[int, list[str]]], header: list[str]) -> None:
    # The vectorised parse failed: find the first offending cell for the message.
    for line, row in rows:
        for j, cell in enumerate(row):
            try:
                float(cell)
            except ValueError:
                raise FormatError(
                    path, f"line {line}, column {header[j]!r}: {cell.strip()!r} is not a number"
                ) from None
    raise FormatError(path, "a value is not a number")


def _numeric(row: list[str]) -> bool:
    try:
        for cell in row:
            float(cell)
    except ValueError:
        return False
    return True


def _channels(
    path: Path, names: list[str], units: list[str], notes: dict[str, list[str]]
) -> list[Channel]:
    kinds = notes.get("kind", [])
    descriptions = notes.get("description", [])
    out = []
    for i, name in enumerate(names):
        kind = kinds[i] if i < len(kinds) and kinds[i] in CHANNEL_KINDS else "other"
        desc = descriptions[i] if i < len(descriptions) else ""
        out.append(Channel(name, units[i], kind, desc))
    seen = [c.name for c in out]
    if len(set(seen)) != len(seen):
        dup = sorted({n for n in seen if seen.count(n) > 1})
        raise FormatError(path, f"duplicate column names {dup}")
    return out


def _with_noted_rate(path: Path, th: TimeHistory, text: str) -> TimeHistory:
    try:
        rate = float(text)
    except ValueError:
        raise FormatError(path, f"#sample_rate_hz {text!r} is not a number") from None
    if not (math.isfinite(rate) and rate > 0):
        raise FormatError(path, f"#sample_rate_hz {text!r} must be finite and > 0")
    # The note may only refine the time column, never contradict it.
    if abs(rate - th.sample_rate) > 1e-6 * th.sample_rate:
        raise FormatError(
            path, f"#sample_rate_hz {rate:g} contradicts the time column ({th.sample_rate:.9g} Hz)"
        )
    return th.replace(sample_rate=rate)


def write_csv(path: str | os.PathLike[str], th: TimeHistory) -> None:
    """Write a time history as CSV (time column in s, repr-exact floats).

    Non-finite samples are written as ``nan``/``inf`` text, which
    :func:`read_csv` refuses: a recording of a failing sensor can be looked
    at in a spreadsheet but not played back.

    Raises
    ------
    FormatError
        When the file cannot be written or a channel is named like the time
        column.
    """
    p = Path(path)
    if any(n.lower() in (*_TIME_NAMES, _DISTANCE_NAME) for n in th.names):
        raise FormatError(p, f"a channel may not be named like the time column: {th.names}")
    t = th.time
    try:
        with p.open("w", newline="", encoding="utf-8") as fh:
            w = _csv.writer(fh, lineterminator="\n")
            w.writerow(["#kind", *(c.kind for c in th.channels)])
            if any(c.description for c in th.channels):
                w.writerow(["#description", *(c.description for c in th.channels)])
            w.writerow(["#sample_rate_hz", repr(th.sample_rate)])
            distance = th.metadata.get("axis") == "distance"
            w.writerow([_DISTANCE_NAME if distance else "time", *th.names])
            w.writerow(["m" if distance else "s", *(c.unit for c in th.channels)])
            for ti, row in zip(t, th.samples, strict=True):
                fh.write(repr(float(ti)))
                for v in row.tolist():
                    fh.write("," + repr(v))
                fh.write("\n")
    except OSError as exc:
        raise FormatError(p, f"cannot write: {exc.strerror or exc}") from None
