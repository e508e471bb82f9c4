"""Array topics (``rigctl.Float64Array``): named float64 arrays round-trip
bit-exact, decode with the protobuf package from the schema in the file, and
bad input is refused naming what is wrong."""

from __future__ import annotations

import numpy as np
import pytest
from mcap.reader import make_reader

from rigctl.errors import FormatError, InputError
from rigctl.io import mcap as M
from rigctl.io._mcap_arrays import decode_array, encode_array
from rigctl.io._mcap_schema import WireError


def _protobuf_class(schema_data: bytes, name: str):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema_data).file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _cases() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(8)
    special = np.array([np.nan, np.inf, -np.inf, -0.0, 5e-324, 1.0])
    return {
        "scalar": np.array(2.5),
        "empty": np.zeros((0, 3)),
        "vector": special,
        "cube": rng.standard_normal((4, 3, 5)),
        "ints": np.arange(12).reshape(3, 4),  # stored as float64
        "strided": rng.standard_normal((6, 8))[::2, ::3],  # not contiguous
    }


def test_arrays_round_trip_bit_exact_and_decode_independently(tmp_path):
    path = tmp_path / "a.mcap"
    cases = _cases()
    with M.McapWriter(path, chunk_period_s=None) as w:
        for name, a in cases.items():
            w.write_array("/arrays", name, a)
        w.write_record("/events", {"type": "state"})
    back = M.read_arrays(path, "/arrays")
    assert list(back) == list(cases)
    for name, a in cases.items():
        expected = np.asarray(a, dtype=np.float64)
        assert back[name].shape == expected.shape and back[name].dtype == np.float64
        assert back[name].tobytes() == np.ascontiguousarray(expected).tobytes(), name
    kinds = {i.topic: i.kind for i in M.describe_topics(path)}
    assert kinds == {"/arrays": "arrays", "/events": "records"}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=["/arrays"]):
            assert channel.metadata["rigctl.layout"] == "arrays/1"
            pb = _protobuf_class(schema.data, "rigctl.Float64Array").FromString(message.data)
            expected = np.asarray(cases[pb.name], dtype=np.float64)
            assert tuple(pb.shape) == expected.shape
            assert np.array(pb.values).tobytes() == expected.ravel().tobytes()


def test_array_messages_from_another_encoder_are_read():
    from rigctl.io._mcap_arrays import array_descriptor

    cls = _protobuf_class(array_descriptor(), "rigctl.Float64Array")
    x = np.random.default_rng(2).standard_normal((3, 2))
    for pb in (cls(name="x", shape=[3, 2], values=x.ravel()), cls(values=[7.0])):
        name, a = decode_array(pb.SerializeToString())
        assert name == pb.name and a.tobytes() == np.array(pb.values).tobytes()
    # Fields in another order than rigctl writes them.
    data = encode_array("y", x)
    assert decode_array(data)[1].tobytes() == x.tobytes()


def test_bad_arrays_are_refused(tmp_path):
    from rigctl.io._mcap_arrays import array_descriptor

    cls = _protobuf_class(array_descriptor(), "rigctl.Float64Array")
    with pytest.raises(WireError, match=r"array 'x' has 5 values for shape \[2, 3\]"):
        decode_array(cls(name="x", shape=[2, 3], values=[0.0] * 5).SerializeToString())
    with pytest.raises(WireError, match="runs past the message end"):
        decode_array(encode_array("x", np.zeros((2, 3)))[:-1])
    path = tmp_path / "b.mcap"
    with M.McapWriter(path, chunk_period_s=None) as w:
        with pytest.raises(InputError, match=r"array .z.: .*complex"):
            w.write_array("/arrays", "z", np.ones(3) * 1j)
        with pytest.raises(InputError, match="array name must be a string"):
            w.write_array("/arrays", 3, np.ones(3))
        w.write_array("/arrays", "a", np.ones(3))
        w.write_array("/arrays", "a", np.zeros(3))
        w.write_record("/events", {"type": "state"})
        with pytest.raises(InputError, match="'/events' is a records topic, not a arrays"):
            w.write_array("/events", "a", np.ones(3))
        with pytest.raises(InputError, match="'/arrays' is a arrays topic, not a records"):
            w.write_record("/arrays", {"type": "x"})
    with pytest.raises(FormatError, match="array 'a' appears twice"):
        M.read_arrays(path, "/arrays")
    with pytest.raises(FormatError, match="'/events' is not an array topic"):
        M.read_arrays(path, "/events")
    with pytest.raises(FormatError, match="no topic '/nope'"):
        M.read_arrays(path, "/nope")
