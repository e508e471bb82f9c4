"""Message schemas of rigctl's MCAP files and the codec of sample blocks.

Time histories are stored as Protobuf messages ``rigctl.SampleBlock``: one
message per block of samples, each channel's samples as a packed repeated
double. Packed doubles are the raw little-endian IEEE 754 bytes, so a block
is encoded and decoded with numpy at memory speed and round-trips bit-exact
(NaN and inf included), while any Protobuf decoder (Foxglove, Lichtblick, the
``mcap`` readers with protobuf support) reads the same bytes from the schema
stored in the file. The wire format is written here directly with numpy; the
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
LAYOUT_TIME_HISTORY = "time_history/1"
LAYOUT_RECORDS = "records/1"

SAMPLE_BLOCK_SCHEMA_NAME = "rigctl.SampleBlock"

#: The fields of ``rigctl.SampleBlock`` (field number, name, protobuf type).
#: Kept in one table so the descriptor and the codec cannot disagree.
_F_START_TIME = 1  # double, s: time of the block's first sample
_F_SAMPLE_RATE = 2  # double, Hz
_F_FIRST_SAMPLE = 3  # uint64: index of the first sample in the record
_F_N_SAMPLES = 4  # uint32: samples per channel in this block
_F_CHANNELS = 5  # repeated ChannelSamples
_C_NAME = 1  # string
_C_UNIT = 2  # string
_C_VALUES = 3  # repeated double (packed)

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
    """Yield ``(field, wire_type, value, start, stop)``: ``value`` is the int for
    varint/fixed fields, ``start:stop`` the payload of length-delimited ones."""
    while pos < end:
        key, pos = _read_varint(buf, pos, end)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _read_varint(buf, pos, end)
            yield field, wire, value, pos, pos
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


def decode_sample_block(data: bytes | memoryview, codec: BlockCodec | None = None) -> DecodedBlock:
    """Decode one ``rigctl.SampleBlock`` message.

    Parameters
    ----------
    data : bytes-like
        The message.
    codec : BlockCodec, optional
        The codec of the expected channels: a channel whose bytes are laid out
        exactly as this codec writes them is sliced without parsing (reading
        speed depends on it); anything else is parsed field by field, so
        other valid Protobuf encoders are read too.

    Raises
    ------
    WireError
        For a malformed message or channels whose sample counts differ.
    """
    if codec is not None:
        fast = codec.decode_fast(data)
        if fast is not None:
            return fast
    buf = memoryview(data).cast("B")
    start_time = 0.0
    sample_rate = 0.0
    first_sample = 0
    n_declared: int | None = None
    names: list[str] = []
    units: list[str] = []
    columns: list[np.ndarray] = []
    tail: bytes | None = None
    for field, wire, value, a, b in _iter_fields(buf, 0, len(buf)):
        if field == _F_START_TIME and wire == 1:
            start_time = struct.unpack_from("<d", buf, a)[0]
        elif field == _F_SAMPLE_RATE and wire == 1:
            sample_rate = struct.unpack_from("<d", buf, a)[0]
        elif field == _F_FIRST_SAMPLE and wire == 0:
            first_sample = value
        elif field == _F_N_SAMPLES and wire == 0:
            n_declared = value
        elif field == _F_CHANNELS and wire == 2:
            j = len(columns)
            if codec is not None and n_declared is not None and j < codec.n_channels:
                if tail is None:
                    tail = _tag(_C_VALUES, 2) + _varint(8 * n_declared)
                prefix = codec.heads[j] + tail
                k = a + len(prefix)
                if b - k == 8 * n_declared and buf[a:k] == prefix:
                    names.append(codec.names[j])
                    units.append(codec.units[j])
                    columns.append(np.frombuffer(buf[k:b], dtype="<f8"))
                    continue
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
                    if (cb - ca) % 8:
                        raise WireError(f"channel {name!r}: packed doubles of {cb - ca} bytes")
                    parts.append(np.frombuffer(buf[ca:cb], dtype="<f8"))
            names.append(name)
            units.append(unit)
            columns.append(parts[0] if len(parts) == 1 else np.concatenate(parts or [np.empty(0)]))
    lengths = {c.size for c in columns}
    if len(lengths) > 1:
        detail = ", ".join(f"{n}: {c.size}" for n, c in zip(names, columns, strict=True))
        raise WireError(f"channels of one block have different sample counts ({detail})")
    n = lengths.pop() if lengths else 0
    if n_declared is not None and n_declared != n:
        raise WireError(f"block declares {n_declared} samples but its channels hold {n}")
    samples = np.empty((n, len(columns)), dtype=np.float64)
    for j, col in enumerate(columns):
        samples[:, j] = col
    return DecodedBlock(start_time, sample_rate, first_sample, names, units, samples)


class BlockCodec:
    """Encoder of ``rigctl.SampleBlock`` messages for one fixed channel list.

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
        # The name/unit part of each ChannelSamples is the same in every block.
        self.heads = [
            _len_field(_C_NAME, n.encode()) + _len_field(_C_UNIT, u.encode())
            for n, u in zip(names, units, strict=True)
        ]
        self._rate = _tag(_F_SAMPLE_RATE, 1) + struct.pack("<d", self.sample_rate)
        self._prefix_cache: dict[int, list[bytes]] = {}
        self._prefix_total: dict[int, int] = {}

    def _prefixes(self, n: int) -> list[bytes]:
        """Bytes before each channel's values in a block of ``n`` samples."""
        cached = self._prefix_cache.get(n)
        if cached is None:
            values_head = _tag(_C_VALUES, 2) + _varint(8 * n)
            chan_tag = _tag(_F_CHANNELS, 2)
            cached = [
                chan_tag + _varint(len(head) + len(values_head) + 8 * n) + head + values_head
                for head in self.heads
            ]
            if len(self._prefix_cache) >= 64:  # block sizes vary only at the edges of a run
                self._prefix_cache.clear()
                self._prefix_total.clear()
            self._prefix_cache[n] = cached
            self._prefix_total[n] = sum(len(p) for p in cached)
        return cached

    def encode(self, start_time: float, first_sample: int, samples: np.ndarray) -> bytes:
        """Encode a block; ``samples`` is float64 of shape (n, n_channels)."""
        n = samples.shape[0]
        columns = np.ascontiguousarray(samples.T, dtype="<f8")
        parts = [
            _START_TAG,
            struct.pack("<d", start_time),
            self._rate,
            _FIRST_TAG,
            _varint(first_sample),
            _N_TAG,
            _varint(n),
        ]
        for prefix, column in zip(self._prefixes(n), columns, strict=True):
            parts.append(prefix)
            parts.append(column.data)
        return b"".join(parts)

    def decode_fast(self, data: bytes | memoryview) -> DecodedBlock | None:
        """Decode a block laid out exactly as :meth:`encode` writes it, with
        fixed offsets and no field loop; None for any other layout (then
        :func:`decode_sample_block` parses it field by field)."""
        buf = memoryview(data).cast("B")
        size = len(buf)
        if (
            size < 22
            or buf[0:1] != _START_TAG
            or buf[9:18] != self._rate
            or buf[18:19] != _FIRST_TAG
        ):
            return None
        try:
            first_sample, pos = _read_varint(buf, 19, size)
            if buf[pos : pos + 1] != _N_TAG:
                return None
            n, pos = _read_varint(buf, pos + 1, size)
        except WireError:
            return None
        prefixes = self._prefixes(n)
        if size - pos != self._prefix_total[n] + 8 * n * self.n_channels:
            return None
        samples = np.empty((n, self.n_channels), dtype=np.float64)
        width = 8 * n
        for j, prefix in enumerate(prefixes):
            k = pos + len(prefix)
            if buf[pos:k] != prefix:
                return None
            pos = k + width
            samples[:, j] = np.frombuffer(buf, "<f8", n, k)
        start_time = struct.unpack_from("<d", buf, 1)[0]
        return DecodedBlock(
            start_time, self.sample_rate, first_sample, list(self.names), list(self.units), samples
        )




def json_dumps_strict(obj: Any) -> str:
    """JSON text that any JSON parser accepts: numpy values become plain
    numbers and lists, NaN and inf become ``null`` (JSON has no NaN), other
    objects their ``str``. Floats are written by ``repr``, so they round-trip."""
    return json.dumps(to_jsonable(obj), allow_nan=False, separators=(",", ":"))
