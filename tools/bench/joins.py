"""Cost of the commanded-sequence checks and the trip ramp (rigctl.runtime.safety).

* ``trip_ramp``: computed once, at the cycle a trip or an abort happens,
  inside the real-time loop (the cycle after it sends the ramp's first row),
  from a setpoint moving at 0.9 m/s; its median is the extra time of that
  one cycle.
* ``build_program``: the whole commanded sequence of a drive, built and
  checked; ``play_drive`` runs it twice (pre-flight from home, then the loop
  from the measured start), before any motion. ``refuse`` on a drive at
  rest, ``ramp`` on one whose ends move at 0.5 m/s.

    python tools/bench/joins.py [--seconds 120] [--repeats 50] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from rigctl.config import load_rig_config
from rigctl.runtime.safety import build_program, trip_ramp


def _median_us(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=120.0, help="drive length (s)")
    p.add_argument("--repeats", type=int, default=50)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    rig = load_rig_config(env={})
    fs = float(rig.sample_rate_hz)
    # a sine moving at 0.5 m/s at both ends (10 mm, 50 rad/s), and the same faded to rest
    t = np.arange(round(args.seconds * fs)) / fs
    x = 0.01 * np.sin(50.0 * t)
    moving = np.c_[x, -0.5 * x]
    n_fade = round(fs)
    w = 0.5 - 0.5 * np.cos(np.pi * np.arange(n_fade) / n_fade)
    at_rest = moving.copy()
    at_rest[:n_fade] *= w[:, None]
    at_rest[-n_fade:] *= w[::-1, None]
    at_rest[0] = at_rest[-1] = 0.0
    sp = np.array([0.02, -0.01])
    prev = sp - np.array([0.9, -0.45]) / fs
    rows = {
        "trip_ramp_us": _median_us(lambda: trip_ramp(rig, sp, prev), args.repeats),
        "build_program_refuse_us": _median_us(
            lambda: build_program(rig, at_rest, [0.0, 0.0]), max(5, args.repeats // 5)
        ),
        "build_program_ramp_us": _median_us(
            lambda: build_program(rig, moving, [0.0, 0.0], join="ramp"), max(5, args.repeats // 5)
        ),
        "drive_seconds": args.seconds,
    }
    if args.json:
        print(json.dumps(rows))
        return
    print(f"trip_ramp from 0.9 m/s:           median {rows['trip_ramp_us']:8.0f} us")
    print(
        f"build_program, {args.seconds:g} s at rest:    median "
        f"{rows['build_program_refuse_us']:8.0f} us"
    )
    print(
        f"build_program, {args.seconds:g} s, join ramp: median "
        f"{rows['build_program_ramp_us']:8.0f} us"
    )


if __name__ == "__main__":
    main()
