"""Throughput and memory of rigctl's MCAP reading and writing.

Eight channels at 1 kHz (the rig's recording rate). For each case the median
of several repeats is reported as sample frames per second (one frame = one
sample of every channel), float64 values per second, and the multiple of real
time (seconds of data per second of wall clock). Peak memory (tracemalloc) of
streaming writes and reads is measured for two record lengths to show that it
does not grow with the record.

Usage::

    python tools/bench/mcap_io.py [--seconds 600] [--repeats 5] [--blocks 20,100] [--json]

Streaming writes use the default McapWriter settings (0.5-s chunks, blocks
shorter than 0.1 s merged into 0.1-s messages); the memory table streams
blocks of the first size in ``--blocks``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rigctl.io import mcap as M
from rigctl.signals import Channel, TimeHistory

RATE_HZ = 1000.0
N_CHANNELS = 8
GOAL_X_REAL_TIME = 1000.0


def _record(seconds: float) -> TimeHistory:
    n = int(seconds * RATE_HZ)
    rng = np.random.default_rng(0)
    chans = [Channel(f"ch{i}", "m", "lvdt") for i in range(N_CHANNELS)]
    return TimeHistory(RATE_HZ, chans, rng.standard_normal((n, N_CHANNELS)) * 1e-3)


def _stream_write(path: Path, th: TimeHistory, block: int, compression: str) -> None:
    with M.McapWriter(path, chunk_period_s=0.5, compression=compression) as w:
        h = w.add_time_history_topic("/samples", th.sample_rate, th.channels)
        x = th.samples
        for i in range(0, th.n_samples, block):
            w.write_block(h, i / th.sample_rate, x[i : i + block])


def _stream_read(path: Path) -> int:
    return sum(b.samples.shape[0] for b in M.iter_blocks(path))


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _peak_bytes(fn: Callable[[], object]) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def run(seconds: float, repeats: int, blocks: list[int], compression: str) -> dict:
    th = _record(seconds)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        mem_path = Path(d) / "memory.mcap"
        stream_path = Path(d) / "stream.mcap"
        cases = [
            (
                "write_mcap (in memory)",
                lambda: M.write_mcap(mem_path, {"/samples": th}, compression=compression),
            ),
            ("read_time_history", lambda: M.read_time_history(mem_path)),
            *[
                (
                    f"McapWriter.write_block ({b}-sample blocks)",
                    lambda b=b: _stream_write(stream_path, th, b, compression),
                )
                for b in blocks
            ],
            ("iter_blocks (streaming read)", lambda: _stream_read(stream_path)),
        ]
        for name, fn in cases:
            fn()  # warm up (imports, page cache) and create the file read next
            t = _median_time(fn, repeats)
            rows.append(
                {
                    "case": name,
                    "median_s": t,
                    "frames_per_s": th.n_samples / t,
                    "values_per_s": th.n_samples * N_CHANNELS / t,
                    "x_real_time": th.duration / t,
                }
            )
        bytes_per_frame = stream_path.stat().st_size / th.n_samples
        memory = []
        for length in (seconds / 10, seconds):
            short = _record(length)
            path = Path(d) / f"mem_{length:g}.mcap"
            write_peak = _peak_bytes(
                lambda s=short, p=path: _stream_write(p, s, blocks[0], compression)
            )
            read_peak = _peak_bytes(lambda p=path: _stream_read(p))
            memory.append(
                {
                    "record_s": length,
                    "record_mib": short.samples.nbytes / 2**20,
                    "stream_write_peak_mib": write_peak / 2**20,
                    "stream_read_peak_mib": read_peak / 2**20,
                }
            )
    return {
        "record_s": seconds,
        "channels": N_CHANNELS,
        "sample_rate_hz": RATE_HZ,
        "repeats": repeats,
        "block_samples": blocks,
        "compression": compression,
        "bytes_per_frame": bytes_per_frame,
        "goal_x_real_time": GOAL_X_REAL_TIME,
        "throughput": rows,
        "memory": memory,
    }


def _print_table(res: dict) -> None:
    print(
        f"MCAP I/O: {res['channels']} channels at {res['sample_rate_hz']:g} Hz, "
        f"{res['record_s']:g} s record, median of {res['repeats']}, "
        f"compression {res['compression']}, {res['bytes_per_frame']:.1f} bytes per frame"
    )
    print(f"{'case':<42} {'median s':>9} {'frames/s':>12} {'values/s':>12} {'x real time':>12}")
    for r in res["throughput"]:
        flag = "" if r["x_real_time"] >= res["goal_x_real_time"] else "  (below goal)"
        print(
            f"{r['case']:<42} {r['median_s']:>9.3f} {r['frames_per_s']:>12.3e} "
            f"{r['values_per_s']:>12.3e} {r['x_real_time']:>12.0f}{flag}"
        )
    print(f"goal: {res['goal_x_real_time']:g}x real time for writing and reading")
    print()
    print(
        f"{'record s':>9} {'samples MiB':>12} {'stream write peak MiB':>22} "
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
    p.add_argument("--compression", default="none", choices=["none", "zstd", "lz4"])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    blocks = [int(b) for b in args.blocks.split(",")]
    res = run(args.seconds, args.repeats, blocks, args.compression)
    if args.json:
        print(json.dumps(res))
    else:
        _print_table(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
