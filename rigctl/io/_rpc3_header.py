"""The RPC III header: ``NUM_HEADER_BLOCKS`` blocks of 512 bytes, four
128-byte records each (a 32-byte ASCII keyword, a 96-byte value, NUL
padded), parsed into ``{key: value}`` text and built from a time history
(:mod:`rigctl.io.rpc3` reads and writes the data)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rigctl.errors import FormatError
from rigctl.io._rates import interval_text
from rigctl.signals import TimeHistory

__all__ = [
    "BLOCK_BYTES",
    "KEY_BYTES",
    "RECORD_BYTES",
    "VALUE_BYTES",
    "as_float",
    "as_int",
    "header_for",
    "parse_header",
]

BLOCK_BYTES = 512
RECORD_BYTES = 128
KEY_BYTES = 32
VALUE_BYTES = RECORD_BYTES - KEY_BYTES
# Keys this module computes on write; a passed-through header must not repeat them.
_STRUCTURAL = {
    "FORMAT",
    "NUM_HEADER_BLOCKS",
    "NUM_PARAMS",
    "FILE_TYPE",
    "DATA_TYPE",
    "CHANNELS",
    "DELTA_T",
    "PTS_PER_FRAME",
    "PTS_PER_GROUP",
    "FRAMES",
    "INT_FULL_SCALE",
    "PARTITIONS",
    "HALF_FRAMES",
    "RIGCTL_POINTS",
    "RIGCTL_START_TIME",
    "RIGCTL_SAMPLE_RATE",
    "RIGCTL_AXIS",
}
_PER_CHANNEL = (
    "DESC",
    "UNITS",
    "SCALE",
    "UPPER_LIMIT",
    "LOWER_LIMIT",
    "MAP",
    "RIGCTL_KIND",
    "RIGCTL_DESC",
    "PART",
    "PART.NCHAN_",
)


def parse_header(raw: bytes, path: Path) -> dict[str, str]:
    """The header records as ``{key: value}`` in file order."""
    if len(raw) < BLOCK_BYTES:
        raise FormatError(
            path, f"truncated: {len(raw)} bytes, an RPC III header needs at least {BLOCK_BYTES}"
        )
    expected = ("FORMAT", "NUM_HEADER_BLOCKS", "NUM_PARAMS")
    for i, want in enumerate(expected):
        # The magic check comes first: a PNG or a zip must be called "not RPC III".
        field = raw[i * RECORD_BYTES : i * RECORD_BYTES + KEY_BYTES].split(b"\0", 1)[0]
        key = field.decode("latin-1").strip()
        if key != want:
            raise FormatError(
                path,
                f"not an RPC III file: header record {i + 1} is {key[:32]!r}, expected {want!r}",
            )
    first = [_record(raw, i, path) for i in range(3)]
    n_blocks = as_int(first[1][1], "NUM_HEADER_BLOCKS", path, minimum=1)
    n_params = as_int(first[2][1], "NUM_PARAMS", path, minimum=3)
    capacity = n_blocks * BLOCK_BYTES // RECORD_BYTES
    if n_params > capacity:
        raise FormatError(
            path,
            f"NUM_PARAMS = {n_params} does not fit in NUM_HEADER_BLOCKS = {n_blocks} "
            f"(at most {capacity} records)",
        )
    if len(raw) < n_blocks * BLOCK_BYTES:
        raise FormatError(
            path,
            f"truncated inside the header: {len(raw)} bytes, NUM_HEADER_BLOCKS = {n_blocks} "
            f"needs {n_blocks * BLOCK_BYTES}",
        )
    header: dict[str, str] = {}
    for i in range(n_params):
        key, value = first[i] if i < 3 else _record(raw, i, path)
        if not key:
            raise FormatError(path, f"header record {i + 1} of {n_params} has an empty key")
        if key in header:
            raise FormatError(path, f"header key {key!r} appears twice (record {i + 1})")
        header[key] = value
    return header


def _record(raw: bytes, i: int, path: Path) -> tuple[str, str]:
    rec = raw[i * RECORD_BYTES : (i + 1) * RECORD_BYTES]
    key_bytes = rec[:KEY_BYTES].split(b"\0", 1)[0]
    try:
        key = key_bytes.decode("ascii").strip()
    except UnicodeDecodeError:
        raise FormatError(path, f"header record {i + 1} has a key that is not ASCII text") from None
    if not key.isprintable():
        raise FormatError(path, f"header record {i + 1} has a key with control characters")
    # Values are free text (descriptions, units): latin-1 accepts any byte.
    value = rec[KEY_BYTES:].split(b"\0", 1)[0].decode("latin-1").strip()
    return key, value


def as_int(text: str, key: str, path: Path, *, minimum: int = 0) -> int:
    try:
        value = int(text)
    except ValueError:
        raise FormatError(path, f"{key} = {text!r} is not an integer") from None
    if value < minimum:
        raise FormatError(path, f"{key} = {value} must be >= {minimum}")
    return value


def as_float(text: str, key: str, path: Path) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FormatError(path, f"{key} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise FormatError(path, f"{key} = {text!r} is not finite")
    return value


def header_for(
    th: TimeHistory,
    path: Path,
    *,
    data_type: str,
    byteorder: str,
    pts_per_frame: int,
    pts_per_group: int,
    frames: int,
    int_full_scale: int,
    scales: np.ndarray,
    time_type: str | None,
) -> bytes:
    stored = th.metadata.get("rpc3")
    passthrough = stored if isinstance(stored, dict) else {}
    if time_type is None:
        time_type = str(
            passthrough.get("TIME_TYPE")
            or ("DRIVE" if path.suffix.lower() == ".drv" else "RESPONSE")
        )
    records: list[tuple[str, str]] = [
        ("FORMAT", "BINARY_IEEE_LITTLE_END" if byteorder == "little" else "BINARY_IEEE_BIG_END"),
        ("NUM_HEADER_BLOCKS", ""),  # filled in below
        ("NUM_PARAMS", ""),
        ("FILE_TYPE", "TIME_HISTORY"),
        ("TIME_TYPE", time_type),
        ("DATA_TYPE", "SHORT_INTEGER" if data_type == "int16" else "FLOATING_POINT"),
        ("DELTA_T", interval_text(th.sample_rate)),
        ("CHANNELS", str(th.n_channels)),
        ("PTS_PER_FRAME", str(pts_per_frame)),
        ("PTS_PER_GROUP", str(pts_per_group)),
        ("FRAMES", str(frames)),
        ("INT_FULL_SCALE", str(int_full_scale)),
        ("PARTITIONS", "1"),
        ("PART.CHAN_1", "1"),
        ("PART.NCHAN_1", str(th.n_channels)),
        ("HALF_FRAMES", "0"),
    ]
    if 1.0 / float(records[6][1]) != th.sample_rate:
        # No float64 interval has exactly this reciprocal: keep the rate itself.
        records.append(("RIGCTL_SAMPLE_RATE", repr(th.sample_rate)))
    if th.n_samples != frames * pts_per_frame:
        records.append(("RIGCTL_POINTS", str(th.n_samples)))
    if th.start_time != 0.0:
        records.append(("RIGCTL_START_TIME", repr(th.start_time)))
    if th.metadata.get("axis") == "distance":
        records.append(("RIGCTL_AXIS", "distance"))  # a road profile: DELTA_T is in m
    for i, (c, scale) in enumerate(zip(th.channels, scales, strict=True), start=1):
        records += [
            (f"DESC.CHAN_{i}", c.name),
            (f"UNITS.CHAN_{i}", c.unit),
            (f"SCALE.CHAN_{i}", repr(float(scale))),
            (f"UPPER_LIMIT.CHAN_{i}", "1.0"),
            (f"LOWER_LIMIT.CHAN_{i}", "-1.0"),
            (f"MAP.CHAN_{i}", str(i)),
            (f"RIGCTL_KIND.CHAN_{i}", c.kind),
            (f"RIGCTL_DESC.CHAN_{i}", c.description),
        ]
    written = {k for k, _ in records}
    for key, value in passthrough.items():
        key = str(key)
        base = key.split(".CHAN_", 1)[0].rstrip("0123456789")
        # Statistics and per-channel keys describe the old data, not this.
        if (
            key in written
            or key in _STRUCTURAL
            or base in _PER_CHANNEL
            or key.startswith("NCODE_STAT")
        ):
            continue
        records.append((key, str(value)))
    n_blocks = -(-len(records) // (BLOCK_BYTES // RECORD_BYTES))
    records[1] = ("NUM_HEADER_BLOCKS", str(n_blocks))
    records[2] = ("NUM_PARAMS", str(len(records)))
    out = bytearray(n_blocks * BLOCK_BYTES)
    for i, (key, value) in enumerate(records):
        kb = _encode(key, KEY_BYTES, "key", key, path)
        vb = _encode(value, VALUE_BYTES, "value of", key, path)
        out[i * RECORD_BYTES : i * RECORD_BYTES + len(kb)] = kb
        start = i * RECORD_BYTES + KEY_BYTES
        out[start : start + len(vb)] = vb
    return bytes(out)


def _encode(text: str, size: int, what: str, key: str, path: Path) -> bytes:
    # Keys are ASCII by the standard; values are read as latin-1, so write them so.
    try:
        raw = text.encode("ascii" if what == "key" else "latin-1")
    except UnicodeEncodeError:
        raise FormatError(
            path, f"{what} {key!r} has characters RPC III cannot hold: {text!r}"
        ) from None
    if "\0" in text:
        raise FormatError(path, f"{what} {key!r} contains a NUL character")
    if len(raw) > size:
        raise FormatError(
            path, f"{what} {key!r} is {len(raw)} characters, RPC III allows {size}: {text!r}"
        )
    return raw
