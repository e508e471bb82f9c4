"""Benchmark: live monitoring over Zenoh at the rig's rate, on loopback.

The simulated rig runs at 1 kHz with 8 measured channels (the default rig
without ``front_lvdt``; each block carries the 8 channels and the 2
setpoints) in real time, twice in the same invocation and on the same
machine state: once with monitoring **off** (no Zenoh session at all) and
once **on**, publishing 20-ms blocks to three ``rigctl monitor --json``
subscribers in separate processes. The subscribers listen and the rig
connects to them, so they are there before its session opens.

Reported per scenario: the loop's cycle lateness percentiles (us) and the
overruns and cycles more than 1 ms late; with monitoring on, the blocks the
rig published and dropped, and per subscriber the blocks received, missing
and out of order, and the end-to-end latency from the block's last sample
(the moment the loop hands it over) to its arrival in the subscriber, p50
and p99 (ms). The ratio row divides the "on" lateness by the "off" one.

Goal: loss 0 for subscribers that keep up and no measurable change of the
loop's p99 lateness (these machines see hypervisor stalls of a few ms:
judge by percentiles and miss counts, not the single worst cycle).

Usage::

    python tools/bench/monitor.py [--duration 60] [--subscribers 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rigctl.config import RigConfig
from rigctl.monitoring.attach import open_monitor
from rigctl.runtime.play import play_drive
from rigctl.runtime.safety import Supervisor
from rigctl.signals import TimeHistory

RIGCTL = [sys.executable, "-c", "import sys; from rigctl.cli import main; sys.exit(main())"]
RATE_HZ = 1000.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bench_rig(connect: list[str]) -> RigConfig:
    data = RigConfig().model_dump()
    data["channels"] = [c for c in data["channels"] if c["name"] != "front_lvdt"]
    data["monitoring"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    data["monitoring"]["connect"] = connect
    return RigConfig.model_validate(data)


def drive(duration_s: float) -> TimeHistory:
    t = np.arange(round(duration_s * RATE_HZ)) / RATE_HZ
    x = 0.004 * np.sin(2 * np.pi * 1.7 * t) + 0.002 * np.sin(2 * np.pi * 7.3 * t)
    y = 0.004 * np.sin(2 * np.pi * 2.3 * t + 1.0) + 0.002 * np.sin(2 * np.pi * 5.1 * t)
    return TimeHistory(
        RATE_HZ, ["middle_drive", "rear_drive"], np.c_[x, y], {"source": "monitor benchmark"}
    )


def _timing(result) -> dict:
    t = result.timing
    return {
        "cycles": t.cycles,
        "lateness_us": dict(t.lateness_us),
        "overruns": t.overruns,
        "late_over_1ms": t.late_over_1ms,
        "wall_s": t.wall_s,
        "scheduling": t.scheduling,
    }


def run_off(duration_s: float) -> dict:
    rig = bench_rig([])
    result = play_drive(rig, drive(duration_s), clock="realtime", handle_signals=False)
    return {"scenario": "off", **_timing(result)}


def _subscriber_summary(path: Path) -> dict:
    lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
    blocks = [x for x in lines if x.get("kind") == "samples"]
    lat = np.array([x["latency_s"] for x in blocks if x.get("latency_s") is not None])
    closing = [x for x in lines if x.get("kind") == "monitor" and x.get("status") == "closed"]
    end = closing[-1] if closing else {}
    return {
        "received": len(blocks),
        "missing": end.get("blocks_missing"),
        "out_of_order": end.get("blocks_out_of_order"),
        "latency_ms": {
            "p50": float(np.percentile(lat, 50) * 1e3) if lat.size else None,
            "p99": float(np.percentile(lat, 99) * 1e3) if lat.size else None,
            "max": float(lat.max() * 1e3) if lat.size else None,
        },
    }


def run_on(duration_s: float, n_subscribers: int, folder: Path) -> dict:
    ports = [free_port() for _ in range(n_subscribers)]
    env = {**os.environ}
    env.pop("RIGCTL_CONFIG", None)
    procs = []
    try:
        for i, port in enumerate(ports):
            out = open(folder / f"sub{i}.jsonl", "wb")  # noqa: SIM115 (the child owns it)
            procs.append(
                subprocess.Popen(
                    [
                        *RIGCTL,
                        "monitor",
                        "--json",
                        "--listen",
                        f"tcp/127.0.0.1:{port}",
                        "--duration",
                        str(duration_s + 120),
                    ],
                    stdout=out,
                    stderr=subprocess.DEVNULL,
                    env=env,
                )
            )
            out.close()
        deadline = time.monotonic() + 60
        for i in range(n_subscribers):
            path = folder / f"sub{i}.jsonl"
            while not (path.exists() and b'"ready"' in path.read_bytes()):
                if time.monotonic() > deadline:
                    raise SystemExit(f"subscriber {i} did not start")
                time.sleep(0.05)
        rig = bench_rig([f"tcp/127.0.0.1:{p}" for p in ports])
        sup = Supervisor(rig)
        with open_monitor(rig, activity="benchmark", supervisor=sup, required=True) as mon:
            result = play_drive(
                rig,
                drive(duration_s),
                clock="realtime",
                supervisor=sup,
                consumers=mon.consumers,
                handle_signals=False,
            )
            published = mon.consumer.published
            dropped = mon.consumer.dropped
            time.sleep(1.0)  # the last blocks are in flight
        for p in procs:
            p.send_signal(signal.SIGTERM)
        for p in procs:
            p.wait(timeout=30)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    subs = [_subscriber_summary(folder / f"sub{i}.jsonl") for i in range(n_subscribers)]
    return {
        "scenario": "on",
        **_timing(result),
        "blocks_published": published,
        "blocks_dropped_by_rig": dropped,
        "subscribers": subs,
    }


def table(off: dict, on: dict) -> str:
    rows = [
        f"{'scenario':<9} {'cycles':>7} {'late p50':>9} {'p99':>8} {'p99.9':>8} "
        f"{'overruns':>8} {'>1ms':>5}  (lateness in us)"
    ]
    for r in (off, on):
        lat = r["lateness_us"]
        rows.append(
            f"{r['scenario']:<9} {r['cycles']:>7} {lat['p50']:>9.1f} {lat['p99']:>8.1f} "
            f"{lat['p999']:>8.1f} {r['overruns']:>8} {r['late_over_1ms']:>5}"
        )
    ratio = on["lateness_us"]["p99"] / max(off["lateness_us"]["p99"], 1e-9)
    rows.append(f"{'on/off':<9} {'':>7} {'':>9} {ratio:>8.2f}")
    rows.append(f"loop scheduling: {on['scheduling'] or off['scheduling']}")
    rows.append("")
    rows.append(
        f"published {on['blocks_published']} blocks, dropped by the rig "
        f"{on['blocks_dropped_by_rig']}"
    )
    rows.append(
        f"{'subscriber':<11} {'received':>8} {'missing':>8} {'disorder':>8} "
        f"{'lat p50':>8} {'p99':>8} {'max':>8}  (latency in ms)"
    )
    for i, s in enumerate(on["subscribers"]):
        lat = s["latency_ms"]
        fmt = lambda v: f"{v:>8.2f}" if v is not None else f"{'-':>8}"  # noqa: E731
        rows.append(
            f"{i:<11} {s['received']:>8} {s['missing']!s:>8} {s['out_of_order']!s:>8} "
            f"{fmt(lat['p50'])} {fmt(lat['p99'])} {fmt(lat['max'])}"
        )
    return "\n".join(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per scenario")
    ap.add_argument("--subscribers", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="rigctl-bench-monitor-") as tmp:
        off = run_off(args.duration)
        on = run_on(args.duration, args.subscribers, Path(tmp))
    ratio = on["lateness_us"]["p99"] / max(off["lateness_us"]["p99"], 1e-9)
    if args.json:
        print(
            json.dumps(
                {
                    "rate_hz": RATE_HZ,
                    "channels": 8,
                    "duration_s": args.duration,
                    "off": off,
                    "on": on,
                    "lateness_p99_ratio_on_off": ratio,
                }
            )
        )
    else:
        print(
            f"monitor benchmark: {RATE_HZ:g} Hz, 8 channels + 2 setpoints, "
            f"{args.subscribers} subscribers, {args.duration:g} s per scenario\n"
        )
        print(table(off, on))
    return 0


if __name__ == "__main__":
    sys.exit(main())
