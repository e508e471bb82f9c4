"""Benchmark: timing of the real-time drive loop at the rig's rate (1 kHz by
default) against the simulated rig in real time, with the MCAP recorder
running, once on an idle machine and once with the other core loaded.

For each scenario one ``play_drive`` with ``clock="realtime"`` plays a
``--duration`` s drive (a two-tone sine well inside the actuator limits) and
reports the cycle lateness percentiles (how long after its absolute deadline
each cycle started, us), overruns (whole periods skipped), cycles started
more than 1 ms late, the cycle compute time, the process CPU use (process
time / wall time, all threads: loop, sim, recorder) and dropped blocks. The
"loaded" scenario spawns a busy-loop subprocess pinned to another CPU than
the loop's and kills it by pid afterwards. A virtual-time run of the same
drive gives the baseline ratio: how many times real time the loop, the sim
and the recorder manage when nothing paces them. The "bare-idle" and
"bare-loaded" scenarios run the same clock, pinning and SCHED_FIFO with no
work at all: the floor of the machine (its hypervisor stalls), so that the
loop's own contribution can be told apart.

Goals on 2 cores: p99 lateness <= 100 us and <= 0.1 % of cycles over 1 ms
late, under load too. These machines see hypervisor stalls of a few ms:
judge by percentiles and miss counts, not by the single worst cycle.

Usage::

    python tools/bench/loop_jitter.py [--duration 60] [--rate 1000] [--json]
        [--scenarios bare-idle,bare-loaded,idle,loaded]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rigctl.config import load_rig_config
from rigctl.runtime.clock import RealTimeClock, enter_realtime, leave_realtime
from rigctl.runtime.loop import TimingStats
from rigctl.runtime.play import play_drive
from rigctl.signals import TimeHistory

GOAL_P99_US = 100.0
GOAL_LATE_FRACTION = 1e-3
SCENARIOS = ("bare-idle", "bare-loaded", "idle", "loaded")


def _drive(duration_s: float, rate_hz: float) -> TimeHistory:
    t = np.arange(round(duration_s * rate_hz)) / rate_hz
    x = 0.004 * np.sin(2 * np.pi * 1.7 * t) + 0.002 * np.sin(2 * np.pi * 7.3 * t)
    y = 0.004 * np.sin(2 * np.pi * 2.3 * t + 1.0) + 0.002 * np.sin(2 * np.pi * 5.1 * t)
    return TimeHistory(rate_hz, ["middle_drive", "rear_drive"], np.c_[x, y],
                       {"source": "loop_jitter benchmark"})


def _busy_loop(avoid_cpu: int) -> subprocess.Popen:
    cpus = sorted(os.sched_getaffinity(0) - {avoid_cpu}) or [avoid_cpu]
    code = (f"import os; os.sched_setaffinity(0, {{{cpus[0]}}})\n"
            "x = 0\nwhile True:\n    x += 1\n")
    return subprocess.Popen([sys.executable, "-c", code])


def _bare(duration_s: float, rate_hz: float) -> dict:
    """The machine's floor: the same clock, pinning and SCHED_FIFO, no work."""
    n = round(duration_s * rate_hz)
    clock = RealTimeClock()
    lateness = np.zeros(n)
    saved = enter_realtime(10)
    cpu0 = time.process_time()
    try:
        clock.start(1.0 / rate_hz)
        t0 = time.perf_counter()
        for i in range(n):
            lateness[i] = clock.wait()
        wall = time.perf_counter() - t0
    finally:
        leave_realtime(saved)
    t = TimingStats.from_arrays(lateness, np.zeros(n), overruns=clock.overruns, realtime=True,
                                wall_s=wall, cpu_s=time.process_time() - cpu0,
                                scheduling=saved[2])
    return _row(t, rate_hz, dropped=0, tripped=False)


def _row(t: TimingStats, rate_hz: float, *, dropped: int, tripped: bool) -> dict:
    return {
        "cycles": t.cycles,
        "lateness_us": t.lateness_us,
        "compute_us": t.compute_us,
        "overruns": t.overruns,
        "late_over_1ms": t.late_over_1ms,
        "late_fraction": t.late_over_1ms / max(t.cycles, 1),
        # a skipped deadline is a cycle that did not happen on time either
        "missed_fraction": (t.late_over_1ms + t.overruns) / max(t.cycles + t.overruns, 1),
        "cpu_fraction": t.cpu_s / t.wall_s if t.wall_s else 0.0,
        "wall_s": t.wall_s,
        "x_realtime": (t.cycles / rate_hz) / t.wall_s if t.wall_s else 0.0,
        "dropped_blocks": dropped,
        "tripped": tripped,
        "scheduling": t.scheduling,
    }


