"""Benchmark: the DSP of one identification and one drive update on long records.

For each configuration (drives x responses) a synthetic record of
``--hours`` at ``--rate`` Hz is made (band-limited noise on the drives,
responses through a MIMO system of second-order sections plus noise; not
timed), then these stages are timed:

``identify``        :func:`rigctl.dsp.frf.estimate_frf` (H1, Hann, 50 % overlap,
                    ``--segment-s`` segments), multiple and partial coherence
``invert``          :func:`rigctl.dsp.inverse.invert_frf` (Tikhonov, band limited)
``classic update``  :func:`rigctl.dsp.update.update_drive` over the whole record

Each stage runs ``--repeat`` times; the table shows the median wall time,
its multiple of real time (record duration / median) and the peak of the
memory the stage allocated (tracemalloc, measured in a separate run so the
tracing does not slow the timed runs). ``total`` is identify + invert +
classic update, the figure the 30 s / 2 GB budget is about.

Usage::

    python tools/bench/iterate_dsp.py [--hours 1] [--rate 1000] [--configs 2x4,4x4]
                                      [--repeat 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import resource
import time
import tracemalloc
from collections.abc import Callable

import numpy as np
import scipy.signal as ss

from rigctl.dsp.excitation import generate_excitation
from rigctl.dsp.frf import estimate_frf
from rigctl.dsp.inverse import invert_frf
from rigctl.dsp.update import update_drive


def _record(n_in: int, n_out: int, seconds: float, fs: float, seed: int = 0):
    """Drives and the responses of a modal MIMO system (2 Hz, 7 Hz, 12 Hz modes)."""
    exc = generate_excitation(
        [f"drive{i}" for i in range(n_in)], sample_rate_hz=fs, duration_s=seconds,
        rms_m=0.002, band_hz=(0.5, 40.0), seed=seed,
    )  # fmt: skip
    x = exc.drive.samples
    rng = np.random.default_rng(seed + 1)
    phi = rng.uniform(-1, 1, (n_out, 3))
    psi = rng.uniform(-1, 1, (n_in, 3))
    y = np.zeros((x.shape[0], n_out))
    for m, (f0, zeta) in enumerate(((2.0, 0.1), (7.0, 0.15), (12.0, 0.2))):
        w = 2 * np.pi * f0
        b, a = ss.bilinear([w * w], [1, 2 * zeta * w, w * w], fs)
        q = ss.lfilter(b, a, x @ psi[:, m])
        y += q[:, None] * phi[None, :, m]
    y += 0.01 * y.std() * rng.standard_normal(y.shape)
    return x, y


def _measure(fn: Callable[[], object], repeat: int) -> tuple[float, float, object]:
    """Median wall time (s), peak traced allocation (MB) and the last result."""
    times = []
    result = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return float(np.median(times)), peak / 1e6, result


def run(config: str, hours: float, fs: float, segment_s: float, repeat: int) -> dict:
    n_in, n_out = (int(v) for v in config.split("x"))
    seconds = hours * 3600.0
    x, y = _record(n_in, n_out, seconds, fs)
    seg = round(segment_s * fs)
    stages: dict[str, dict[str, float]] = {}

    def stage(name, fn):
        t, mb, res = _measure(fn, repeat)
        stages[name] = {"median_s": t, "x_real_time": seconds / t, "peak_alloc_mb": mb}
        return res

    frf = stage("identify", lambda: estimate_frf(x, y, fs, segment_length=seg))
    opts = {"band_hz": (0.5, 40.0), "regularisation": 1e-2}
    inv = stage("invert", lambda: invert_frf(frf, **opts))
    target = y * 1.1
    stage("classic update", lambda: update_drive(x, target, y, inv, fs_hz=fs))
    total = sum(stages[k]["median_s"] for k in ("identify", "invert", "classic update"))
    peak = max(stages[k]["peak_alloc_mb"] for k in ("identify", "invert", "classic update"))
    return {
        "config": config, "drives": n_in, "responses": n_out, "record_s": seconds,
        "sample_rate_hz": fs, "samples": x.shape[0], "segment_s": segment_s,
        "n_frequencies": frf.n_frequencies, "stages": stages,
        "total_s": total, "total_x_real_time": seconds / total,
        "record_mb": (x.nbytes + y.nbytes) / 1e6, "peak_stage_alloc_mb": peak,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hours", type=float, default=1.0, help="record length (h)")
    p.add_argument("--rate", type=float, default=1000.0, help="sample rate (Hz)")
    p.add_argument("--segment-s", type=float, default=8.0, help="FRF segment (s)")
    p.add_argument("--configs", default="2x4,4x4", help="drives x responses, comma separated")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    results = [run(c.strip(), args.hours, args.rate, args.segment_s, args.repeat)
               for c in args.configs.split(",")]  # fmt: skip
    max_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    if args.json:
        print(json.dumps({"results": results, "process_max_rss_mb": max_rss_mb}, indent=2))
        return 0
    print(f"{args.hours:g} h at {args.rate:g} Hz, {args.segment_s:g} s segments, "
          f"median of {args.repeat}")  # fmt: skip
    print(f"{'config':7s} {'stage':16s} {'median s':>9s} {'x real time':>12s} {'peak MB':>9s}")
    for r in results:
        for name, s in r["stages"].items():
            print(f"{r['config']:7s} {name:16s} {s['median_s']:9.2f} {s['x_real_time']:12.0f} "
                  f"{s['peak_alloc_mb']:9.0f}")  # fmt: skip
        print(f"{r['config']:7s} {'total':16s} {r['total_s']:9.2f} {r['total_x_real_time']:12.0f} "
              f"{r['peak_stage_alloc_mb']:9.0f}  (record {r['record_mb']:.0f} MB)")  # fmt: skip
    print(f"process max RSS {max_rss_mb:.0f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
