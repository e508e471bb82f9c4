"""ERD road-profile files (UMTRI ERD format as exported by ProVAL).

Layout (text data only)::

    ERDFILEV2.00
    2,17696,1,1,0,0.25                  <- channels, samples per channel, ..., interval
    TITLE   I-94 westbound lane 1
    SHORTNAM left    right
    UNITSNAM m       m
    XUNITS  m
    END
    0.00012  -0.00034
    ...

Line 2 is comma separated; this reader uses field 1 (channels), field 2
(samples per channel) and field 6 (sample interval in ``XUNITS``) and keeps
all fields in ``metadata["erd"]["line2"]``. Keyword lines hold the keyword in
the first 8 characters; per-channel values (``SHORTNAM``, ``UNITSNAM``...) are
8-character columns, or comma separated (rigctl writes commas when a name
does not fit 8 characters). ``END`` closes the header; the data are numbers
separated by blanks or commas, one sample of every channel after the other.

**Profiles are spatial time histories.** A profile read from an ERD file is
a :class:`~rigctl.signals.TimeHistory` whose ``sample_rate`` is *samples per
metre* (``1 / interval``), whose channels have kind ``road`` and whose
metadata say ``axis = "distance"`` and ``x_unit = "m"``; its ``time`` is the
distance along the road (m). Distances in feet, millimetres or kilometres are
converted to metres, and elevations given in mm, in or ft to m (the original
units are kept in ``metadata["erd"]``). An ERD file with ``XUNITS`` in seconds
reads as an ordinary time history (``axis = "time"``). Converting a profile
to time at a vehicle speed is the road module's job.
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from rigctl.errors import FormatError, SignalError
from rigctl.io._rates import interval_text, snap_rate
from rigctl.io._text import read_text
from rigctl.signals import Channel, TimeHistory

__all__ = ["ERD_MAGIC", "read_erd", "write_erd"]

ERD_MAGIC = "ERDFILEV2.00"
#: Length units of the x axis and of elevations, in metres.
_LENGTH_M = {
    "m": 1.0,
    "mm": 1e-3,
    "cm": 1e-2,
    "km": 1e3,
    "ft": 0.3048,
    "in": 0.0254,
    "mi": 1609.344,
}
_TIME_S = {"s": 1.0, "sec": 1.0, "ms": 1e-3}
_PER_CHANNEL = ("SHORTNAM", "LONGNAME", "UNITSNAM", "GENNAME")
_MAX_HEADER_LINES = 10_000


def read_erd(path: str | os.PathLike[str]) -> TimeHistory:
    """Read an ERD file (text data) as a profile or a time history.

    Returns
    -------
    TimeHistory
        For a profile: ``sample_rate`` in samples per metre, channels of kind
        ``road`` in m, ``metadata["axis"] = "distance"``, ``metadata["x_unit"]
        = "m"``.

    Raises
    ------
    FormatError
        Naming the file and what is wrong: no ``ERDFILEV2.00`` magic, a bad
        line 2, no ``END``, a value count that does not match channels x
        samples, a non-numeric or non-finite value.
    """
    p = Path(path)
    text = read_text(p, encoding="latin-1", kind="an ERD file")
    lines = text.splitlines()
    if not lines or lines[0].strip() != ERD_MAGIC:
        first = lines[0][:40] if lines else ""
        raise FormatError(p, f"not an ERD file: line 1 is {first!r}, expected {ERD_MAGIC!r}")
    if len(lines) < 2:
        raise FormatError(p, "truncated: no line 2 (channels, samples, ..., interval)")
    fields = [f.strip() for f in lines[1].split(",")]
    if len(fields) < 6:
        raise FormatError(p, f"line 2 has {len(fields)} fields, expected at least 6: {lines[1]!r}")
    n_channels = _int_field(p, fields[0], "field 1 (channels)")
    n_samples = _int_field(p, fields[1], "field 2 (samples per channel)")
    if n_channels < 1 or n_samples < 1:
        raise FormatError(
            p, f"line 2: {n_channels} channels x {n_samples} samples: both must be >= 1"
        )
    try:
        interval = float(fields[5])
    except ValueError:
        raise FormatError(
            p, f"line 2 field 6 (sample interval) {fields[5]!r} is not a number"
        ) from None
    if not (math.isfinite(interval) and interval > 0):
        raise FormatError(p, f"line 2 field 6 (sample interval) {fields[5]!r} must be > 0")

    keywords: dict[str, str] = {}
    end = None
    for i in range(2, min(len(lines), _MAX_HEADER_LINES)):
        line = lines[i]
        if line.strip().upper() == "END":
            end = i
            break
        key = line[:8].strip().upper()
        if key:
            keywords[key] = line[8:].rstrip()
    if end is None:
        raise FormatError(p, "no END line closes the header")

    x_unit = keywords.get("XUNITS", "m").strip().lower() or "m"
    if x_unit in _LENGTH_M:
        axis, to_si = "distance", _LENGTH_M[x_unit]
    elif x_unit in _TIME_S:
        axis, to_si = "time", _TIME_S[x_unit]
    else:
        known = ", ".join([*_LENGTH_M, *_TIME_S])
        raise FormatError(p, f"XUNITS {x_unit!r} is not a known unit ({known})")
    step = interval * to_si
    if not (math.isfinite(step) and step > 0 and math.isfinite(1.0 / step)):
        raise FormatError(p, f"sample interval {interval!r} {x_unit} is out of range")

    # The value count bounds the channel count before anything is sized by it.
    body = "\n".join(lines[end + 1 :]).replace(",", " ").split()
    expected = n_channels * n_samples
    if len(body) != expected:
        raise FormatError(
            p,
            f"the header announces {n_samples} samples x {n_channels} channels = {expected} "
            f"values, the data have {len(body)}",
        )
    names = _columns(keywords.get("SHORTNAM", ""), n_channels)
    units = _columns(keywords.get("UNITSNAM", ""), n_channels)
    long_names = _columns(keywords.get("LONGNAME", ""), n_channels)
    try:
        values = np.array(body, dtype=np.float64).reshape(n_samples, n_channels)
    except ValueError:
        bad = next(v for v in body if not _is_float(v))
        raise FormatError(p, f"data value {bad[:40]!r} is not a number") from None
    if not np.isfinite(values).all():
        k, j = np.argwhere(~np.isfinite(values))[0]
        raise FormatError(p, f"channel {j + 1}, sample {k}: value {values[k, j]} is not finite")

    channels = []
    used: set[str] = set()
    scale = np.ones(n_channels)
    for j in range(n_channels):
        name = names[j] if names[j] and names[j] not in used else f"profile_{j + 1}"
        if name in used:
            raise FormatError(p, f"channel {j + 1}: name {name!r} is used twice")
        used.add(name)
        unit = units[j]
        if axis == "distance" and unit.lower() in _LENGTH_M:
            scale[j] = _LENGTH_M[unit.lower()]
            unit = "m"
        channels.append(
            Channel(name, unit, "road" if axis == "distance" else "other", long_names[j])
        )
    with np.errstate(over="ignore"):
        values = values * scale
    if not np.isfinite(values).all():
        raise FormatError(p, "elevations overflow when converted to metres")
    metadata = {
        "source": str(p),
        "format": "erd",
        "axis": axis,
        "x_unit": "m" if axis == "distance" else "s",
        "erd": {"line2": fields, "keywords": keywords, "units": units, "x_unit": x_unit},
    }
    if "TITLE" in keywords:
        metadata["title"] = keywords["TITLE"].strip()
    try:
        return TimeHistory(snap_rate(1.0 / step), channels, values, metadata)
    except SignalError as exc:  # pragma: no cover - every cause is checked above
        raise FormatError(p, str(exc)) from None


def _int_field(path: Path, text: str, what: str) -> int:
    try:
        value = float(text)
    except ValueError:
        raise FormatError(path, f"line 2 {what} {text!r} is not a number") from None
    if not value.is_integer():
        raise FormatError(path, f"line 2 {what} {text!r} is not a whole number")
    return int(value)


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _columns(value: str, n: int) -> list[str]:
    """Split a per-channel keyword value into ``n`` cells."""
    if n == 1:
        return [value.strip()]
    if "," in value:
        cells = [c.strip() for c in value.split(",")]
    else:
        cells = [value[i : i + 8].strip() for i in range(0, 8 * n, 8)]
    return (cells + [""] * n)[:n]


def write_erd(path: str | os.PathLike[str], th: TimeHistory, *, title: str | None = None) -> None:
    """Write a profile (or a time history) as an ERD text file.

    A profile (``metadata["axis"] == "distance"``) is written with
    ``XUNITS m`` and interval ``1 / sample_rate`` m; anything else with
    ``XUNITS s``. Values use :func:`repr`, so write -> read is exact for a
    profile in metres.

    Raises
    ------
    FormatError
        For non-finite samples, an empty record, or names and units that
        contain commas.
    """
    p = Path(path)
    if th.n_samples == 0:
        raise FormatError(p, "an ERD file needs at least one sample")
    if not np.isfinite(th.samples).all():
        raise FormatError(p, "ERD cannot store non-finite samples")
    for c in th.channels:
        for what, text in (("name", c.name), ("unit", c.unit), ("description", c.description)):
            if "," in text or "\n" in text:
                raise FormatError(
                    p,
                    f"channel {c.name!r}: {what} {text!r} may not contain "
                    f"commas or line breaks in ERD",
                )
    distance = th.metadata.get("axis") == "distance"
    title = title if title is not None else str(th.metadata.get("title", ""))
    title = re.sub(r"[\r\n]+", " ", title)
    lines = [
        ERD_MAGIC,
        f"{th.n_channels},{th.n_samples},1,1,0,{interval_text(th.sample_rate)}",
        f"{'TITLE':<8}{title}",
        f"{'SHORTNAM':<8}{_cells([c.name for c in th.channels])}",
        f"{'UNITSNAM':<8}{_cells([c.unit for c in th.channels])}",
    ]
    if any(c.description for c in th.channels):
        lines.append(f"{'LONGNAME':<8}{','.join(c.description for c in th.channels)}")
    lines += [f"{'XUNITS':<8}{'m' if distance else 's'}", "END"]
    try:
        with p.open("w", encoding="latin-1", newline="\n") as fh:
            fh.write("\n".join(lines) + "\n")
            for row in th.samples.tolist():
                fh.write(" ".join(repr(v) for v in row) + "\n")
    except UnicodeEncodeError as exc:
        raise FormatError(
            p, f"text that latin-1 cannot hold: {exc.object[exc.start : exc.end]!r}"
        ) from None
    except OSError as exc:
        raise FormatError(p, f"cannot write: {exc.strerror or exc}") from None


def _cells(values: list[str]) -> str:
    # The standard's 8-character columns when everything fits, commas otherwise.
    if all(len(v) < 8 and " " not in v for v in values):
        return "".join(f"{v:<8}" for v in values).rstrip()
    return ",".join(values)