def _one(rig, drive, clock: str, out: Path) -> dict:
    res = play_drive(rig, drive, clock=clock, output=out, handle_signals=False)
    return _row(res.timing, rig.sample_rate_hz, dropped=res.dropped_blocks, tripped=res.tripped)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="drive length per scenario (s)")
    ap.add_argument("--rate", type=float, default=1000.0, help="loop rate (Hz)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS),
                    help=f"comma list of {', '.join(SCENARIOS)}")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    rig = load_rig_config(env={}, overrides={"sample_rate_hz": args.rate})
    drive = _drive(args.duration, args.rate)
    results: dict[str, dict] = {}
    loop_cpu = max(os.sched_getaffinity(0))  # the loop pins itself to the highest CPU
    with tempfile.TemporaryDirectory() as tmp:
        results["virtual (baseline)"] = _one(rig, drive, "virtual", Path(tmp) / "virtual.mcap")
        for name in [s.strip() for s in args.scenarios.split(",") if s.strip()]:
            if name not in SCENARIOS:
                ap.error(f"unknown scenario {name!r} ({', '.join(SCENARIOS)})")
            busy = _busy_loop(loop_cpu) if name.endswith("loaded") else None
            try:
                if busy is not None:
                    time.sleep(0.5)  # let it reach full speed
                if name.startswith("bare"):
                    results[name] = _bare(args.duration, args.rate)
                else:
                    results[name] = _one(rig, drive, "realtime", Path(tmp) / f"{name}.mcap")
            finally:
                if busy is not None:
                    os.kill(busy.pid, signal.SIGKILL)
                    busy.wait()
    for name, r in results.items():
        if name.startswith(("virtual", "bare")):
            continue
        r["meets_goal"] = (r["lateness_us"]["p99"] <= GOAL_P99_US
                           and r["late_fraction"] <= GOAL_LATE_FRACTION)
    if args.json:
        print(json.dumps({"rate_hz": args.rate, "duration_s": args.duration,
                          "goal": {"p99_us": GOAL_P99_US, "late_fraction": GOAL_LATE_FRACTION},
                          "results": results}))
        return 0
    print(f"drive loop at {args.rate:g} Hz, {args.duration:g} s per scenario, sim + MCAP recorder")
    head = (f"{'scenario':<19}{'p50 us':>8}{'p99 us':>8}{'p99.9 us':>9}{'max us':>9}"
            f"{'overruns':>9}{'>1ms':>6}{'>1ms %':>8}{'missed %':>9}{'cpu p99 us':>11}{'CPU %':>7}"
            f"{'x real':>8}{'drops':>6}  goal")
    print(head)
    print("-" * len(head))
    for name, r in results.items():
        lat, goal = r["lateness_us"], r.get("meets_goal")
        print(f"{name:<19}{lat['p50']:8.1f}{lat['p99']:8.1f}{lat['p999']:9.1f}{lat['max']:9.0f}"
              f"{r['overruns']:9d}{r['late_over_1ms']:6d}{100 * r['late_fraction']:8.3f}"
              f"{100 * r['missed_fraction']:9.3f}"
              f"{r['compute_us']['p99']:11.1f}{100 * r['cpu_fraction']:7.1f}"
              f"{r['x_realtime']:8.2f}{r['dropped_blocks']:6d}  "
              f"{'-' if goal is None else ('met' if goal else 'MISSED')}")
    sched = {r["scheduling"] for n, r in results.items() if not n.startswith("virtual")}
    print(f"scheduling: {'; '.join(sorted(sched))}")
    print("bare-*: the same clock and scheduling with no work (this machine's floor: "
          "hypervisor stalls); missed % counts late cycles and skipped deadlines")
    print(f"goal: p99 lateness <= {GOAL_P99_US:g} us and <= {100 * GOAL_LATE_FRACTION:g} % "
          f"of cycles over 1 ms late; 'x real' = seconds of rig time per wall second")
    return 0


if __name__ == "__main__":
    sys.exit(main())
