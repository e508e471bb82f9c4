"""MCAP round trips, schemas readable by independent decoders, records, and
the errors for malformed files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from rigctl.errors import FormatError, InputError, SignalError
from rigctl.io import mcap as M
from rigctl.io._mcap_schema import (
    BlockCodec,
    WireError,
    decode_sample_block,
    sample_block_descriptor,
)
from rigctl.signals import Channel, TimeHistory

RIG_CHANNELS = [
    Channel("front_lvdt", "m", "lvdt", "suspension deflection, front axle"),
    Channel("middle_lvdt", "m", "lvdt"),
    Channel("rear_lvdt", "m", "lvdt"),
    Channel("middle_load", "N", "load", "load cell S/N 1234"),
    Channel("rear_load", "N", "load"),
    Channel("middle_accel", "m/s^2", "accel"),
    Channel("middle_drive", "m", "setpoint"),
    Channel("rear_drive", "m", "setpoint"),
]


def _record(n: int = 2345, seed: int = 0, start_time: float = 0.0, nonfinite: bool = False):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, len(RIG_CHANNELS))) * 10.0 ** rng.integers(-300, 300, (n, 8))
    if n > 10:
        # Values that a lossy text or float32 path would change.
        x[0, :4] = [5e-324, -0.0, 1.7976931348623157e308, 0.1]
        if nonfinite:
            x[1, :3] = [np.nan, np.inf, -np.inf]
    meta = {"source": "unit test", "speed_kmh": 60.0, "notes": ["a", 1, 2.5], "nested": {"k": 1}}
    return TimeHistory(
        1000.0, RIG_CHANNELS, x, meta, start_time=start_time, allow_nonfinite=nonfinite
    )


RATE_1K = 1000.0


def _bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.tobytes() == b.tobytes()


# -- round trips ------------------------------------------------------------------------


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_write_mcap_round_trip_is_bit_exact(tmp_path, compression):
    th = _record(start_time=12.345, nonfinite=True)
    path = tmp_path / "rec.mcap"
    M.write_mcap(path, {"/samples": th}, compression=compression)
    back = M.read_time_history(path)
    assert _bits_equal(back.samples, th.samples)
    assert back.sample_rate == th.sample_rate
    assert back.channels == th.channels
    assert back.start_time == th.start_time
    assert back.metadata == th.metadata


def test_several_topics_and_block_sizes(tmp_path):
    target = _record(1001, seed=1).select(["middle_lvdt", "rear_lvdt"])
    drive = TimeHistory(
        512.0,
        [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")],
        np.random.default_rng(2).uniform(-0.1, 0.1, (777, 2)),
    )
    path = tmp_path / "target.mcap"
    M.write_mcap(path, {"/target": target, "/drive": drive}, block_samples=7)
    assert M.list_topics(path) == ["/target", "/drive"]
    assert M.read_time_history(path, "/target") == target
    assert M.read_time_history(path, "/drive") == drive
    with open(path, "rb") as f:
        counts = make_reader(f).get_summary().statistics.channel_message_counts
    assert sorted(counts.values()) == [math.ceil(777 / 7), math.ceil(1001 / 7)]
    with pytest.raises(FormatError, match=r"2 time-history topics \(/target, /drive\)"):
        M.read_time_history(path)


def test_empty_and_single_channel_records(tmp_path):
    empty = TimeHistory(100.0, [Channel("x", "m", "lvdt")], np.zeros((0, 1)))
    one = TimeHistory(250.0, ["y"], np.arange(10.0))
    path = tmp_path / "small.mcap"
    M.write_mcap(path, {"/empty": empty, "/one": one})
    back = M.read_time_history(path, "/empty")
    assert back.n_samples == 0 and back.channels == empty.channels and back.sample_rate == 100.0
    assert M.read_time_history(path, "/one") == one


def test_streaming_writer_round_trip_and_iter_blocks(tmp_path):
    th = _record(3000, seed=3)
    path = tmp_path / "stream.mcap"
    with M.McapWriter(
        path, {"rig": "sim"}, chunk_period_s=0.25, clock=None, block_period_s=None
    ) as w:
        h = w.add_time_history_topic("/samples", th.sample_rate, th.channels, th.metadata)
        for i in range(0, 3000, 40):
            w.write_block(h, i / 1000.0, th.samples[i : i + 40])
        w.write_record("/events", {"type": "warning", "time_s": 1.5, "reason": "test"})
    # 40-ms blocks reach the 0.25-s period after 7 blocks: 75 blocks, 10
    # hand-overs (the last 5 blocks go out with close()), all into one chunk
    # that grew in place (192 kB of samples, below the 1-MiB chunk size).
    assert w.hand_overs == 75 // 7
    assert w.chunks == 1
    back = M.read_time_history(path, "/samples")
    assert _bits_equal(back.samples, th.samples)
    blocks = list(M.iter_blocks(path, "/samples"))
    assert [b.first_sample for b in blocks] == list(range(0, 3000, 40))
    assert all(
        _bits_equal(b.samples, th.samples[b.first_sample : b.first_sample + 40]) for b in blocks
    )
    assert blocks[3].start_time == 0.12
    assert M.read_metadata(path) == {"rig": "sim"}


def test_short_blocks_are_merged_into_messages(tmp_path):
    path = tmp_path / "merged.mcap"
    x = np.random.default_rng(10).standard_normal((400, 3))
    with M.McapWriter(path, chunk_period_s=0.5, clock=None, block_period_s=0.1) as w:
        h = w.add_time_history_topic("/samples", RATE_1K, ["a", "b", "c"])
        for i in range(0, 260, 20):  # 20-ms blocks, as the loop hands them over
            w.write_block(h, i / RATE_1K, x[i : i + 20])
        # A dropped block at 260 ms: the merged message ends at the gap.
        for i in range(280, 400, 20):
            w.write_block(h, i / RATE_1K, x[i : i + 20])
    blocks = list(M.iter_blocks(path))
    assert [(b.first_sample, len(b.samples)) for b in blocks] == [
        (0, 100),
        (100, 100),
        (200, 60),
        (280, 100),
        (380, 20),
    ]
    back = M.read_time_history(path)
    keep = np.r_[0:260, 280:400]
    assert back.samples[keep].tobytes() == x[keep].tobytes()
    assert back.metadata["gaps"] == [[0.26, 0.28]]
    with pytest.raises(
        InputError, match=r"block_period_s must be None or in \(0, chunk_period_s\]"
    ):
        M.McapWriter(tmp_path / "x.mcap", chunk_period_s=0.2, block_period_s=0.5)


def test_dropped_blocks_become_nan_gaps(tmp_path):
    path = tmp_path / "gappy.mcap"
    x = np.arange(60.0).reshape(30, 2)
    with M.McapWriter(path, clock=None) as w:
        w.add_time_history_topic("/samples", 10.0, ["a", "b"])
        w.write_block("/samples", 1.0, x[:10])
        w.write_block("/samples", 3.0, x[20:])  # the block at 2.0 s was dropped
    back = M.read_time_history(path)
    assert back.n_samples == 30 and back.start_time == 1.0
    assert np.isnan(back.samples[10:20]).all()
    np.testing.assert_array_equal(back.samples[20:], x[20:])
    assert back.metadata["gaps"] == [[2.0, 3.0]]
    with pytest.raises(FormatError, match=r"samples 10 to 19 are missing \(1 s\)"):
        M.read_time_history(path, gaps="error")


# -- independent readers ---------------------------------------------------------------


def _protobuf_class(schema_data: bytes):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("rigctl.SampleBlock"))


def test_official_reader_and_protobuf_decode_every_message(tmp_path):
    th = _record(1234, seed=4, start_time=2.0, nonfinite=True)
    events = [{"type": "trip", "time_s": 1.2, "reason": "stroke", "channel": "rear", "value": 0.11}]
    path = tmp_path / "rec.mcap"
    M.write_mcap(path, {"/samples": th}, {"/events": events})
    decoded = {"/samples": [], "/events": []}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            decoded[channel.topic].append((schema, channel, message))
    assert len(decoded["/events"]) == 1 and len(decoded["/samples"]) == math.ceil(1234 / 100)
    schema, channel, message = decoded["/events"][0]
    assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
    assert json.loads(schema.data)["title"] == "rigctl.Event"
    assert json.loads(message.data) == events[0]
    schema = decoded["/samples"][0][0]
    assert (schema.name, schema.encoding) == ("rigctl.SampleBlock", "protobuf")
    cls = _protobuf_class(schema.data)
    blocks = []
    for _, _channel, message in decoded["/samples"]:
        pb = cls.FromString(message.data)
        assert [c.name for c in pb.channels] == list(th.names)
        assert [c.unit for c in pb.channels] == [c.unit for c in th.channels]
        assert all(len(c.values) == 0 for c in pb.channels)  # layout /2: in .samples
        assert pb.sample_rate == 1000.0 and len(pb.samples) == pb.n_samples * len(th.names)
        assert message.log_time == round(pb.start_time * 1e9)
        assert pb.first_sample == sum(len(b) for b in blocks)
        blocks.append(np.array(pb.samples).reshape(pb.n_samples, len(th.names)))
    assert _bits_equal(np.concatenate(blocks), th.samples)
    meta = decoded["/samples"][0][1].metadata
    assert meta["rigctl.layout"] == "time_history/2"
    assert json.loads(meta["channels"]) == [c.to_dict() for c in th.channels]
    assert float(meta["sample_rate_hz"]) == 1000.0


@pytest.mark.parametrize("layout", ["time_history/1", "time_history/2"])
def test_blocks_encoded_by_protobuf_itself_are_read(tmp_path, layout):
    """A file from another writer (the official one, blocks serialized by the
    protobuf package): defaults omitted, so the first block, at 0 s and
    sample 0, is laid out unlike the others, and 1-sample blocks at the end."""
    cls = _protobuf_class(sample_block_descriptor())
    x = np.random.default_rng(5).standard_normal((102, 2))
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("rigctl.SampleBlock", "protobuf", sample_block_descriptor())
        meta = {
            "rigctl.layout": layout,
            "sample_rate_hz": "200.0",
            "channels": json.dumps([{"name": "a", "unit": "m"}, {"name": "b"}]),
        }
        cid = w.register_channel("/samples", "protobuf", sid, meta)
        for i, j in [(0, 25), (25, 50), (50, 75), (75, 100), (100, 101), (101, 102)]:
            pb = cls(start_time=i / 200.0, sample_rate=200.0, first_sample=i)
            if layout == "time_history/1":
                pb.channels.add(name="a", unit="m", values=x[i:j, 0])
                pb.channels.add(name="b", values=x[i:j, 1])
            else:
                pb.n_samples = j - i
                pb.channels.add(name="a", unit="m")
                pb.channels.add(name="b")
                pb.samples.extend(x[i:j].ravel())
            w.add_message(cid, i * 5_000_000, pb.SerializeToString(), i * 5_000_000)
        w.finish()
    back = M.read_time_history(path)
    assert _bits_equal(back.samples, x) and back.sample_rate == 200.0
    assert back.channels == (Channel("a", "m"), Channel("b"))
    blocks = list(M.iter_blocks(path))
    assert [b.first_sample for b in blocks] == [0, 25, 50, 75, 100, 101]
    assert all(_bits_equal(b.samples, x[b.first_sample : b.first_sample + len(b.samples)])
               for b in blocks)  # fmt: skip


def test_codec_writes_what_the_protobuf_package_writes():
    """rigctl's hand-written encoder against the protobuf package's own
    serializer of the schema stored in the file: the same bytes (but for a
    zero first index, which rigctl writes and proto3 leaves out)."""
    cls = _protobuf_class(sample_block_descriptor())
    codec = BlockCodec(1000.0, ["a", "b", "c"], ["m", "N", ""])
    x = np.random.default_rng(6).standard_normal((17, 3))
    for first in (0, 1, 127, 128, 16_383, 16_384, 2**21, 2**40):
        pb = cls(start_time=0.25, sample_rate=1000.0, first_sample=first, n_samples=17)
        for name, unit in zip("abc", ["m", "N", ""], strict=True):
            pb.channels.add(name=name, unit=unit)
        pb.samples.extend(x.ravel())
        ours = codec.encode(0.25, first, x)
        assert cls.FromString(ours) == pb
        assert first == 0 or ours == pb.SerializeToString()
        d = decode_sample_block(codec.encode(0.25, first, x))
        assert _bits_equal(d.samples, x)
        assert (d.start_time, d.sample_rate, d.first_sample) == (0.25, 1000.0, first)
        assert d.names == ["a", "b", "c"] and d.units == ["m", "N", ""]


def test_decoder_rejects_inconsistent_blocks():
    cls = _protobuf_class(sample_block_descriptor())
    v1 = cls(n_samples=4)
    v1.channels.add(name="a", values=[0.0] * 4)
    v1.channels.add(name="b", values=[0.0] * 3)
    with pytest.raises(WireError, match=r"different sample counts \(a: 4, b: 3\)"):
        decode_sample_block(v1.SerializeToString())
    v2 = cls(n_samples=2, samples=[1.0, 2.0, 3.0])
    v2.channels.add(name="a")
    v2.channels.add(name="b")
    with pytest.raises(WireError, match="3 samples do not fill 2 channels"):
        decode_sample_block(v2.SerializeToString())
    v2.samples.append(4.0)
    v2.n_samples = 3
    with pytest.raises(WireError, match="block declares 3 samples but holds 2"):
        decode_sample_block(v2.SerializeToString())
    v2.n_samples = 2
    v2.channels[0].values.append(1.0)
    with pytest.raises(WireError, match="both per channel and in 'samples'"):
        decode_sample_block(v2.SerializeToString())
    data = BlockCodec(10.0, ["a"], [""]).encode(0.0, 0, np.zeros((4, 1)))
    with pytest.raises(WireError, match="runs past the message end"):
        decode_sample_block(data[:-3])


# -- records ----------------------------------------------------------------------------


def test_records_in_log_time_order_with_nonfinite_as_null(tmp_path):
    path = tmp_path / "ev.mcap"
    with M.McapWriter(path, clock=None) as w:
        w.write_record("/events", {"type": "trip", "time_s": 2.0, "value": float("nan")})
        w.write_record("/events", {"type": "warning", "time_s": 0.5})
        w.write_record("/events", {"type": "state", "reason": "second at 2 s"}, log_time_s=2.0)
        w.write_record("/summary", {"frf": np.array([1.0, 2.0]), "n": np.int64(3)})
    assert [r["type"] for r in M.read_records(path, "/events")] == ["warning", "trip", "state"]
    assert M.read_records(path, "/events")[1]["value"] is None
    assert M.read_records(path, "/summary") == [{"frf": [1.0, 2.0], "n": 3}]
    assert M.read_records(path, "/nope", missing_ok=True) == []
    with pytest.raises(FormatError, match=r"no topic '/nope'; topics are /events, /summary"):
        M.read_records(path, "/nope")
    info = {t.topic: t for t in M.describe_topics(path)}
    assert info["/events"].kind == "records" and info["/events"].schema_name == "rigctl.Event"


def test_read_records_refuses_a_time_history_topic(tmp_path):
    path = tmp_path / "rec.mcap"
    M.write_mcap(path, {"/samples": _record(20)})
    with pytest.raises(FormatError, match="holds 'protobuf' messages, not JSON records"):
        M.read_records(path, "/samples")


# -- malformed files ------------------------------------------------------------------------


def test_not_mcap_missing_and_truncated_files(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not MCAP\n" * 10)
    with pytest.raises(FormatError, match=r"notes\.mcap: not an MCAP file"):
        M.read_time_history(text)
    with pytest.raises(FormatError, match=r"absent\.mcap: cannot open"):
        M.list_topics(tmp_path / "absent.mcap")
    good = tmp_path / "good.mcap"
    M.write_mcap(good, {"/samples": _record(500)})
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(FormatError, match=r"cut\.mcap: no MCAP footer.*rigctl recover"):
        M.read_time_history(cut)


def test_missing_topic_and_foreign_schema(tmp_path):
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("foxglove.Log", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/samples", "json", sid)
        w.add_message(cid, 0, b'{"message": "hi"}', 0)
        w.finish()
    with pytest.raises(FormatError, match=r"has 0 time-history topics.*all topics: /samples"):
        M.read_time_history(path)
    with pytest.raises(
        FormatError,
        match=r"topic '/samples' is not a rigctl time history: it has schema "
        r"'foxglove.Log' \(jsonschema\)",
    ):
        M.read_time_history(path, "/samples")
    with pytest.raises(FormatError, match="no topic '/drive'; topics are /samples"):
        M.read_time_history(path, "/drive")


def _file_with_blocks(path, blocks, meta_channels=("a",), rate=10.0, layout="time_history/1"):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("rigctl.SampleBlock", "protobuf", sample_block_descriptor())
        meta = {
            "rigctl.layout": layout,
            "sample_rate_hz": repr(rate),
            "channels": json.dumps([{"name": n} for n in meta_channels]),
        }
        cid = w.register_channel("/samples", "protobuf", sid, meta)
        for i, data in enumerate(blocks):
            w.add_message(cid, i, data, i)
        w.finish()


def test_inconsistent_blocks_raise_format_error(tmp_path):
    a = BlockCodec(10.0, ["a"], [""])
    ab = BlockCodec(10.0, ["a", "b"], ["", ""])
    cases = {
        "wrong_channels": ([ab.encode(0.0, 0, np.zeros((5, 2)))], r"channels \['a', 'b'\] differ"),
        "overlap": (
            [a.encode(0.0, 0, np.zeros((5, 1))), a.encode(0.3, 3, np.zeros((5, 1)))],
            "block at sample 3 overlaps the previous one, which ends at sample 5",
        ),
        "rate": ([BlockCodec(20.0, ["a"], [""]).encode(0, 0, np.zeros((2, 1)))], "sample rate 20"),
        "bad_wire": ([b"\x2a\xff\xff\xff\x0f"], r"block 0: field 5: length \d+ runs past"),
        "lengths": (
            [ab.encode(0.0, 0, np.zeros((2, 2)))[:-8]],
            "runs past the message end",
        ),
    }
    for name, (blocks, match) in cases.items():
        path = tmp_path / f"{name}.mcap"
        chans = ("a", "b") if name == "lengths" else ("a",)
        _file_with_blocks(path, blocks, chans)
        with pytest.raises(FormatError, match=match):
            M.read_time_history(path)
    path = tmp_path / "layout.mcap"
    _file_with_blocks(path, [], layout="time_history/9")
    with pytest.raises(FormatError, match="layout 'time_history/9'; this rigctl reads"):
        M.read_time_history(path, "/samples")
    path = tmp_path / "rate.mcap"
    _file_with_blocks(path, [], rate=-1.0)
    with pytest.raises(FormatError, match=r"bad channel metadata.*-1.0 Hz is not finite and > 0"):
        M.read_time_history(path)


def test_writer_refuses_bad_input(tmp_path):
    with pytest.raises(InputError, match=r"chunk_period_s must be in \(0, 1\] s, got 2"):
        M.McapWriter(tmp_path / "a.mcap", chunk_period_s=2)
    with pytest.raises(InputError, match="compression 'gzip' is not one of none, zstd, lz4"):
        M.McapWriter(tmp_path / "a.mcap", compression="gzip")
    with pytest.raises(FormatError, match="cannot create"):
        M.McapWriter(tmp_path / "no" / "such" / "dir.mcap")
    w = M.McapWriter(tmp_path / "b.mcap", clock=None)
    h = w.add_time_history_topic("/samples", 100.0, ["a", "b"])
    with pytest.raises(InputError, match="topic '/samples' is already declared"):
        w.add_time_history_topic("/samples", 100.0, ["a"])
    with pytest.raises(SignalError, match=r"must have shape \(n, 2\), got \(3, 3\)"):
        w.write_block(h, 0.0, np.zeros((3, 3)))
    w.write_block(h, 0.0, np.zeros((10, 2)))
    with pytest.raises(SignalError, match="not on the sample grid"):
        w.write_block(h, 0.1051, np.zeros((10, 2)))
    with pytest.raises(SignalError, match=r"overlaps the previous block, which ends at 0\.1 s"):
        w.write_block(h, 0.05, np.zeros((10, 2)))
    with pytest.raises(InputError, match="'/events' is not a declared time-history topic"):
        w.write_block("/events", 0.0, np.zeros((1, 2)))
    with pytest.raises(SignalError, match="sample rate must be finite"):
        w.add_time_history_topic("/x", 0.0, ["a"])
    w.close()
    w.close()
    with pytest.raises(InputError, match="the writer is closed"):
        w.write_record("/events", {"type": "state"})
    assert M.read_time_history(tmp_path / "b.mcap").n_samples == 10
    with pytest.raises(InputError, match="must be a TimeHistory"):
        M.write_mcap(tmp_path / "c.mcap", {"/x": np.zeros(3)})


def test_file_whose_summary_omits_channels_is_read_from_the_data_section(tmp_path):
    path = tmp_path / "norepeat.mcap"
    x = np.arange(6.0).reshape(3, 2)
    with open(path, "wb") as f:
        w = Writer(f, repeat_channels=False, repeat_schemas=False)
        w.start()
        sid = w.register_schema("rigctl.SampleBlock", "protobuf", sample_block_descriptor())
        meta = {
            "rigctl.layout": "time_history/1",
            "sample_rate_hz": "10.0",
            "channels": json.dumps([{"name": "a"}, {"name": "b", "unit": "N", "kind": "load"}]),
        }
        cid = w.register_channel("/samples", "protobuf", sid, meta)
        w.add_message(cid, 0, BlockCodec(10.0, ["a", "b"], ["", "N"]).encode(0.0, 0, x), 0)
        w.finish()
    back = M.read_time_history(path)
    np.testing.assert_array_equal(back.samples, x)
    assert back.channels[1] == Channel("b", "N", "load")
