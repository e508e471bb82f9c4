"""Benchmark: CAN cycle round trip through the driver and the rig emulator on
python-can's ``virtual`` bus, and the highest cycle rate sustained without
lost frames.

1. Round trip: ``CanDriver.exchange`` (send the setpoint, the emulator steps
   the simulated rig and answers, decode) back to back; median and p99 in
   microseconds, and the median as a fraction of a 1 kHz cycle.
2. Sustained rate: for each rate of ``--rates`` (ascending; the rig config
   allows at most 2048 Hz) a real-time loop on absolute deadlines runs for
   ``--duration`` s; a rate is sustained when no frame is lost in either
   direction (counter gaps) and no more than ``--late-budget`` of the
   setpoints (default 0.1 %: the hypervisor stalls of a few ms these
   machines have) miss a response within their cycle. The search stops at
   the first rate that fails.

Conditions, as the drive loop sets them: SCHED_FIFO (priority 10) when
permitted (``--no-realtime`` to skip), the garbage collector frozen and off,
a 0.2 ms GIL switch interval. The emulator runs in the same process, so its
thread shares the GIL with the driver's: a real rig is a separate device.

Usage::

    python tools/bench/can_roundtrip.py [--duration 10] [--rates 250,500,1000,2000] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
import uuid

import numpy as np

from drivers.can import CanDriver
from drivers.can.emulator import CanRigEmulator
from rigctl.config import load_rig_config


def _try_realtime(priority: int) -> str:
    """SCHED_FIFO for this thread and the threads it starts afterwards (the
    emulator's, the heartbeats'), as the drive loop asks for; quietly skipped
    when not permitted."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError):
        return "SCHED_OTHER (SCHED_FIFO not permitted)"
    return f"SCHED_FIFO {priority}"


def _pair(rate_hz: float, rx_timeout_s: float | None = None):
    rig = load_rig_config(env={}, overrides={"driver.name": "can", "sample_rate_hz": rate_hz})
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    emu = CanRigEmulator(rig, {"channel": channel}).start()
    settings = {"channel": channel}
    if rx_timeout_s is not None:
        settings["rx_timeout_s"] = rx_timeout_s
    drv = CanDriver(rig, settings)
    drv.configure()
    drv.activate()
    return emu, drv


def _setpoints(n: int, rate_hz: float) -> np.ndarray:
    t = np.arange(n) / rate_hz
    amp = 0.004 * np.minimum(t / 0.5, 1.0)
    return np.column_stack([amp * np.sin(2 * np.pi * 2.0 * t), amp * np.cos(2 * np.pi * 3.0 * t)])


def round_trip(cycles: int) -> dict[str, float]:
    """Back-to-back exchanges: per-cycle round-trip times (us)."""
    emu, drv = _pair(1000.0)
    try:
        sp = _setpoints(cycles, 1000.0)
        dt = np.empty(cycles)
        for i in range(cycles):
            t0 = time.perf_counter()
            drv.exchange(sp[i])
            dt[i] = time.perf_counter() - t0
        us = dt * 1e6
        return {
            "cycles": cycles,
            "median_us": float(np.median(us)),
            "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()),
            "late_cycles": drv.link_stats["late_cycles"],
            "median_fraction_of_1khz_cycle": float(np.median(us)) / 1000.0,
        }
    finally:
        drv.close()
        emu.close()


def sustained(rate_hz: float, duration_s: float, late_budget: float) -> dict[str, float]:
    """A real-time loop at ``rate_hz`` for ``duration_s``: lost frames, late
    responses, overruns and round-trip percentiles."""
    period = 1.0 / rate_hz
    emu, drv = _pair(rate_hz, rx_timeout_s=period)
    try:
        n = round(duration_s * rate_hz)
        sp = _setpoints(n, rate_hz)
        dt = np.empty(n)
        overruns = 0
        next_t = time.perf_counter() + period
        for i in range(n):
            t0 = time.perf_counter()
            drv.exchange(sp[i])
            t1 = time.perf_counter()
            dt[i] = t1 - t0
            if t1 > next_t:
                overruns += 1
                # Skip ahead, never burst: the next cycle starts a period from now.
                next_t = t1 + period
                continue
            # Sleep, never spin: a spinning thread would hold the GIL that the
            # in-process emulator and the heartbeat threads need.
            time.sleep(next_t - t1)
            next_t += period
        stats = drv.link_stats
        lost = stats["lost_frames"] + emu.stats["setpoint_gaps"]
        us = dt * 1e6
        return {
            "rate_hz": rate_hz,
            "cycles": n,
            "lost_frames": lost,
            "late_responses": stats["late_cycles"],
            "overruns": overruns,
            "median_us": float(np.median(us)),
            "p99_us": float(np.percentile(us, 99)),
            "late_fraction": stats["late_cycles"] / n,
            "sustained": lost == 0 and stats["late_cycles"] <= late_budget * n,
        }
    finally:
        drv.close()
        emu.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=5000, help="round-trip cycles")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per rate")
    ap.add_argument("--rates", default="250,500,1000,2000", help="comma-separated rates (Hz)")
    ap.add_argument(
        "--late-budget",
        type=float,
        default=0.001,
        help="fraction of cycles allowed a late response",
    )
    ap.add_argument(
        "--no-realtime",
        action="store_true",
        help="do not ask for SCHED_FIFO (default: ask, as the drive loop does)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    scheduling = "SCHED_OTHER (not asked)" if args.no_realtime else _try_realtime(10)
    rates = sorted(float(r) for r in args.rates.split(","))

    # As the drive loop does: no collector pauses inside the measured cycles,
    # and a short GIL switch interval so that the emulator's thread and the
    # heartbeat threads are not kept waiting 5 ms by each other.
    sys.setswitchinterval(2e-4)
    gc.collect()
    gc.freeze()
    gc.disable()
    rt = round_trip(args.cycles)
    runs = []
    best = None
    for rate in rates:
        res = sustained(rate, args.duration, args.late_budget)
        runs.append(res)
        if not res["sustained"]:
            break
        best = rate
    result = {
        "interface": "virtual",
        "scheduling": scheduling,
        "round_trip": rt,
        "rates": runs,
        "max_sustained_rate_hz": best,
        "duration_s": args.duration,
        "late_budget": args.late_budget,
    }
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"CAN round trip (driver + emulator, virtual bus, {rt['cycles']} cycles, {scheduling})")
    print(
        f"  median {rt['median_us']:8.1f} us   p99 {rt['p99_us']:8.1f} us   "
        f"max {rt['max_us']:8.1f} us   median = {rt['median_fraction_of_1khz_cycle']:.2f} "
        f"of a 1 kHz cycle"
    )
    print()
    print(
        f"{'rate Hz':>8} {'cycles':>8} {'lost':>6} {'late':>6} {'overruns':>9} "
        f"{'median us':>10} {'p99 us':>9}  sustained"
    )
    for r in runs:
        print(
            f"{r['rate_hz']:8.0f} {r['cycles']:8d} {r['lost_frames']:6d} "
            f"{r['late_responses']:6d} {r['overruns']:9d} {r['median_us']:10.1f} "
            f"{r['p99_us']:9.1f}  {'yes' if r['sustained'] else 'no'}"
        )
    print(
        f"\nhighest rate sustained for {args.duration:g} s without lost frames "
        f"(late responses <= {100 * args.late_budget:g} %): "
        f"{'none' if best is None else f'{best:.0f} Hz'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
