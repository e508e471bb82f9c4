"""RPC III time-history files (``.rsp`` responses, ``.drv`` drives, ``.tim``).

RPC III is the exchange format of drive-file iteration software (MTS RPC,
nCode): the lab's targets, drives and responses already live in it. A file is
a sequence of fixed 512-byte blocks. The header is ``NUM_HEADER_BLOCKS``
blocks of four 128-byte records, each a 32-byte keyword and a 96-byte value,
ASCII, NUL padded; the first three records are ``FORMAT``,
``NUM_HEADER_BLOCKS`` and ``NUM_PARAMS``. The data follow group by group and,
inside a group, channel by channel, ``PTS_PER_GROUP`` samples each, as int16
counts times ``SCALE.CHAN_n`` (``DATA_TYPE = SHORT_INTEGER``, the default) or
float32 (``FLOATING_POINT``). The sample count is ``FRAMES * PTS_PER_FRAME``;
the padding of the last group is trimmed.

Mapping to :class:`~rigctl.signals.TimeHistory`:

- channel name = ``DESC.CHAN_n`` (``chan_n`` when blank or repeated), unit =
  ``UNITS.CHAN_n``, description = ``DESC.CHAN_n``;
- every other header key is kept, as text, in ``metadata["rpc3"]``;
- keys this module adds so that its own files round-trip exactly (other
  readers ignore them): ``RIGCTL_KIND.CHAN_n`` and ``RIGCTL_DESC.CHAN_n``
  (channel kind and description), ``RIGCTL_POINTS`` (the true sample count
  when it is not a whole number of frames: the last frame is padded by
  holding the final value), ``RIGCTL_START_TIME`` (s) and
  ``RIGCTL_SAMPLE_RATE`` (Hz, only for the rare rate that no printed
  ``DELTA_T`` reproduces exactly), ``RIGCTL_AXIS = distance`` for a road
  profile (``DELTA_T`` then in m, see :mod:`rigctl.io.erd`).

``SCALE.CHAN_n`` multiplies float32 data too when present; the writer stores
1.0 for float32 files, so either reading of the standard gives the same
numbers.

The header's records are parsed and built in :mod:`rigctl.io._rpc3_header`;
this module reads and writes the data and maps them to channels.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from rigctl.errors import FormatError, SignalError
from rigctl.io._rates import snap_rate
from rigctl.io._rpc3_header import BLOCK_BYTES, as_float, as_int, header_for, parse_header
from rigctl.signals import CHANNEL_KINDS, MAX_TIME_S, Channel, TimeHistory

__all__ = [
    "DEFAULT_INT_FULL_SCALE",
    "read_rpc3",
    "read_rpc3_header",
    "write_rpc3",
]

#: Full-scale int16 count when ``INT_FULL_SCALE`` is absent (the RPC III default).
DEFAULT_INT_FULL_SCALE = 32752

_BYTE_ORDER: dict[str, Literal["<", ">"]] = {
    "BINARY_IEEE_LITTLE_END": "<",
    "BINARY_IEEE_BIG_END": ">",
    "BINARY": "<",
}
_DTYPE = {"SHORT_INTEGER": "i2", "FLOATING_POINT": "f4"}
# --------------------------------------------------------------------------- header


def read_rpc3_header(path: str | os.PathLike[str]) -> dict[str, str]:
    """The header of an RPC III file as ``{key: value}`` text, in file order;
    raises :class:`FormatError` when it is not a readable RPC III file."""
    p = Path(path)
    return parse_header(_read_bytes(p), p)


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise FormatError(path, "file not found") from None
    except IsADirectoryError:
        raise FormatError(path, "is a directory, not an RPC III file") from None
    except OSError as exc:
        raise FormatError(path, f"cannot read: {exc.strerror or exc}") from None


# --------------------------------------------------------------------------- reader


def read_rpc3(path: str | os.PathLike[str]) -> TimeHistory:
    """Read an RPC III time-history file.

    Parameters
    ----------
    path : path-like
        An ``.rsp``, ``.drv`` or ``.tim`` file, binary (little- or big-endian).

    Returns
    -------
    TimeHistory
        Samples in engineering units (``int16 * SCALE.CHAN_n`` or float32),
        sample rate ``1 / DELTA_T`` (Hz), partial last group trimmed.

    Raises
    ------
    FormatError
        Naming the file and what is wrong: a bad magic, a missing or invalid
        key, data shorter than the header announces, non-finite samples.
    """
    p = Path(path)
    raw = _read_bytes(p)
    header = parse_header(raw, p)

    fmt = header["FORMAT"]
    if fmt == "ASCII":
        raise FormatError(p, "FORMAT = ASCII RPC III files are not supported (binary only)")
    if fmt not in _BYTE_ORDER:
        raise FormatError(p, f"FORMAT = {fmt!r} is not one of {', '.join([*_BYTE_ORDER, 'ASCII'])}")
    file_type = header.get("FILE_TYPE", "TIME_HISTORY")
    if file_type != "TIME_HISTORY":
        raise FormatError(p, f"FILE_TYPE = {file_type!r}: only TIME_HISTORY files are supported")
    data_type = header.get("DATA_TYPE", "SHORT_INTEGER")
    if data_type not in _DTYPE:
        raise FormatError(p, f"DATA_TYPE = {data_type!r} is not one of {', '.join(_DTYPE)}")
    for key in ("CHANNELS", "DELTA_T", "PTS_PER_FRAME", "PTS_PER_GROUP", "FRAMES"):
        if key not in header:
            raise FormatError(p, f"the header has no {key} key")
    n_channels = as_int(header["CHANNELS"], "CHANNELS", p, minimum=1)
    if n_channels > len(header):
        raise FormatError(p, f"CHANNELS = {n_channels} but the header has only {len(header)} keys")
    delta_t = as_float(header["DELTA_T"], "DELTA_T", p)
    if delta_t <= 0 or not math.isfinite(1.0 / delta_t):
        raise FormatError(p, f"DELTA_T = {header['DELTA_T']!r} must be a positive time step (s)")
    pts_per_frame = as_int(header["PTS_PER_FRAME"], "PTS_PER_FRAME", p, minimum=1)
    pts_per_group = as_int(header["PTS_PER_GROUP"], "PTS_PER_GROUP", p, minimum=1)
    frames = as_int(header["FRAMES"], "FRAMES", p, minimum=0)
    if "INT_FULL_SCALE" in header:
        as_int(header["INT_FULL_SCALE"], "INT_FULL_SCALE", p, minimum=1)
    n_samples = frames * pts_per_frame
    if "RIGCTL_POINTS" in header:
        points = as_int(header["RIGCTL_POINTS"], "RIGCTL_POINTS", p, minimum=0)
        if points > n_samples or points <= n_samples - pts_per_frame:
            raise FormatError(
                p, f"RIGCTL_POINTS = {points} is not within the last frame of {n_samples} samples"
            )
        n_samples = points
    rate = snap_rate(1.0 / delta_t)
    if "RIGCTL_SAMPLE_RATE" in header:
        noted = as_float(header["RIGCTL_SAMPLE_RATE"], "RIGCTL_SAMPLE_RATE", p)
        if not abs(noted - rate) <= 1e-9 * rate:
            raise FormatError(
                p, f"RIGCTL_SAMPLE_RATE = {noted!r} contradicts DELTA_T = {header['DELTA_T']}"
            )
        rate = noted
    start_time = 0.0
    if "RIGCTL_START_TIME" in header:
        start_time = as_float(header["RIGCTL_START_TIME"], "RIGCTL_START_TIME", p)
    reach = abs(start_time) + n_samples * delta_t
    if not reach <= MAX_TIME_S:
        start = f" from RIGCTL_START_TIME = {header['RIGCTL_START_TIME']}" if start_time else ""
        raise FormatError(
            p,
            f"DELTA_T = {header['DELTA_T']} s over {n_samples} samples{start} reaches "
            f"{reach:.4g} s, past the {MAX_TIME_S:.4g} s that MCAP's uint64 nanosecond times "
            "can hold",
        )

    n_groups = -(-frames * pts_per_frame // pts_per_group)
    item = np.dtype(_DTYPE[data_type]).itemsize
    offset = int(header["NUM_HEADER_BLOCKS"]) * BLOCK_BYTES
    need = n_groups * pts_per_group * n_channels * item
    have = len(raw) - offset
    if have < need:
        raise FormatError(
            p,
            f"truncated data: {have} bytes after the header, {frames} frames of {pts_per_frame} "
            f"points x {n_channels} channels in {n_groups} groups of {pts_per_group} need {need}",
        )

    channels, scales = _channels(header, n_channels, data_type, p)
    dtype = np.dtype(_DTYPE[data_type]).newbyteorder(_BYTE_ORDER[fmt])
    if n_groups == 0:  # FRAMES = 0; the group size must not size an empty array
        samples = np.zeros((0, n_channels))
    else:
        counts = np.frombuffer(raw, dtype=dtype, count=need // item, offset=offset)
        # (group, channel, point) -> (sample, channel)
        grouped = counts.reshape(n_groups, n_channels, pts_per_group).transpose(0, 2, 1)
        with np.errstate(over="ignore", invalid="ignore"):
            samples = grouped.reshape(-1, n_channels)[:n_samples].astype(np.float64) * scales
    if samples.size and not np.isfinite(samples).all():
        row, col = np.argwhere(~np.isfinite(samples))[0]
        raise FormatError(
            p,
            f"channel {col + 1} ({channels[col].name!r}) has a non-finite sample "
            f"({samples[row, col]}) at sample {row}",
        )
    consumed = {
        "FORMAT",
        "NUM_HEADER_BLOCKS",
        "NUM_PARAMS",
        "CHANNELS",
        "DELTA_T",
        "RIGCTL_POINTS",
        "RIGCTL_START_TIME",
        "RIGCTL_SAMPLE_RATE",
        "RIGCTL_AXIS",
    }
    consumed |= {
        f"{k}.CHAN_{i}"
        for k in ("DESC", "UNITS", "SCALE", "RIGCTL_KIND", "RIGCTL_DESC")
        for i in range(1, n_channels + 1)
    }
    metadata: dict[str, Any] = {
        "source": str(p),
        "format": "rpc3",
        "rpc3": {k: v for k, v in header.items() if k not in consumed},
    }
    if header.get("RIGCTL_AXIS") == "distance":
        metadata.update(axis="distance", x_unit="m")
    try:
        return TimeHistory(rate, channels, samples, metadata, start_time=start_time)
    except SignalError as exc:  # pragma: no cover - every cause is checked above
        raise FormatError(p, str(exc)) from None


def _channels(
    header: Mapping[str, str], n_channels: int, data_type: str, path: Path
) -> tuple[list[Channel], np.ndarray]:
    channels: list[Channel] = []
    scales = np.ones(n_channels)
    used: set[str] = set()
    for i in range(1, n_channels + 1):
        key = f"SCALE.CHAN_{i}"
        if key in header:
            scales[i - 1] = as_float(header[key], key, path)
        elif data_type == "SHORT_INTEGER":
            raise FormatError(path, f"the header has no {key} for integer data")
        desc = header.get(f"DESC.CHAN_{i}", "")
        name = desc if desc and desc not in used else f"chan_{i}"
        if name in used:
            raise FormatError(path, f"channel {i}: name {name!r} is used twice")
        used.add(name)
        kind = header.get(f"RIGCTL_KIND.CHAN_{i}", "other")
        if kind not in CHANNEL_KINDS:
            kind = "other"
        description = header.get(f"RIGCTL_DESC.CHAN_{i}", desc)
        channels.append(Channel(name, header.get(f"UNITS.CHAN_{i}", ""), kind, description))
    return channels, scales


# --------------------------------------------------------------------------- writer


def write_rpc3(
    path: str | os.PathLike[str],
    th: TimeHistory,
    *,
    data_type: Literal["int16", "float32"] = "int16",
    byteorder: Literal["little", "big"] = "little",
    pts_per_frame: int = 1024,
    frames_per_group: int = 2,
    int_full_scale: int = DEFAULT_INT_FULL_SCALE,
    time_type: str | None = None,
) -> None:
    """Write a time history as an RPC III file.

    Parameters
    ----------
    path : path-like
        Output file (``.rsp``, ``.drv``, ``.tim``).
    th : TimeHistory
        The data; samples must be finite.
    data_type : {"int16", "float32"}
        ``int16``: ``SHORT_INTEGER`` counts with a per-channel scale chosen so
        that ``max |x|`` maps to ``int_full_scale`` (error at most half a
        count, ``scale / 2``). ``float32``: ``FLOATING_POINT``.
    byteorder : {"little", "big"}
        ``BINARY_IEEE_LITTLE_END`` or ``BINARY_IEEE_BIG_END``.
    pts_per_frame, frames_per_group : int
        Layout; a group holds ``pts_per_frame * frames_per_group`` points per
        channel. A partial last frame is padded by holding the final value and
        the true count is kept in ``RIGCTL_POINTS``.
    int_full_scale : int
        Count that ``max |x|`` maps to (1..32767), default 32752.
    time_type : str, optional
        ``TIME_TYPE`` (``RESPONSE``, ``DRIVE``...); default from
        ``metadata["rpc3"]`` or the extension (``.drv`` -> ``DRIVE``).

    Raises
    ------
    FormatError
        For non-finite samples, a bad option, or a name, unit or description
        longer than a 96-byte header value.
    """
    p = Path(path)
    if data_type not in ("int16", "float32"):
        raise FormatError(p, f"data_type {data_type!r} is not 'int16' or 'float32'")
    if byteorder not in ("little", "big"):
        raise FormatError(p, f"byteorder {byteorder!r} is not 'little' or 'big'")
    if not 1 <= int_full_scale <= 32767:
        raise FormatError(p, f"int_full_scale {int_full_scale} must be within 1..32767")
    if pts_per_frame < 1 or frames_per_group < 1:
        raise FormatError(p, "pts_per_frame and frames_per_group must be >= 1")
    x = th.samples
    if x.size and not np.isfinite(x).all():
        row, col = np.argwhere(~np.isfinite(x))[0]
        raise FormatError(
            p,
            f"channel {th.names[col]!r} has a non-finite sample at index {row}: RPC III "
            f"cannot store it",
        )
    if data_type == "float32" and x.size and np.abs(x).max() > np.finfo(np.float32).max:
        raise FormatError(p, "samples exceed the float32 range")

    n, n_ch = x.shape
    frames = -(-n // pts_per_frame)
    pts_per_group = pts_per_frame * frames_per_group
    n_groups = -(-frames // frames_per_group)
    padded = np.zeros((n_groups * pts_per_group, n_ch))
    padded[:n] = x
    if n:
        padded[n : frames * pts_per_frame] = x[-1]  # hold: no step at the end of a drive

    if data_type == "int16":
        peak = np.abs(x).max(axis=0) if n else np.zeros(n_ch)
        scales = np.where(peak > 0, peak / int_full_scale, 1.0)
        counts = np.rint(padded / scales)
        data = np.clip(counts, -32768, 32767).astype(np.int16)
    else:
        scales = np.ones(n_ch)
        data = padded.astype(np.float32)
    bo: Literal["<", ">"] = "<" if byteorder == "little" else ">"
    groups = data.reshape(n_groups, pts_per_group, n_ch).transpose(0, 2, 1)
    body = np.ascontiguousarray(groups).astype(data.dtype.newbyteorder(bo)).tobytes()

    header = header_for(
        th,
        p,
        data_type=data_type,
        byteorder=byteorder,
        pts_per_frame=pts_per_frame,
        pts_per_group=pts_per_group,
        frames=frames,
        int_full_scale=int_full_scale,
        scales=scales,
        time_type=time_type,
    )
    try:
        with p.open("wb") as fh:
            fh.write(header)
            fh.write(body)
            tail = (len(header) + len(body)) % BLOCK_BYTES
            if tail:
                fh.write(b"\0" * (BLOCK_BYTES - tail))
    except OSError as exc:
        raise FormatError(p, f"cannot write: {exc.strerror or exc}") from None
