"""The wire format of rigctl's live data over Zenoh (``docs/monitoring.md``).

Every key expression carries UTF-8 JSON, except ``samples``, whose payload is

====================  =========================================================
bytes                 content
====================  =========================================================
0-3                   ``b"RGS1"`` (magic and format version)
4-7                   ``H``: length of the JSON header in bytes, uint32 little-endian
8 .. 8+H              the JSON header (UTF-8), see :func:`encode_samples`
8+H .. end            ``n_samples * n_columns`` float64, little-endian,
                      row-major (sample 0 of every column, then sample 1, ...)
====================  =========================================================

A subscriber in any language can decode it with a JSON parser and a cast of
the byte tail to doubles. The columns are all measured channels in the rig's
order, then the setpoint channels; the header lists them with the same
channel descriptions (:meth:`rigctl.signals.Channel.to_dict`) the MCAP
recordings store, so the two cannot drift apart.

The module is pure (bytes in, bytes out): no sockets, no Zenoh.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import FormatError
from rigctl.jsonsafe import to_jsonable

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.signals import Channel

__all__ = [
    "EVENT_FORMAT",
    "INFO_FORMAT",
    "ITERATION_FORMAT",
    "SAMPLES_FORMAT",
    "SAMPLES_MAGIC",
    "STATE_FORMAT",
    "SampleHeader",
    "decode_json",
    "decode_samples",
    "encode_json",
    "encode_samples",
    "rig_info",
]

SAMPLES_MAGIC = b"RGS1"
SAMPLES_FORMAT = "rigctl.samples/1"
STATE_FORMAT = "rigctl.state/1"
EVENT_FORMAT = "rigctl.event/1"
ITERATION_FORMAT = "rigctl.iteration/1"
INFO_FORMAT = "rigctl.info/1"
_PREFIX = struct.Struct("<4sI")
#: Header keys every samples payload carries (the header may hold more).
_REQUIRED = ("format", "seq", "start_time_s", "sample_rate_hz", "n_samples", "channels")


def encode_json(obj: Mapping[str, Any]) -> bytes:
    """One JSON object as UTF-8 bytes (NaN and inf as ``null``)."""
    return json.dumps(to_jsonable(obj), separators=(",", ":"), allow_nan=False).encode()


def decode_json(payload: bytes, what: str = "payload") -> dict[str, Any]:
    """Parse a JSON-object payload.

    Raises
    ------
    FormatError
        When the bytes are not UTF-8 JSON or not an object.
    """
    try:
        obj = json.loads(bytes(payload).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(what, f"not a UTF-8 JSON object: {exc}") from None
    if not isinstance(obj, dict):
        raise FormatError(what, f"expected a JSON object, got {type(obj).__name__}")
    return obj


class SampleHeader:
    """Static part of the samples header for one run, serialised once.

    The per-block fields are spliced in front of the pre-encoded channel list,
    so the publisher's worker does not re-encode ~1 kB of channel descriptions
    for every block.

    Parameters
    ----------
    rig_name : str
    sample_rate_hz : float
    channels : sequence of Channel
        All columns: measured channels, then setpoints.
    run : int
        Run number within the publishing session (1, 2, ...).
    run_id : str
        Unique id of the run (restarts of ``seq`` belong to a new run).
    """

    def __init__(
        self,
        rig_name: str,
        sample_rate_hz: float,
        channels: Sequence[Channel],
        run: int,
        run_id: str,
    ) -> None:
        self.n_columns = len(channels)
        self._tail = encode_json(
            {
                "rig": rig_name,
                "run": int(run),
                "run_id": run_id,
                "sample_rate_hz": float(sample_rate_hz),
                "dtype": "<f8",
                "layout": "row-major",
                "channels": [c.to_dict() for c in channels],
            }
        )[1:]  # drop "{": it continues the per-block part below

    def header_bytes(
        self,
        seq: int,
        start_time_s: float,
        n_samples: int,
        *,
        phase: str,
        status: int,
        wall_time_s: float,
    ) -> bytes:
        head = (
            f'{{"format":"{SAMPLES_FORMAT}","seq":{int(seq)},"start_time_s":{float(start_time_s)!r},'
            f'"n_samples":{int(n_samples)},"phase":{json.dumps(phase)},"status":{int(status)},'
            f'"wall_time_s":{float(wall_time_s)!r},'
        )
        return head.encode() + self._tail


def encode_samples(header: bytes, rows: np.ndarray) -> bytes:
    """Frame a samples payload: magic, header length, header, float64 rows.

    Parameters
    ----------
    header : bytes
        UTF-8 JSON header (from :meth:`SampleHeader.header_bytes`).
    rows : numpy.ndarray, shape (n_samples, n_columns)
        Values in the channels' units; written little-endian, row-major.
    """
    data = np.ascontiguousarray(rows, dtype="<f8")
    return _PREFIX.pack(SAMPLES_MAGIC, len(header)) + header + data.tobytes()


def decode_samples(payload: bytes) -> tuple[dict[str, Any], np.ndarray]:
    """Decode a samples payload.

    Returns
    -------
    header : dict
        ``seq``, ``start_time_s`` (s), ``sample_rate_hz`` (Hz), ``n_samples``,
        ``channels`` (list of channel descriptions), ``phase``, ``status``,
        ``wall_time_s`` (Unix time of the block's last sample, s), ``run``,
        ``run_id``, ``rig``.
    rows : numpy.ndarray, shape (n_samples, n_columns)
        float64.

    Raises
    ------
    FormatError
        For a wrong magic, a truncated payload, a header without the required
        keys or a data length that does not match the header.
    """
    buf = bytes(payload)
    if len(buf) < _PREFIX.size:
        raise FormatError("samples payload", f"{len(buf)} bytes is shorter than the 8-byte prefix")
    magic, n_head = _PREFIX.unpack_from(buf)
    if magic != SAMPLES_MAGIC:
        raise FormatError("samples payload", f"magic {magic!r} is not {SAMPLES_MAGIC!r}")
    end = _PREFIX.size + n_head
    if end > len(buf):
        raise FormatError(
            "samples payload", f"header of {n_head} bytes runs past the end ({len(buf)} bytes)"
        )
    header = decode_json(buf[_PREFIX.size : end], "samples header")
    missing = [k for k in _REQUIRED if k not in header]
    if missing:
        raise FormatError("samples header", f"missing keys {missing}")
    if header["format"] != SAMPLES_FORMAT:
        raise FormatError(
            "samples header", f"format {header['format']!r} is not {SAMPLES_FORMAT!r}"
        )
    n, m = int(header["n_samples"]), len(header["channels"])
    tail = len(buf) - end
    if tail != 8 * n * m:
        raise FormatError(
            "samples payload",
            f"{tail} data bytes, expected {8 * n * m} for {n} samples x {m} channels",
        )
    rows = np.frombuffer(buf, dtype="<f8", count=n * m, offset=end).reshape(n, m)
    return header, rows.astype(np.float64, copy=True)


def rig_info(rig: RigConfig, *, key_prefix: str, version: str) -> dict[str, Any]:
    """The rig description the ``info`` queryable answers with.

    Parameters
    ----------
    rig : RigConfig
    key_prefix : str
        The resolved prefix (``rigctl/<rig>``).
    version : str
        rigctl's version.
    """
    channels = []
    for cfg, ch in zip(rig.channels, rig.measured_channels(), strict=True):
        channels.append({**ch.to_dict(), "range": None if cfg.range is None else list(cfg.range)})
    return {
        "format": INFO_FORMAT,
        "rig": rig.name,
        "description": rig.description,
        "software": {"name": "rigctl", "version": version},
        "sample_rate_hz": float(rig.sample_rate_hz),
        "block_period_s": float(rig.monitoring.block_period_s),
        "channels": channels,
        "setpoint_channels": [c.to_dict() for c in rig.setpoint_channels()],
        "actuators": [
            {
                "name": a.name,
                "drive_channel": a.drive_channel,
                "position_channel": a.position_channel,
                "force_channel": a.force_channel,
                "home_m": a.home_m,
                "stroke_m": a.stroke_m,
                "velocity_m_s": a.velocity_m_s,
                "acceleration_m_s2": a.acceleration_m_s2,
                "force_n": a.force_n,
            }
            for a in rig.actuators
        ],
        "driver": rig.driver.name,
        "key_prefix": key_prefix,
        "keys": {
            k: f"{key_prefix}/{k}"
            for k in ("state", "samples", "iteration", "events", "info", "cmd/abort")
        },
        "payload_formats": {
            "samples": SAMPLES_FORMAT,
            "state": STATE_FORMAT,
            "events": EVENT_FORMAT,
            "iteration": ITERATION_FORMAT,
            "info": INFO_FORMAT,
        },
    }
