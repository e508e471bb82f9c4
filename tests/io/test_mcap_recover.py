"""Hand-overs and chunks of the streaming writer, recovery of broken files
(including a writer killed with SIGKILL, and one killed inside a hand-over)
and the ``rigctl recover`` command."""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import textwrap
import tracemalloc

import numpy as np
import pytest
from mcap.reader import make_reader

from rigctl.cli import main
from rigctl.errors import FormatError, InputError
from rigctl.io import mcap as M
from rigctl.io._mcap_writer import DEFAULT_CHUNK_SIZE

RATE = 1000.0

# A writer that streams deterministic blocks until it is killed. After each
# write_block (which flushes when a rule says so) it prints the block index and
# its monotonic clock, so the test knows what the writer had done.
_CHILD = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    from rigctl.io.mcap import McapWriter

    path, period = sys.argv[1], float(sys.argv[2])
    block, pause = int(sys.argv[3]), float(sys.argv[4])
    w = McapWriter(path, {"run": "killed"}, chunk_period_s=period)
    h = w.add_time_history_topic("/samples", 1000.0, ["a", "b", "c"])
    i = 0
    while True:
        x = np.random.default_rng(i).standard_normal((block, 3))
        w.write_block(h, i * block / 1000.0, x)
        print(i, repr(time.monotonic()), flush=True)
        i += 1
        time.sleep(pause)
    """
)


def _expected_block(i: int, block: int) -> np.ndarray:
    return np.random.default_rng(i).standard_normal((block, 3))


def _run_and_kill(tmp_path, *, period: float, block: int, pause: float, kill_after: int):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path), str(period), str(block), str(pause)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stamps: list[float] = []
    try:
        while len(stamps) <= kill_after:
            line = proc.stdout.readline()
            assert line, f"writer died early: {proc.stderr.read()}"
            i, t = line.split()
            assert int(i) == len(stamps)
            stamps.append(float(t))
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    with pytest.raises(FormatError, match="no MCAP footer"):
        M.read_time_history(path)
    fixed = tmp_path / "fixed.mcap"
    result = M.recover(path, fixed)
    back = M.read_time_history(fixed)
    n_blocks = back.n_samples // block
    assert back.n_samples == n_blocks * block
    for i in range(n_blocks):
        got = back.samples[i * block : (i + 1) * block]
        assert got.tobytes() == _expected_block(i, block).tobytes(), f"block {i} differs"
    assert M.read_metadata(fixed) == {"run": "killed"}
    # Short blocks are merged into messages: count samples, not messages.
    assert not result.complete and result.topics == {"/samples": result.messages}
    return stamps, n_blocks


def test_sigkilled_writer_keeps_every_block_older_than_a_chunk_period(tmp_path):
    # Data-time rule: 50-ms blocks, 0.2-s chunks. After block k was written,
    # every block ending at least one period before block k's end is on disk.
    block, period = 50, 0.2
    stamps, n_blocks = _run_and_kill(
        tmp_path, period=period, block=block, pause=0.002, kill_after=40
    )
    k = len(stamps) - 1
    ends = [(j + 1) * block / RATE for j in range(k + 1)]
    must = sum(1 for e in ends if e <= ends[k] - period + 1e-9)
    assert n_blocks >= must >= 30


def test_sigkilled_writer_flushes_by_wall_time_when_data_is_slow(tmp_path):
    # 10-ms blocks every ~50 ms of wall time: 13 blocks hold 0.13 s of data,
    # less than the 0.2-s period, so only the wall-time rule can have flushed.
    period = 0.2
    stamps, n_blocks = _run_and_kill(tmp_path, period=period, block=10, pause=0.05, kill_after=12)
    # Block k's flush check ran after block k-1 was reported, so the last
    # flush happened after stamps[k-1] - period and holds every earlier block.
    k = len(stamps) - 1
    must = sum(1 for s in stamps if s <= stamps[k - 1] - period)
    assert n_blocks >= must >= 1


def _chunked_file(tmp_path, n_blocks=50, block=20, period=0.1):
    # chunk_size=0: every hand-over closes a chunk, so that damage can be put
    # at chunk boundaries.
    path = tmp_path / "chunked.mcap"
    x = np.random.default_rng(7).standard_normal((n_blocks * block, 2))
    with M.McapWriter(
        path, {"k": 1}, chunk_period_s=period, clock=None, block_period_s=None, chunk_size=0
    ) as w:
        h = w.add_time_history_topic("/samples", RATE, ["a", "b"])
        for i in range(n_blocks):
            w.write_block(h, i * block / RATE, x[i * block : (i + 1) * block])
    with open(path, "rb") as f:
        chunks = sorted(
            make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset
        )
    return path, x, chunks


def test_hand_overs_on_data_time(tmp_path):
    _, _, chunks = _chunked_file(tmp_path)
    # 20-ms blocks and 0.1-s hand-overs, each closing a chunk: 5 blocks (100 ms
    # of data) per chunk.
    assert len(chunks) == 10
    for c in chunks:
        assert c.message_end_time - c.message_start_time == 80_000_000


def test_hand_overs_on_wall_time(tmp_path):
    now = [100.0]
    path = tmp_path / "w.mcap"
    w = M.McapWriter(path, chunk_period_s=0.5, clock=lambda: now[0])
    h = w.add_time_history_topic("/samples", RATE, ["a"])
    sizes = []
    for i in range(6):
        now[0] += 0.3  # wall time runs, data time hardly moves
        w.write_block(h, i / RATE, np.ones((1, 1)))
        sizes.append(path.stat().st_size)
    assert w.hand_overs == 3
    # The file grows at each hand-over (blocks 1, 3 and 5), and only then.
    assert [b > a for a, b in itertools.pairwise(sizes)] == [1, 0, 1, 0, 1]
    now[0] += 0.6
    w.poll()  # nothing pending: nothing to hand over
    assert w.hand_overs == 3
    w.write_record("/events", {"type": "state"})
    now[0] += 0.6
    w.poll()
    assert w.hand_overs == 4 and w.chunks == 0  # one chunk, still growing
    w.close()
    assert w.chunks == 1 and len(M.read_time_history(path).samples) == 6


@pytest.mark.parametrize("where", ["chunk_end", "mid_chunk", "mid_header"])
def test_recover_truncated_file_keeps_complete_chunks(tmp_path, where):
    path, x, chunks = _chunked_file(tmp_path)
    data = path.read_bytes()
    for n_complete in (1, 4, 9):
        c = chunks[n_complete]
        cut = {
            "chunk_end": c.chunk_start_offset,  # chunk n_complete not started
            "mid_chunk": c.chunk_start_offset + c.chunk_length // 2,
            "mid_header": c.chunk_start_offset + 5,
        }[where]
        broken = tmp_path / f"broken_{n_complete}.mcap"
        broken.write_bytes(data[:cut])
        fixed = tmp_path / f"fixed_{n_complete}.mcap"
        result = M.recover(broken, fixed)
        assert result.chunks == n_complete and result.messages == 5 * n_complete
        assert result.problems or where == "chunk_end"
        back = M.read_time_history(fixed)
        assert back.samples.tobytes() == x[: 100 * n_complete].tobytes()
        with open(fixed, "rb") as f:  # the official reader accepts the repaired file
            assert sum(1 for _ in make_reader(f).iter_messages()) == 5 * n_complete


def test_recover_drops_a_damaged_chunk_and_keeps_the_rest(tmp_path):
    path, x, chunks = _chunked_file(tmp_path)
    data = bytearray(path.read_bytes())
    c = chunks[3]
    data[c.chunk_start_offset + c.chunk_length - 40] ^= 0xFF  # inside a sample
    broken = tmp_path / "flipped.mcap"
    broken.write_bytes(bytes(data))
    with pytest.raises(FormatError, match="chunk CRC mismatch"):
        M.read_time_history(broken)
    fixed = tmp_path / "fixed.mcap"
    result = M.recover(broken, fixed)
    assert (result.chunks, result.bad_chunks, result.messages) == (9, 1, 45)
    assert result.complete
    back = M.read_time_history(fixed)
    assert back.metadata["gaps"] == [[0.3, 0.4]]
    assert np.isnan(back.samples[300:400]).all()
    keep = np.r_[0:300, 400:1000]
    assert back.samples[keep].tobytes() == x[keep].tobytes()


def test_recover_complete_file_and_failures(tmp_path):
    path, x, _ = _chunked_file(tmp_path)
    fixed = tmp_path / "copy.mcap"
    result = M.recover(path, fixed)
    assert result.complete and result.messages == 50 and result.metadata_records == 1
    assert M.read_time_history(fixed).samples.tobytes() == x.tobytes()
    assert M.read_metadata(fixed) == {"k": 1}
    text = tmp_path / "text.mcap"
    text.write_text("not an mcap file at all")
    with pytest.raises(FormatError, match=r"text\.mcap: not an MCAP file"):
        M.recover(text, tmp_path / "out.mcap")
    header_only = tmp_path / "header.mcap"
    header_only.write_bytes(path.read_bytes()[:60])
    out = tmp_path / "out.mcap"
    with pytest.raises(FormatError, match=r"header\.mcap: nothing recoverable"):
        M.recover(header_only, out)
    assert not out.exists()
    with pytest.raises(InputError, match="must not be the broken file itself"):
        M.recover(path, path)


def test_cli_recover(tmp_path, capsys):
    path, _, chunks = _chunked_file(tmp_path)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(path.read_bytes()[: chunks[6].chunk_start_offset + 3])
    fixed = tmp_path / "fixed.mcap"
    assert main(["recover", str(broken), "-o", str(fixed), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["messages"] == 30 and out["topics"] == {"/samples": 30} and not out["complete"]
    assert main(["recover", str(broken), "-o", str(fixed)]) == 0
    assert "recovered 30 messages from 6 chunks" in capsys.readouterr().out
    text = tmp_path / "text.mcap"
    text.write_text("plain text")
    assert main(["recover", str(text), "-o", str(tmp_path / "o.mcap")]) == 2
    err = capsys.readouterr().err
    assert "not an MCAP file" in err and "Traceback" not in err


def _peak_bytes(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_streaming_memory_does_not_grow_with_record_length(tmp_path):
    x = np.random.default_rng(8).standard_normal((100, 8))

    def write(seconds):
        def go():
            with M.McapWriter(tmp_path / f"{seconds}.mcap", clock=None) as w:
                h = w.add_time_history_topic("/samples", RATE, [f"c{i}" for i in range(8)])
                for i in range(seconds * 10):
                    w.write_block(h, i / 10, x)

        return go

    def read(seconds):
        return lambda: sum(1 for _ in M.iter_blocks(tmp_path / f"{seconds}.mcap"))

    write(5)()  # warm up imports and caches outside the measurement
    short, long = _peak_bytes(write(60)), _peak_bytes(write(200))
    # 3.3x more data (9 MB more samples); only the summary's chunk index grows
    # (some 100 bytes per 1-MiB chunk).
    assert long - short < 100_000
    assert long < 200_000  # the writer holds 0.5 s of data (32 kB), not a chunk
    # Reading holds a chunk (1 MiB) and the decoded blocks of one or two runs
    # of messages in it, whatever the length of the record.
    assert _peak_bytes(read(200)) < _peak_bytes(read(60)) + 100_000
    assert _peak_bytes(read(200)) < 3.5 * DEFAULT_CHUNK_SIZE
