"""Message schemas of rigctl's MCAP files and the codec of sample blocks.

Time histories are stored as Protobuf messages ``rigctl.SampleBlock``: one
message per block of samples, the samples as one packed repeated double in
the row-major order of :class:`rigctl.signals.TimeHistory` (sample by sample,
channel after channel: layout ``time_history/2``), the channels' names and
units alongside. Packed doubles are the raw little-endian IEEE 754 bytes, so
a block is the bytes of its numpy array: it is encoded and decoded at memory
speed and round-trips bit-exact (NaN and inf included), while any Protobuf
decoder (Foxglove, Lichtblick, the ``mcap`` readers with protobuf support)
reads the same bytes from the schema stored in the file. Files of layout
``time_history/1`` (rigctl before 0.2: each channel's samples in its own
packed field) are still read. The wire format is written here directly; the
``google.protobuf`` package only builds the schema (a FileDescriptorSet).

Records (events, summaries, FRF data...) are JSON messages with a JSON Schema.
See ``docs/formats.md`` for the layout.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rigctl.jsonsafe import to_jsonable

__all__ = [
    "EVENT_SCHEMA",
    "LAYOUT_KEY",
    "LAYOUT_RECORDS",
    "LAYOUT_TIME_HISTORY",
    "LAYOUT_TIME_HISTORY_READ",
    "RECORD_SCHEMA",
    "SAMPLE_BLOCK_SCHEMA_NAME",
    "BlockCodec",
    "DecodedBlock",
    "WireError",
    "decode_sample_block",
    "json_dumps_strict",
    "sample_block_descriptor",
]

#: Channel-metadata key naming what a topic holds, and its values. The suffix
#: is the layout version: a reader refuses versions it does not know.
LAYOUT_KEY = "rigctl.layout"
LAYOUT_TIME_HISTORY = "time_history/2"
#: Time-history layouts this version reads: /1 kept each channel's samples in
#: ``ChannelSamples.values``, /2 keeps all of them in ``SampleBlock.samples``.
LAYOUT_TIME_HISTORY_READ = ("time_history/1", LAYOUT_TIME_HISTORY)
LAYOUT_RECORDS = "records/1"

SAMPLE_BLOCK_SCHEMA_NAME = "rigctl.SampleBlock"

#: The fields of ``rigctl.SampleBlock`` (field number, name, protobuf type).
#: Kept in one table so the descriptor and the codec cannot disagree.
_F_START_TIME = 1  # double, s: time of the block's first sample
_F_SAMPLE_RATE = 2  # double, Hz
_F_FIRST_SAMPLE = 3  # uint64: index of the first sample in the record
_F_N_SAMPLES = 4  # uint32: samples per channel in this block
_F_CHANNELS = 5  # repeated ChannelSamples: names and units, in column order
_F_SAMPLES = 6  # repeated double (packed): n_samples x n_channels, row-major (/2)
_C_NAME = 1  # string
_C_UNIT = 2  # string
_C_VALUES = 3  # repeated double (packed): this channel's samples (/1 only)

#: JSON Schema of a generic record topic: any JSON object.
RECORD_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "rigctl.Record",
    "description": "A rigctl record (summary, metrics, FRF data...): a JSON object.",
    "type": "object",
}

#: JSON Schema of the ``/events`` topic (trips, aborts, warnings, state changes).
EVENT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "rigctl.Event",
    "description": "A rig event: trip, abort, warning or state change.",
    "type": "object",
    "properties": {
        # Not an enum: the loop may add kinds; readers treat unknown ones as notes.
        "type": {"type": "string", "description": "trip, abort, warning, state, ..."},
        "time_s": {"type": ["number", "null"], "description": "time of the event (s)"},
        "reason": {"type": "string"},
        "channel": {"type": ["string", "null"]},
        "value": {"type": ["number", "null"], "description": "offending value (SI unit)"},
    },
    "required": ["type"],
}


class WireError(ValueError):
    """A message that does not decode as ``rigctl.SampleBlock``."""


def sample_block_descriptor() -> bytes:
    """The serialized ``google.protobuf.FileDescriptorSet`` of ``rigctl.SampleBlock``.

    Returns
    -------
    bytes
        The schema data stored in the MCAP Schema record (encoding ``protobuf``).
    """
    from google.protobuf import descriptor_pb2

    fdp = descriptor_pb2.FieldDescriptorProto
    file = descriptor_pb2.FileDescriptorProto(
        name="rigctl/sample_block.proto", package="rigctl", syntax="proto3"
    )
    chan = file.message_type.add(name="ChannelSamples")
    chan.field.add(name="name", number=_C_NAME, type=fdp.TYPE_STRING, label=fdp.LABEL_OPTIONAL)
    chan.field.add(name="unit", number=_C_UNIT, type=fdp.TYPE_STRING, label=fdp.LABEL_OPTIONAL)
    chan.field.add(
        name="values", number=_C_VALUES, type=fdp.TYPE_DOUBLE, label=fdp.LABEL_REPEATED
    ).options.packed = True
    block = file.message_type.add(name="SampleBlock")
    opt = fdp.LABEL_OPTIONAL
    block.field.add(name="start_time", number=_F_START_TIME, type=fdp.TYPE_DOUBLE, label=opt)
    block.field.add(name="sample_rate", number=_F_SAMPLE_RATE, type=fdp.TYPE_DOUBLE, label=opt)
    block.field.add(name="first_sample", number=_F_FIRST_SAMPLE, type=fdp.TYPE_UINT64, label=opt)
    block.field.add(name="n_samples", number=_F_N_SAMPLES, type=fdp.TYPE_UINT32, label=opt)
    block.field.add(
        name="channels",
        number=_F_CHANNELS,
        type=fdp.TYPE_MESSAGE,
        type_name=".rigctl.ChannelSamples",
        label=fdp.LABEL_REPEATED,
    )
    block.field.add(
        name="samples", number=_F_SAMPLES, type=fdp.TYPE_DOUBLE, label=fdp.LABEL_REPEATED
    ).options.packed = True
    return descriptor_pb2.FileDescriptorSet(file=[file]).SerializeToString()


# -- Protobuf wire format -----------------------------------------------------------


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _tag(field: int, wire_type: int) -> bytes:
    return _varint((field << 3) | wire_type)


def _len_field(field: int, payload: bytes) -> bytes:
    return _tag(field, 2) + _varint(len(payload)) + payload


def _string_field(field: int, text: str) -> bytes:
    return _len_field(field, text.encode("utf-8")) if text else b""


def _read_varint(buf: memoryview, pos: int, end: int) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= end:
            raise WireError("message ends inside a varint")
        byte = buf[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise WireError("varint longer than 10 bytes")


def _iter_fields(buf: memoryview, pos: int, end: int):
    """Yield ``(field, wire_type, value, start, stop)``: ``value`` is the int
    of a varint, ``start:stop`` the bytes of the value (the varint itself, the
    fixed-size value, the payload of a length-delimited field)."""
    while pos < end:
        key, pos = _read_varint(buf, pos, end)
        field, wire = key >> 3, key & 7
        if wire == 0:
            start = pos
            value, pos = _read_varint(buf, pos, end)
            yield field, wire, value, start, pos
        elif wire == 1:
            if pos + 8 > end:
                raise WireError(f"field {field}: message ends inside a 64-bit value")
            yield field, wire, pos, pos, pos + 8
            pos += 8
        elif wire == 2:
            length, pos = _read_varint(buf, pos, end)
            if pos + length > end:
                raise WireError(f"field {field}: length {length} runs past the message end")
            yield field, wire, length, pos, pos + length
            pos += length
        elif wire == 5:
            if pos + 4 > end:
                raise WireError(f"field {field}: message ends inside a 32-bit value")
            yield field, wire, pos, pos, pos + 4
            pos += 4
        else:
            raise WireError(f"field {field}: unsupported wire type {wire}")


_START_TAG = _tag(_F_START_TIME, 1)
_FIRST_TAG = _tag(_F_FIRST_SAMPLE, 0)
_N_TAG = _tag(_F_N_SAMPLES, 0)
_pack_start = struct.Struct("<Bd").pack  # the start time's tag and value
_START_KEY = _START_TAG[0]


@dataclass
class DecodedBlock:
    """One decoded ``rigctl.SampleBlock``.

    Attributes
    ----------
    start_time : float
        Time of the first sample (s).
    sample_rate : float
        Hz.
    first_sample : int
        Index of the first sample in the record.
    names, units : list of str
        One per channel, in order.
    samples : numpy.ndarray, shape (n_samples, n_channels)
        float64.
    """

    start_time: float
    sample_rate: float
    first_sample: int
    names: list[str]
    units: list[str]
    samples: np.ndarray


def decode_sample_block(data: bytes | memoryview) -> DecodedBlock:
    """Decode one ``rigctl.SampleBlock`` message field by field.

    Any valid Protobuf encoding of either layout is read (fields in any
    order, defaults omitted, unknown fields skipped, values split over
    several packed or unpacked fields). Bulk reading decodes messages laid
    out alike together (:mod:`rigctl.io._mcap_blocks`) and comes here for
    the others.

    Raises
    ------
    WireError
        For a malformed message, samples that do not fill the channels, or
        channels whose sample counts differ.
    """
    buf = memoryview(data).cast("B")
    start_time = 0.0
    sample_rate = 0.0
    first_sample = 0
    n_declared: int | None = None
    names: list[str] = []
    units: list[str] = []
    columns: list[np.ndarray] = []  # layout /1
    rows: list[np.ndarray] = []  # layout /2
    for field, wire, value, a, b in _iter_fields(buf, 0, len(buf)):
        if field == _F_START_TIME and wire == 1:
            start_time = struct.unpack_from("<d", buf, a)[0]
        elif field == _F_SAMPLE_RATE and wire == 1:
            sample_rate = struct.unpack_from("<d", buf, a)[0]
        elif field == _F_FIRST_SAMPLE and wire == 0:
            first_sample = value
        elif field == _F_N_SAMPLES and wire == 0:
            n_declared = value
        elif field == _F_SAMPLES and wire in (1, 2):
            rows.append(_doubles(buf, a, b, "samples"))
        elif field == _F_CHANNELS and wire == 2:
            name, unit, parts = "", "", []
            for cf, cw, _cv, ca, cb in _iter_fields(buf, a, b):
                try:
                    if cf == _C_NAME and cw == 2:
                        name = bytes(buf[ca:cb]).decode("utf-8")
                    elif cf == _C_UNIT and cw == 2:
                        unit = bytes(buf[ca:cb]).decode("utf-8")
                except UnicodeDecodeError as exc:
                    raise WireError(f"channel text is not UTF-8: {exc}") from None
                if cf == _C_VALUES and cw in (1, 2):
                    parts.append(_doubles(buf, ca, cb, f"channel {name!r}"))
            names.append(name)
            units.append(unit)
            columns.append(parts[0] if len(parts) == 1 else np.concatenate(parts or [np.empty(0)]))
    n_chan = len(names)
    if rows:
        if any(c.size for c in columns):
            raise WireError("block holds samples both per channel and in 'samples'")
        flat = rows[0] if len(rows) == 1 else np.concatenate(rows)
        if not n_chan or flat.size % n_chan:
            raise WireError(f"{flat.size} samples do not fill {n_chan} channels")
        samples = flat.reshape(-1, n_chan).astype(np.float64)
    else:
        lengths = {c.size for c in columns}
        if len(lengths) > 1:
            detail = ", ".join(f"{n}: {c.size}" for n, c in zip(names, columns, strict=True))
            raise WireError(f"channels of one block have different sample counts ({detail})")
        samples = np.empty((lengths.pop() if lengths else 0, n_chan), dtype=np.float64)
        for j, col in enumerate(columns):
            samples[:, j] = col
    if n_declared is not None and n_declared != len(samples):
        raise WireError(f"block declares {n_declared} samples but holds {len(samples)}")
    return DecodedBlock(start_time, sample_rate, first_sample, names, units, samples)


def _doubles(buf: memoryview, a: int, b: int, what: str) -> np.ndarray:
    if (b - a) % 8:
        raise WireError(f"{what}: packed doubles of {b - a} bytes")
    return np.frombuffer(buf[a:b], dtype="<f8")


def _varint_fast(value: int) -> bytes:
    """:func:`_varint` unrolled for the first-sample indices of a run (< 2**21
    is 35 min at 1 kHz)."""
    if value < 0x80:
        return bytes((value,))
    if value < 0x4000:
        return bytes(((value & 0x7F) | 0x80, value >> 7))
    if value < 0x200000:
        return bytes(((value & 0x7F) | 0x80, ((value >> 7) & 0x7F) | 0x80, value >> 14))
    return _varint(value)


class BlockCodec:
    """Encoder of ``rigctl.SampleBlock`` messages (layout ``time_history/2``)
    for one fixed channel list.

    Everything in a message but the start time, the first sample's index and
    the samples is the same for every block of a given length, so it is
    assembled once per length; a message is then a short head
    (:meth:`head`) followed by the bytes of the block's samples, which the
    writer appends to its chunk without an intermediate copy.

    Parameters
    ----------
    sample_rate : float
        Hz.
    names, units : sequence of str
        Channel names and units, one per column of the blocks.
    """

    def __init__(self, sample_rate: float, names: Sequence[str], units: Sequence[str]) -> None:
        self.sample_rate = float(sample_rate)
        self.n_channels = len(names)
        self.names = list(names)
        self.units = list(units)
        # The ChannelSamples of a block (name and unit, no values) never change;
        # empty strings are left out, as proto3 serializers do.
        self._channels = b"".join(
            _len_field(_F_CHANNELS, _string_field(_C_NAME, n) + _string_field(_C_UNIT, u))
            for n, u in zip(names, units, strict=True)
        )
        # The sample rate and the first sample's tag, between start time and index.
        self._lead = _tag(_F_SAMPLE_RATE, 1) + struct.pack("<d", self.sample_rate) + _FIRST_TAG
        self._tails: dict[int, bytes] = {}

    def _tail(self, n: int) -> bytes:
        """The bytes of a message of ``n`` samples between the first sample's
        index and the samples themselves."""
        tail = _N_TAG + _varint(n) + self._channels
        tail += _tag(_F_SAMPLES, 2) + _varint(8 * n * self.n_channels)
        if len(self._tails) >= 64:  # block sizes vary only at the edges of a run
            self._tails.clear()
        self._tails[n] = tail
        return tail

    def head(self, start_time: float, first_sample: int, n: int) -> bytes:
        """The bytes of a message of ``n`` samples up to its samples: the
        message is these followed by the bytes of the row-major little-endian
        float64 samples, shape (n, n_channels)."""
        tail = self._tails.get(n) or self._tail(n)
        return _pack_start(_START_KEY, start_time) + self._lead + _varint_fast(first_sample) + tail

    def encode(self, start_time: float, first_sample: int, samples: np.ndarray) -> bytes:
        """Encode a block; ``samples`` is float64 of shape (n, n_channels)."""
        values = np.ascontiguousarray(samples, dtype="<f8")
        return self.head(start_time, first_sample, len(values)) + values.tobytes()


def json_dumps_strict(obj: Any) -> str:
    """JSON text that any JSON parser accepts: numpy values become plain
    numbers and lists, NaN and inf become ``null`` (JSON has no NaN), other
    objects their ``str``. Floats are written by ``repr``, so they round-trip."""
    return json.dumps(to_jsonable(obj), allow_nan=False, separators=(",", ":"))
