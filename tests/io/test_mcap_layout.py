"""The layout of rigctl's MCAP files against independent readers: files of the
previous layout (``time_history/1``), the bulk decoder against message-by-
message decoding, the record layer against the official ``mcap`` readers,
and the state a process killed inside a hand-over leaves behind."""

from __future__ import annotations

import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex, SummaryOffset
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

import rigctl.io._mcap_blocks as blocks_module
import rigctl.io._mcap_records as records_module
from rigctl.errors import FormatError
from rigctl.io import mcap as M
from rigctl.io._mcap_schema import BlockCodec, decode_sample_block, sample_block_descriptor
from rigctl.signals import Channel, TimeHistory

DATA = Path(__file__).parent / "data"


def _protobuf_class(schema_data: bytes, name: str = "rigctl.SampleBlock"):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))


def _independent(path: Path, topic: str) -> dict[int, np.ndarray]:
    """Blocks of a topic by first sample, decoded by the official reader and
    the protobuf package from the schema stored in the file (either layout)."""
    out: dict[int, np.ndarray] = {}
    with open(path, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages(topics=[topic]):
            pb = _protobuf_class(schema.data).FromString(message.data)
            # A time_history/1 file's schema has no ``samples`` field.
            if "samples" in pb.DESCRIPTOR.fields_by_name and len(pb.samples):
                x = np.array(pb.samples).reshape(-1, len(pb.channels))
            else:
                x = np.array([list(c.values) for c in pb.channels]).T
            out[pb.first_sample] = x
    return out


def _v1_values(n: int, m: int) -> np.ndarray:
    # As tests/io/data/time_history_v1.mcap was written (exact arithmetic).
    i = np.arange(n, dtype=np.float64)[:, None]
    j = np.arange(m, dtype=np.float64)[None, :]
    x = (i * 0.37 + j) / 7.0 - 2.0
    x[0, 0], x[1, 0], x[2, 0], x[3, 0] = np.nan, np.inf, -0.0, 5e-324
    return x


# -- files of the previous layout ------------------------------------------------------


def test_file_written_by_the_previous_code_is_read():
    """time_history_v1.mcap was written by rigctl at commit 9a2b0b0 (layout
    time_history/1, the mcap package's writer): 200 Hz, 10-sample blocks
    merged into 0.1-s messages, 0.25-s chunks, the block at 200 dropped."""
    path = DATA / "time_history_v1.mcap"
    th = M.read_time_history(path)
    x = _v1_values(400, 2)
    keep = np.r_[0:200, 210:400]
    assert th.samples[keep].tobytes() == x[keep].tobytes()
    assert np.isnan(th.samples[200:210]).all()
    assert th.metadata["gaps"] == [[2.5, 2.55]] and th.start_time == 1.5
    assert th.sample_rate == 200.0 and th.metadata["source"] == "v1 test file"
    assert th.channels == (
        Channel("middle_lvdt", "m", "lvdt", "suspension deflection"),
        Channel("rear_load", "N", "load"),
    )
    stored = {b.first_sample: b.samples for b in M.iter_blocks(path)}
    independent = _independent(path, "/samples")
    assert sorted(stored) == sorted(independent)
    assert all(stored[k].tobytes() == independent[k].tobytes() for k in stored)
    assert M.read_records(path, "/events")[0]["reason"] == "test"
    assert M.read_metadata(path) == {"made_by": "rigctl 9a2b0b0"}


def test_shipped_example_reads_like_an_independent_decoder(repo_root):
    path = repo_root / "config" / "examples" / "iso8608-c-85kmh.mcap"
    for info in M.describe_topics(path):
        if info.kind != "time_history":
            continue
        th = M.read_time_history(path, info.topic)
        blocks = _independent(path, info.topic)
        assert th.samples.tobytes() == np.concatenate([blocks[k] for k in sorted(blocks)]).tobytes()


# -- bulk decoding ---------------------------------------------------------------------


def _varied_file(path: Path) -> tuple[TimeHistory, np.ndarray]:
    """Two time histories and records interleaved; blocks of many lengths, a
    gap, first-sample indices across the varint sizes (128, 16384)."""
    rng = np.random.default_rng(21)
    slow = TimeHistory(50.0, ["s"], rng.standard_normal((900, 1)))
    x = rng.standard_normal((20_000, 3))
    with M.McapWriter(path, chunk_period_s=0.2, clock=None, chunk_size=50_000) as w:
        h = w.add_time_history_topic("/fast", 1000.0, ["a", "b", "c"])
        hs = w.add_time_history_topic("/slow", 50.0, slow.channels)
        i, j, k = 0, 0, 0
        sizes = [20, 20, 7, 100, 250, 1, 33]
        while i < len(x):
            n = sizes[k % len(sizes)]
            if k != 40:  # a dropped block
                w.write_block(h, i / 1000.0, x[i : i + n])
            while j < len(slow.samples) and j * 20 <= i:  # the slow topic keeps up
                w.write_block(hs, j / 50.0, slow.samples[j : j + 1])
                j += 1
            if k % 17 == 0:
                w.write_record("/events", {"type": "state", "time_s": i / 1000.0})
            i, k = i + n, k + 1
    return slow, x


def test_bulk_decoder_matches_message_by_message(tmp_path, monkeypatch):
    path = tmp_path / "varied.mcap"
    _varied_file(path)
    fast = M.read_time_history(path, "/fast")
    fast_blocks = [(b.first_sample, b.start_time, b.samples) for b in M.iter_blocks(path, "/fast")]
    slow = M.read_time_history(path, "/slow")
    # Every message alone, by the field-by-field decoder.
    monkeypatch.setattr(blocks_module, "learn_layout", lambda *a: None)
    assert M.read_time_history(path, "/fast").samples.tobytes() == fast.samples.tobytes()
    alone = [(b.first_sample, b.start_time, b.samples) for b in M.iter_blocks(path, "/fast")]
    assert [b[:2] for b in alone] == [b[:2] for b in fast_blocks]
    assert all(a[2].tobytes() == b[2].tobytes() for a, b in zip(alone, fast_blocks, strict=True))
    assert M.read_time_history(path, "/slow") == slow
    # And against the official reader with the protobuf package.
    independent = _independent(path, "/fast")
    assert sorted(independent) == [b[0] for b in fast_blocks]
    # Short blocks merged into messages of up to 100 samples, the 250-sample
    # ones alone: over a hundred messages, first indices past 2**14.
    assert len(independent) > 100 and max(independent) > 16_384


def test_varied_file_round_trips(tmp_path):
    path = tmp_path / "varied.mcap"
    slow, x = _varied_file(path)
    back = M.read_time_history(path, "/fast")
    sizes = [20, 20, 7, 100, 250, 1, 33]
    start, n_dropped = sum(sizes * 5) + sum(sizes[:5]), sizes[40 % 7]  # block 40
    missing = np.isnan(back.samples).all(axis=1)
    assert np.flatnonzero(missing).tolist() == list(range(start, start + n_dropped))
    assert back.metadata["gaps"] == [[start / 1000.0, (start + n_dropped) / 1000.0]]
    assert back.samples[~missing].tobytes() == x[~missing].tobytes()
    assert M.read_time_history(path, "/slow") == slow
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.chunk_count == len(summary.chunk_indexes) > 5


def test_a_message_laid_out_unlike_its_run_is_decoded_alone(tmp_path):
    """Ten equal-length messages from another writer, the fifth with two
    fields swapped (same length, different fixed bytes)."""
    codec = BlockCodec(100.0, ["a", "b"], ["m", "m"])
    x = np.random.default_rng(3).standard_normal((100, 2))
    path = tmp_path / "swapped.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("rigctl.SampleBlock", "protobuf", sample_block_descriptor())
        meta = {
            "rigctl.layout": "time_history/2",
            "sample_rate_hz": "100.0",
            "channels": json.dumps([{"name": "a", "unit": "m"}, {"name": "b", "unit": "m"}]),
        }
        cid = w.register_channel("/samples", "protobuf", sid, meta)
        for k in range(10):
            data = codec.encode(k / 10, 10 * k, x[10 * k : 10 * k + 10])
            if k == 4:  # start_time (9 bytes) and rate (9 bytes) swapped
                data = data[9:18] + data[:9] + data[18:]
            assert len(data) == len(codec.encode(0.0, 10, x[:10]))
            w.add_message(cid, k, data, k)
        w.finish()
    back = M.read_time_history(path)
    assert back.samples.tobytes() == x.tobytes()
    assert [b.start_time for b in M.iter_blocks(path)] == [k / 10 for k in range(10)]


def test_out_of_order_blocks_are_sorted_and_overlaps_refused(tmp_path):
    codec = BlockCodec(10.0, ["a"], [""])
    x = np.arange(30.0).reshape(30, 1)
    for name, order, match in [("ooo", [1, 0, 2], None), ("overlap", [0, 1, 1], "overlaps")]:
        path = tmp_path / f"{name}.mcap"
        with open(path, "wb") as f:
            w = Writer(f)
            w.start()
            sid = w.register_schema("rigctl.SampleBlock", "protobuf", sample_block_descriptor())
            meta = {"rigctl.layout": "time_history/2", "sample_rate_hz": "10.0",
                    "channels": json.dumps([{"name": "a"}])}  # fmt: skip
            cid = w.register_channel("/samples", "protobuf", sid, meta)
            for seq, k in enumerate(order):
                w.add_message(cid, seq, codec.encode(k, 10 * k, x[10 * k : 10 * k + 10]), seq)
            w.finish()
        if match:
            with pytest.raises(FormatError, match=match):
                M.read_time_history(path)
        else:
            back = M.read_time_history(path)
            assert back.samples.tobytes() == x.tobytes() and back.start_time == 0.0


# -- the record layer against the official readers --------------------------------------


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_official_readers_accept_every_record(tmp_path, compression):
    path = tmp_path / "rec.mcap"
    x = np.random.default_rng(4).standard_normal((5000, 4))
    with M.McapWriter(
        path, {"rig": "sim"}, chunk_period_s=0.1, clock=None, compression=compression,
        chunk_size=50_000,
    ) as w:  # fmt: skip
        h = w.add_time_history_topic("/samples", 1000.0, ["a", "b", "c", "d"])
        for i in range(0, 5000, 20):
            w.write_block(h, i / 1000.0, x[i : i + 20])
            if i % 1000 == 0:
                w.write_record("/events", {"type": "state", "time_s": i / 1000.0})
    assert w.chunks > 3
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        messages = list(reader.iter_messages())
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
    stats = summary.statistics
    assert stats.message_count == len(messages) == 50 + 5
    assert stats.chunk_count == len(summary.chunk_indexes) == w.chunks
    assert dict(stats.channel_message_counts) == {1: 50, 2: 5}
    assert stats.message_start_time == 0 and stats.message_end_time == 4_900_000_000
    assert [m.name for m in metadata] == ["rigctl"]
    assert json.loads(metadata[0].metadata["rig"]) == "sim"
    blocks = [decode_sample_block(m.data).samples for _, c, m in messages if c.topic == "/samples"]
    assert np.concatenate(blocks).tobytes() == x.tobytes()
    # The records in file order (the non-seeking reader): every chunk's CRC,
    # and every message index entry pointing at its message in that chunk.
    with open(path, "rb") as f:
        records = list(StreamReader(f, skip_magic=False, emit_chunks=True).records)
    chunk = b""
    indexed = 0
    for rec in records:
        if isinstance(rec, Chunk):
            chunk = rec.data if compression == "none" else _decompress(rec)
            assert zlib.crc32(chunk) == rec.uncompressed_crc
        elif isinstance(rec, MessageIndex):
            for log_time, offset in rec.records:
                opcode, _ = struct.unpack_from("<BQ", chunk, offset)
                channel_id, _seq, t = struct.unpack_from("<HIQ", chunk, offset + 9)
                assert (opcode, channel_id, t) == (0x05, rec.channel_id, log_time)
                indexed += 1
    assert indexed == 55


def _decompress(chunk: Chunk) -> bytes:
    import zstandard

    return zstandard.ZstdDecompressor().decompress(chunk.data, chunk.uncompressed_size)


def test_summary_crc_and_offsets(tmp_path):
    path = tmp_path / "s.mcap"
    M.write_mcap(path, {"/x": TimeHistory(10.0, ["a"], np.arange(50.0))}, metadata={"k": 1})
    raw = path.read_bytes()
    footer = raw[-8 - 29 : -8]
    opcode, length, summary_start, offsets_start, crc = struct.unpack("<BQQQI", footer)
    assert (opcode, length) == (0x02, 20)
    assert zlib.crc32(raw[summary_start : len(raw) - 8 - 4]) == crc
    # The summary section read by the official record parser.
    section = StreamReader(io.BytesIO(raw[summary_start:]), skip_magic=True).records
    groups = {o.group_opcode: o for o in section if isinstance(o, SummaryOffset)}
    assert set(groups) == {0x03, 0x04, 0x0B, 0x08, 0x0D}
    for o in groups.values():
        assert summary_start <= o.group_start < offsets_start
        assert raw[o.group_start] == o.group_opcode or o.group_length == 0


# -- growing chunks and crashes ------------------------------------------------------


def test_uncompressed_chunk_grows_in_place_until_chunk_size(tmp_path):
    path = tmp_path / "grow.mcap"
    x = np.random.default_rng(5).standard_normal((10_000, 2))
    with M.McapWriter(path, chunk_period_s=0.1, clock=None, chunk_size=60_000) as w:
        h = w.add_time_history_topic("/samples", 1000.0, ["a", "b"])
        for i in range(0, 10_000, 100):
            w.write_block(h, i / 1000.0, x[i : i + 100])
    # 160 kB of samples handed over every 1.6 kB, chunks closed past 60 kB.
    assert w.hand_overs == 100 and w.chunks == 3
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert all(c.uncompressed_size >= 60_000 for c in chunks[:-1])
    assert M.read_time_history(path).samples.tobytes() == x.tobytes()


def test_killed_inside_a_hand_over_loses_nothing_handed_over(tmp_path, monkeypatch):
    """Snapshots of the file as a process killed at each step of a hand-over
    leaves it: after the new messages were appended but before the chunk's
    header covers them, after the header, and cut inside the appended part."""
    path = tmp_path / "live.mcap"
    x = np.random.default_rng(6).standard_normal((3000, 3))
    snapshots: list[tuple[str, bytes, int, int]] = []
    state = {"handed": 0, "writing": 0}
    real_pwrite = records_module.os.pwrite

    def pwrite(fd, data, offset):
        snapshots.append(("appended", path.read_bytes(), state["handed"], state["writing"]))
        n = real_pwrite(fd, data, offset)
        snapshots.append(("covered", path.read_bytes(), state["handed"], state["writing"]))
        return n

    monkeypatch.setattr(records_module.os, "pwrite", pwrite)
    with M.McapWriter(path, chunk_period_s=0.2, clock=None) as w:
        h = w.add_time_history_topic("/samples", 1000.0, ["a", "b", "c"])
        for i in range(0, 3000, 20):
            before = w.hand_overs
            state["writing"] = i + 20
            w.write_block(h, i / 1000.0, x[i : i + 20])
            if w.hand_overs > before:
                state["handed"] = i + 20
    assert len(snapshots) > 20
    for k, (when, data, handed, writing) in enumerate(snapshots):
        broken = tmp_path / f"broken{k}.mcap"
        broken.write_bytes(data)
        fixed = tmp_path / f"fixed{k}.mcap"
        M.recover(broken, fixed)
        back = M.read_time_history(fixed)
        # Everything of this hand-over is on disk in both states.
        assert back.n_samples == writing, (when, k)
        assert back.samples.tobytes() == x[:writing].tobytes()
        if k % 7 == 0 and when == "appended":
            # Cut inside the appended messages: the previous hand-over survives.
            for cut in (len(data) - 1, len(data) - 3000):
                broken.write_bytes(data[:cut])
                M.recover(broken, fixed)
                back = M.read_time_history(fixed)
                assert handed <= back.n_samples < writing
                assert back.samples.tobytes() == x[: back.n_samples].tobytes()
