"""rigctl's MCAP writing and reading against the official ``mcap`` package's
raw path, side by side in one run.

Eight float64 channels at 1 kHz (the rig's recording rate), streamed in
blocks of 20 samples (the loop's 20-ms blocks) and 100 samples. For each
block size the cases are run in turn within every repetition (so a busy
machine slows them alike) and the median of the repetitions is reported:

- **rigctl write**: :class:`rigctl.io.mcap.McapWriter` with its defaults, as
  the recorder uses it: a hand-over to the operating system every 0.5 s of
  data (a killed process loses at most that), 1-MiB chunks, short blocks
  merged into 0.1-s messages, CRCs;
- **official write**: :class:`mcap.writer.Writer` with the default 1-MiB
  chunks, one message per block holding the block's raw bytes
  (``samples.tobytes()``), no compression (as rigctl), no schema; a process
  killed mid-way loses the open chunk, up to 16 s here;
- **official write, 0.5-s chunks**: the same, with a chunk closed every 0.5 s
  of data: the official path with rigctl's crash bound (for reference);
- **rigctl read**: :func:`rigctl.io.mcap.read_time_history`, the whole topic
  in one array (CRCs checked);
- **official read**: :func:`mcap.reader.make_reader` ``iter_messages``,
  ``np.frombuffer`` per message and one ``np.concatenate`` (CRCs not
  checked, the reader's default).

The ratios are official time / rigctl time (> 1: rigctl is faster); the
goal is >= 1 for writing and reading at both block sizes. Per-message costs
of the codecs and the streaming memory are printed after.

Usage::

    python tools/bench/mcap_io.py [--seconds 600] [--repeats 5] [--blocks 20,100]
                                  [--dir DIR] [--json]

Files go to ``--dir`` (default a memory-backed ``/dev/shm`` when there is one,
so that the figures measure the libraries rather than the disk).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import timeit
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from rigctl.io import mcap as M
from rigctl.io._mcap_schema import BlockCodec, decode_sample_block
from rigctl.signals import Channel

RATE_HZ = 1000.0
N_CHANNELS = 8
CRASH_PERIOD_S = 0.5
GOAL_RATIO = 1.0


def _samples(seconds: float) -> np.ndarray:
    n = int(seconds * RATE_HZ)
    return np.random.default_rng(0).standard_normal((n, N_CHANNELS)) * 1e-3


_CHANNELS = [Channel(f"ch{i}", "m", "lvdt") for i in range(N_CHANNELS)]


def rigctl_write(path: Path, x: np.ndarray, block: int) -> None:
    with M.McapWriter(path, chunk_period_s=CRASH_PERIOD_S) as w:
        h = w.add_time_history_topic("/samples", RATE_HZ, _CHANNELS)
        for i in range(0, len(x), block):
            w.write_block(h, i / RATE_HZ, x[i : i + block])


def official_write(path: Path, x: np.ndarray, block: int, chunk_period_s: float | None) -> None:
    every = None if chunk_period_s is None else round(chunk_period_s * RATE_HZ / block)
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        sid = w.register_schema("raw", "", b"")
        cid = w.register_channel("/samples", "raw", sid)
        for k, i in enumerate(range(0, len(x), block)):
            t = round(i / RATE_HZ * 1e9)
            w.add_message(cid, t, x[i : i + block].tobytes(), t)
            if every and (k + 1) % every == 0:
                w.flush()
        w.finish()


def rigctl_read(path: Path) -> np.ndarray:
    return M.read_time_history(path).samples


def rigctl_stream_read(path: Path) -> int:
    return sum(len(b.samples) for b in M.iter_blocks(path))


def official_read(path: Path) -> np.ndarray:
    with open(path, "rb") as f:
        parts = [
            np.frombuffer(m.data, dtype="<f8").reshape(-1, N_CHANNELS)
            for _, _, m in make_reader(f).iter_messages()
        ]
    return np.concatenate(parts)


def _fresh(path: Path) -> None:
    # Writing over an existing file would time its truncation too.
    path.unlink(missing_ok=True)


def _side_by_side(d: Path, x: np.ndarray, block: int, repeats: int) -> dict:
    paths = {k: d / f"{k}-{block}.mcap" for k in ("rigctl", "official", "official_05")}
    writes: dict[str, Callable[[], object]] = {
        "rigctl": lambda: rigctl_write(paths["rigctl"], x, block),
        "official": lambda: official_write(paths["official"], x, block, None),
        "official_05": lambda: official_write(paths["official_05"], x, block, CRASH_PERIOD_S),
    }
    reads: dict[str, Callable[[], object]] = {
        "rigctl": lambda: rigctl_read(paths["rigctl"]),
        "rigctl_stream": lambda: rigctl_stream_read(paths["rigctl"]),
        "official": lambda: official_read(paths["official"]),
        "official_05": lambda: official_read(paths["official_05"]),
    }
    times: dict[str, list[float]] = {f"write {k}": [] for k in writes}
    times.update({f"read {k}": [] for k in reads})
    for rep in range(repeats + 1):  # the first round warms up (imports, caches)
        for k, fn in writes.items():
            _fresh(paths[k])
            t0 = time.perf_counter()
            fn()
            if rep:
                times[f"write {k}"].append(time.perf_counter() - t0)
        for k, fn in reads.items():
            t0 = time.perf_counter()
            fn()
            if rep:
                times[f"read {k}"].append(time.perf_counter() - t0)
    back = rigctl_read(paths["rigctl"])
    if back.tobytes() != x.tobytes() or official_read(paths["official"]).tobytes() != x.tobytes():
        raise SystemExit("round trip is not bit-exact: the figures would mean nothing")
    med = {k: statistics.median(v) for k, v in times.items()}
    with open(paths["rigctl"], "rb") as f:
        summary = make_reader(f).get_summary()
    return {
        "block_samples": block,
        "median_s": med,
        "write_ratio": med["write official"] / med["write rigctl"],
        "read_ratio": med["read official"] / med["read rigctl"],
        "rigctl_chunks": summary.statistics.chunk_count,
        "rigctl_messages": summary.statistics.message_count,
        "file_bytes": {k: p.stat().st_size for k, p in paths.items()},
    }


def _per_message_us(block: int) -> dict:
    """Encode and decode cost of one message of ``block`` samples (us, best of 5)."""
    x = _samples(block / RATE_HZ)
    codec = BlockCodec(RATE_HZ, [c.name for c in _CHANNELS], [c.unit for c in _CHANNELS])
    data = codec.encode(1.5, 1500, x)
    k = 2000

    def best(fn: Callable[[], object]) -> float:
        return min(timeit.repeat(fn, number=k, repeat=5)) / k * 1e6

    return {
        "block_samples": block,
        "rigctl_encode_us": best(lambda: codec.encode(1.5, 1500, x)),
        "rigctl_decode_one_us": best(lambda: decode_sample_block(data)),
        "raw_tobytes_us": best(x.tobytes),
        "raw_frombuffer_us": best(lambda: np.frombuffer(data[-64:], "<f8").reshape(-1, 8)),
    }


def _peak_bytes(fn: Callable[[], object]) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def run(seconds: float, repeats: int, blocks: list[int], directory: str | None) -> dict:
    x = _samples(seconds)
    with tempfile.TemporaryDirectory(dir=directory) as tmp:
        d = Path(tmp)
        cases = [_side_by_side(d, x, b, repeats) for b in blocks]
        memory = []
        for length in (seconds / 10, seconds):
            short = _samples(length)
            path = d / f"mem_{length:g}.mcap"
            memory.append(
                {
                    "record_s": length,
                    "record_mib": short.nbytes / 2**20,
                    "stream_write_peak_mib": _peak_bytes(
                        lambda s=short, p=path: rigctl_write(p, s, blocks[0])
                    )
                    / 2**20,
                    "stream_read_peak_mib": _peak_bytes(lambda p=path: rigctl_stream_read(p))
                    / 2**20,
                }
            )
    real_dir = directory or tempfile.gettempdir()
    return {
        "record_s": seconds,
        "channels": N_CHANNELS,
        "sample_rate_hz": RATE_HZ,
        "repeats": repeats,
        "dir": real_dir,
        "goal_ratio": GOAL_RATIO,
        "side_by_side": cases,
        "per_message": [_per_message_us(b) for b in (20, 100)],
        "memory": memory,
    }


def _print_table(res: dict) -> None:
    print(
        f"MCAP I/O: {res['channels']} channels at {res['sample_rate_hz']:g} Hz, "
        f"{res['record_s']:g} s of data, median of {res['repeats']} interleaved repetitions, "
        f"files in {res['dir']}"
    )
    names = {
        "write rigctl": "rigctl McapWriter (0.5-s hand-overs, 1-MiB chunks)",
        "write official": "official Writer, raw bytes, 1-MiB chunks",
        "write official_05": "official Writer, raw bytes, chunk every 0.5 s",
        "read rigctl": "rigctl read_time_history (one array)",
        "read rigctl_stream": "rigctl iter_blocks (streaming)",
        "read official": "official iter_messages + frombuffer + concatenate",
        "read official_05": "the same, file with 0.5-s chunks",
    }
    for case in res["side_by_side"]:
        b = case["block_samples"]
        print(
            f"\n{b}-sample blocks (rigctl: {case['rigctl_messages']} messages in "
            f"{case['rigctl_chunks']} chunks)"
        )
        print(f"  {'case':<54} {'median s':>9} {'x real time':>12}")
        for key, label in names.items():
            t = case["median_s"][key]
            print(f"  {label:<54} {t:>9.4f} {res['record_s'] / t:>12.0f}")
        for what in ("write", "read"):
            r = case[f"{what}_ratio"]
            flag = "" if r >= res["goal_ratio"] else "  (below goal)"
            print(f"  {what} ratio official/rigctl: {r:.2f}{flag}")
    print(f"\ngoal: ratio >= {res['goal_ratio']:g} for writing and reading at every block size")
    print("\nper message (us, best of 5):")
    for p in res["per_message"]:
        print(
            f"  {p['block_samples']:>3} samples: rigctl encode {p['rigctl_encode_us']:.2f}, "
            f"decode alone {p['rigctl_decode_one_us']:.2f} (bulk reading decodes runs of "
            f"messages together); raw tobytes {p['raw_tobytes_us']:.2f}, "
            f"frombuffer {p['raw_frombuffer_us']:.2f}"
        )
    print(
        f"\n{'record s':>9} {'samples MiB':>12} {'stream write peak MiB':>22} "
        f"{'stream read peak MiB':>21}"
    )
    for m in res["memory"]:
        print(
            f"{m['record_s']:>9g} {m['record_mib']:>12.1f} {m['stream_write_peak_mib']:>22.2f} "
            f"{m['stream_read_peak_mib']:>21.2f}"
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=600.0, help="record length (s of data)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument(
        "--blocks",
        default="20,100",
        help="samples per streamed block, comma-separated (20: the loop's 20-ms blocks)",
    )
    p.add_argument(
        "--dir",
        default="/dev/shm" if os.path.isdir("/dev/shm") else None,
        help="directory for the files (default /dev/shm when present)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    blocks = [int(b) for b in args.blocks.split(",")]
    res = run(args.seconds, args.repeats, blocks, args.dir)
    if args.json:
        print(json.dumps(res))
    else:
        _print_table(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
