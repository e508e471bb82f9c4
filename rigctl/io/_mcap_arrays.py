"""Named float64 arrays in MCAP: the ``rigctl.Float64Array`` Protobuf schema
and its codec.

An array topic (channel metadata ``rigctl.layout = arrays/1``) holds one
message per array: its name, its shape and its values in C order, the values
as a packed ``repeated double`` (the raw little-endian IEEE 754 bytes, so
arrays round-trip bit-exact, NaN and inf included, at memory speed). Complex
arrays are stored with a trailing axis of 2 (``[re, im]``). FRF files keep
their frequency response this way (``docs/formats.md``, section 6.4):
turning it into JSON text cost most of the time of saving an identification.
"""

from __future__ import annotations

import math

import numpy as np

from rigctl.io._mcap_schema import (
    WireError,
    _iter_fields,
    _len_field,
    _read_varint,
    _tag,
    _varint,
)

__all__ = [
    "ARRAY_SCHEMA_NAME",
    "LAYOUT_ARRAYS",
    "array_descriptor",
    "decode_array",
    "encode_array",
]

ARRAY_SCHEMA_NAME = "rigctl.Float64Array"
#: Channel-metadata value of ``rigctl.layout`` for an array topic.
LAYOUT_ARRAYS = "arrays/1"

_A_NAME = 1  # string
_A_SHAPE = 2  # repeated uint64 (packed): the array's shape, C order
_A_VALUES = 3  # repeated double (packed): the values, C order


def array_descriptor() -> bytes:
    """The serialized ``google.protobuf.FileDescriptorSet`` of ``rigctl.Float64Array``."""
    from google.protobuf import descriptor_pb2

    fdp = descriptor_pb2.FieldDescriptorProto
    file = descriptor_pb2.FileDescriptorProto(
        name="rigctl/float64_array.proto", package="rigctl", syntax="proto3"
    )
    msg = file.message_type.add(name="Float64Array")
    msg.field.add(name="name", number=_A_NAME, type=fdp.TYPE_STRING, label=fdp.LABEL_OPTIONAL)
    msg.field.add(
        name="shape", number=_A_SHAPE, type=fdp.TYPE_UINT64, label=fdp.LABEL_REPEATED
    ).options.packed = True
    msg.field.add(
        name="values", number=_A_VALUES, type=fdp.TYPE_DOUBLE, label=fdp.LABEL_REPEATED
    ).options.packed = True
    return descriptor_pb2.FileDescriptorSet(file=[file]).SerializeToString()


def encode_array(name: str, array: np.ndarray) -> bytes:
    """One ``rigctl.Float64Array`` message.

    Parameters
    ----------
    name : str
        The array's name within its topic.
    array : numpy.ndarray
        Real values, converted to float64 (a complex array is refused: give
        it a trailing ``[re, im]`` axis first).
    """
    a = np.asarray(array)
    if np.iscomplexobj(a):
        raise TypeError(f"array {name!r} is complex: store it with a trailing [re, im] axis")
    # Not ascontiguousarray: it makes a 0-d array 1-d.
    values = np.asarray(a, dtype="<f8", order="C")
    shape = b"".join(_varint(d) for d in values.shape)
    return (
        _len_field(_A_NAME, name.encode("utf-8"))
        + _len_field(_A_SHAPE, shape)
        + _tag(_A_VALUES, 2)
        + _varint(values.nbytes)
        + values.tobytes()
    )


def decode_array(data: bytes | memoryview) -> tuple[str, np.ndarray]:
    """Decode one ``rigctl.Float64Array`` message (any valid Protobuf
    encoding: packed or not, fields in any order).

    Returns
    -------
    name : str
    array : numpy.ndarray
        float64, of the stored shape (a copy: it does not keep the file's
        bytes alive).

    Raises
    ------
    WireError
        For a malformed message or a shape that does not match the values.
    """
    buf = memoryview(data).cast("B")
    name = ""
    shape: list[int] = []
    parts: list[np.ndarray] = []
    for field, wire, value, a, b in _iter_fields(buf, 0, len(buf)):
        if field == _A_NAME and wire == 2:
            try:
                name = bytes(buf[a:b]).decode("utf-8")
            except UnicodeDecodeError as exc:
                raise WireError(f"array name is not UTF-8: {exc}") from None
        elif field == _A_SHAPE and wire == 0:
            shape.append(value)
        elif field == _A_SHAPE and wire == 2:
            pos = a
            while pos < b:
                dim, pos = _read_varint(buf, pos, b)
                shape.append(dim)
        elif field == _A_VALUES and wire in (1, 2):
            if (b - a) % 8:
                raise WireError(f"array {name!r}: packed doubles of {b - a} bytes")
            parts.append(np.frombuffer(buf[a:b], dtype="<f8"))
    values = np.concatenate(parts) if parts else np.empty(0)
    if math.prod(shape) != values.size:
        raise WireError(f"array {name!r} has {values.size} values for shape {shape}")
    return name, values.reshape(shape).astype(np.float64)
