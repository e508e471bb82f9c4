"""Speed of the simulated rig in virtual time at the default 1 kHz.

For the linear and the default nonlinear plant, per-sample exchange (the
drive loop's path: ``driver.exchange`` once per cycle) and block exchange
(``driver.exchange_block``), it plays a band-limited random drive of a few mm
on both posts and prints samples per second and the multiple of real time
(median of the repeats, and the ratio of each row to the first).

    python tools/bench/sim_speed.py [--seconds 10] [--repeats 5] [--block 1000] [--json]

The requirement is at least 200x real time for the default
nonlinear rig at 1 kHz. Timings on a shared machine vary: read the median,
and the best repeat, which other processes on the machine disturb least.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time

import numpy as np

from drivers.sim import SimDriver
from rigctl.config import load_rig_config


def _drive(n: int, fs: float, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    spec = np.fft.rfft(rng.standard_normal((n, 2)), axis=0)
    f = np.fft.rfftfreq(n, 1.0 / fs)
    spec[(f < 0.5) | (f > 40.0)] = 0.0
    x = np.fft.irfft(spec, n, axis=0)
    return 0.004 * x / x.std(axis=0)


def _time_run(nonlinear: bool, mode: str, drive: np.ndarray, block: int) -> tuple[float, float]:
    """Wall-clock and CPU seconds of one run."""
    rig = load_rig_config(env={})
    driver = SimDriver(rig, {"nonlinear": nonlinear})
    driver.configure()
    driver.activate()
    n = drive.shape[0]
    values = np.empty((n, len(driver.channels)))
    stamps = np.empty(n)
    t0, c0 = time.perf_counter(), time.process_time()
    if mode == "per-sample":
        exchange = driver.exchange
        for i in range(n):
            exchange(drive[i])
    else:
        for k in range(0, n, block):
            driver.exchange_block(
                drive[k : k + block], values[k : k + block], stamps[k : k + block]
            )
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    driver.close()
    return elapsed, cpu


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--block", type=int, default=1000, help="samples per exchange_block call")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    fs = 1000.0
    n = int(args.seconds * fs)
    drive = _drive(n, fs)
    rows = []
    for nonlinear in (False, True):
        for mode in ("per-sample", "block"):
            _time_run(nonlinear, mode, drive[: min(n, 2000)], args.block)  # warm-up
            runs = [_time_run(nonlinear, mode, drive, args.block) for _ in range(args.repeats)]
            times = [r[0] for r in runs]
            med = statistics.median(times)
            cpu = statistics.median(r[1] for r in runs)
            rows.append(
                {
                    "model": "nonlinear" if nonlinear else "linear",
                    "exchange": mode,
                    "samples": n,
                    "median_s": med,
                    "min_s": min(times),
                    "samples_per_s": n / med,
                    "x_real_time": n / fs / med,
                    "best_x_real_time": n / fs / min(times),
                    # process CPU of all threads (BLAS may add threads): not a speed
                    "cpu_s": cpu,
                }
            )
    base = rows[0]["median_s"]
    for r in rows:
        r["ratio_to_first"] = base / r["median_s"]
    info = {
        "benchmark": "sim_speed",
        "sample_rate_hz": fs,
        "repeats": args.repeats,
        "block": args.block,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "rows": rows,
    }
    if args.json:
        print(json.dumps(info))
        return 0
    print(f"simulated rig at {fs:.0f} Hz, {args.seconds:g} s per run, median of {args.repeats}")
    print(
        f"{'model':<10} {'exchange':<11} {'samples/s':>11} {'x real time':>12} "
        f"{'best x rt':>10} {'vs first':>9}"
    )
    for r in rows:
        print(
            f"{r['model']:<10} {r['exchange']:<11} {r['samples_per_s']:>11.0f} "
            f"{r['x_real_time']:>12.0f} {r['best_x_real_time']:>10.0f} "
            f"{r['ratio_to_first']:>9.2f}"
        )
    print(
        "x real time: median wall clock over the repeats; best: the fastest repeat "
        "(least disturbed by other processes on a shared machine)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
