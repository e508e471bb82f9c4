"""Speed and memory of the model-based drive computation.

Cases:

(a) :func:`rigctl.vehicle.response.shaker_transfer` for 10,000 frequencies at 20 speeds
    (one vectorised call with a speed vector): median of repeats; goal 1 s.
(b) ``rigctl target from-road`` for a 100 km ISO 8608 class C profile at
    85 km/h and 1 kHz (4.2 million samples of drive): profile synthesis plus
    ``target_from_road``, run in a child process so that its peak resident
    memory (``ru_maxrss``) is its own; median of repeats; goals 10 s and 1 GB.
(c) ``apply_frequency_response`` of a 4x4 response on 1 hour of 4 channels at
    1 kHz (the drive update of iteration), overlap-add and padded, in a child
    process each.

Ratios are goal / measured (above 1: the goal is met, by that factor); "x real
time" is seconds of signal per second of computation.

Usage::

    python tools/bench/model.py [--repeats 5] [--repeats-long 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import textwrap
import time

import numpy as np

from rigctl.vehicle.response import shaker_transfer

GOAL_TRANSFER_S = 1.0
GOAL_TARGET_S = 10.0
GOAL_TARGET_MB = 1024.0

_CHILD_TARGET = textwrap.dedent(
    """
    import json, resource, time
    from rigctl.config import VehicleConfig
    from rigctl.road import iso8608_profile, target_from_road
    from rigctl.vehicle.model import PitchPlaneModel
    model = PitchPlaneModel.from_config(VehicleConfig())
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    profile = iso8608_profile("C", 100_000.0, seed=1)
    t1 = time.perf_counter()
    target, drive = target_from_road(profile, model, 85 / 3.6, 1000.0)
    t2 = time.perf_counter()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"profile_s": t1 - t0, "target_s": t2 - t1, "total_s": t2 - t0,
                      "samples": drive.n_samples, "duration_s": drive.duration,
                      "rss_after_import_mb": base / 1024, "peak_rss_mb": peak / 1024}))
    """
)

_CHILD_FILTER = textwrap.dedent(
    """
    import json, resource, sys, time
    import numpy as np
    from rigctl.dsp.filtering import apply_frequency_response
    fs, n = 1000.0, 3_600_000
    w0, zeta = 2 * np.pi * 2.0, 0.06
    gains = np.arange(1.0, 17.0).reshape(4, 4, 1) / 16
    def response(f):
        s = 2j * np.pi * f
        return gains * (w0**2 / (s**2 + 2 * zeta * w0 * s + w0**2))[None, None, :]
    x = np.random.default_rng(0).standard_normal((n, 4))
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    y = apply_frequency_response(x, fs, response, method=sys.argv[1])
    t1 = time.perf_counter()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"total_s": t1 - t0, "duration_s": n / fs,
                      "rss_before_mb": base / 1024, "peak_rss_mb": peak / 1024}))
    """
)


def _transfer_case(repeats: int) -> dict:
    from rigctl.config import VehicleConfig
    from rigctl.vehicle.model import PitchPlaneModel

    model = PitchPlaneModel.from_config(VehicleConfig())
    freq = np.linspace(0.0, 500.0, 10_000)
    speeds = np.linspace(30.0, 100.0, 20) / 3.6
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        h = shaker_transfer(model, freq, speeds)
        times.append(time.perf_counter() - t0)
    assert h.shape == (20, 2, 10_000)
    med = statistics.median(times)
    return {
        "case": "(a) shaker_transfer 10k freq x 20 speeds",
        "median_s": med,
        "min_s": min(times),
        "goal_s": GOAL_TRANSFER_S,
        "ratio": GOAL_TRANSFER_S / med,
        "evaluations_per_s": 20 * 10_000 / med,
        "repeats": repeats,
    }


def _child(code: str, *argv: str) -> dict:
    out = subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _target_case(repeats: int) -> dict:
    runs = [_child(_CHILD_TARGET) for _ in range(repeats)]
    med = statistics.median(r["total_s"] for r in runs)
    peak = max(r["peak_rss_mb"] for r in runs)
    return {
        "case": "(b) target from-road 100 km ISO C, 85 km/h, 1 kHz",
        "median_s": med,
        "median_profile_s": statistics.median(r["profile_s"] for r in runs),
        "median_target_s": statistics.median(r["target_s"] for r in runs),
        "goal_s": GOAL_TARGET_S,
        "ratio": GOAL_TARGET_S / med,
        "samples": runs[0]["samples"],
        "x_real_time": runs[0]["duration_s"] / med,
        "peak_rss_mb": peak,
        "rss_after_import_mb": runs[0]["rss_after_import_mb"],
        "goal_mb": GOAL_TARGET_MB,
        "memory_ratio": GOAL_TARGET_MB / peak,
        "repeats": repeats,
    }


def _filter_case(method: str, repeats: int) -> dict:
    runs = [_child(_CHILD_FILTER, method) for _ in range(repeats)]
    med = statistics.median(r["total_s"] for r in runs)
    return {
        "case": f"(c) 4x4 response, 1 h x 4 ch at 1 kHz, {method}",
        "median_s": med,
        "x_real_time": runs[0]["duration_s"] / med,
        "peak_rss_mb": max(r["peak_rss_mb"] for r in runs),
        "rss_before_mb": runs[0]["rss_before_mb"],
        "repeats": repeats,
    }


def _table(rows: list[dict]) -> str:
    head = f"{'case':<52}{'median s':>10}{'goal s':>8}{'ratio':>7}{'x real':>9}{'peak MB':>9}"
    lines = [head, "-" * len(head)]
    for r in rows:
        goal = f"{r['goal_s']:.0f}" if "goal_s" in r else "-"
        ratio = f"{r['ratio']:.1f}" if "ratio" in r else "-"
        xrt = f"{r['x_real_time']:.0f}" if "x_real_time" in r else "-"
        mem = f"{r['peak_rss_mb']:.0f}" if "peak_rss_mb" in r else "-"
        lines.append(f"{r['case']:<52}{r['median_s']:>10.3f}{goal:>8}{ratio:>7}{xrt:>9}{mem:>9}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5, help="repeats of case (a)")
    p.add_argument("--repeats-long", type=int, default=3, help="repeats of cases (b) and (c)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    rows = [
        _transfer_case(args.repeats),
        _target_case(args.repeats_long),
        _filter_case("overlap-add", args.repeats_long),
        _filter_case("padded", args.repeats_long),
    ]
    if args.json:
        print(json.dumps({"cases": rows}))
    else:
        print(_table(rows))
        print(
            "peak MB: the child process's ru_maxrss (includes Python, numpy and scipy, "
            f"~{rows[1]['rss_after_import_mb']:.0f} MB after imports); ratio: goal / median"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
