"""Benchmark: timing of the real-time drive loop at the rig's rate (1 kHz by
default), side by side in the same minutes: the machine's bare loop, the loop
in the calling process ("inline") and the loop in a real-time process of its
own ("separate", :class:`rigctl.runtime.rtprocess.RealtimeRunner`).

Modes, run one after the other for every condition (``--rounds 2`` runs
them twice, the second time in reverse order):

* ``bare``: a fresh process running a loop of a few lines on the same clock,
  pinning and SCHED_FIFO, with nothing else to do: this machine's floor (its
  hypervisor stalls), so that the loop's own contribution can be told apart.
  It runs as many cycles as a drive run has (ramps included).
* ``inline``: ``play_drive(..., clock="realtime", process="inline")`` against
  the simulated rig, with the MCAP recorder (and the Zenoh publisher under
  ``monitor``) sharing the loop's interpreter.
* ``separate``: the same call with ``process="separate"``.

Conditions:

* ``idle``: nothing else of ours running;
* ``loaded``: both cores loaded by busy-loop processes, one pinned to each
  CPU (started and killed by pid);
* ``monitor``: Zenoh monitoring to three ``rigctl monitor --json``
  subscribers on tcp/127.0.0.1 (scouting off): one reads normally, one is
  slow (its stdout is a pipe nobody reads, so it blocks once the pipe is
  full), one is SIGKILLed a third of the way into the run.

Reported per row: cycle lateness percentiles (us; how long after its
absolute deadline each cycle started), overruns (whole periods skipped),
cycles more than 1 ms late, dropped blocks; for inline and separate the
difference of the worst lateness to the bare loop's of the same condition
(ms) and of the count over 1 ms. Goal for ``separate``: worst lateness
within 1 ms of the bare loop's and no more cycles over 1 ms late than the
bare loop, in every condition.

A virtual-time section times the same drive inline and separate with the
virtual clock (nothing paces it), the separate one with and without the
start of its process.

Usage::

    python tools/bench/loop_jitter.py [--duration 30] [--rate 1000] [--json]
        [--conditions idle,loaded,monitor] [--modes bare,inline,separate]
        [--rounds 1] [--virtual-duration 60]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from rigctl.config import load_rig_config
from rigctl.dsp.filtering import fade_ends
from rigctl.runtime.clock import RealTimeClock, enter_realtime, leave_realtime
from rigctl.runtime.loop import TimingStats
from rigctl.runtime.play import play_drive, preflight
from rigctl.runtime.rtprocess import RealtimeRunner
from rigctl.signals import TimeHistory

MODES = ("bare", "inline", "separate")
CONDITIONS = ("idle", "loaded", "monitor")
#: Goal of the separate loop against the bare one (same condition).
GOAL_MAX_OVER_BARE_US = 1000.0
RIGCTL = [sys.executable, "-c", "import sys; from rigctl.cli import main; sys.exit(main())"]


def _drive(duration_s: float, rate_hz: float) -> TimeHistory:
    t = np.arange(round(duration_s * rate_hz)) / rate_hz
    x = 0.004 * np.sin(2 * np.pi * 1.7 * t) + 0.002 * np.sin(2 * np.pi * 7.3 * t)
    y = 0.004 * np.sin(2 * np.pi * 2.3 * t + 1.0) + 0.002 * np.sin(2 * np.pi * 5.1 * t)
    # faded to rest at both ends: a drive that starts moving is refused (joins)
    xy = fade_ends(np.c_[x, y], round(0.2 * rate_hz))
    return TimeHistory(
        rate_hz, ["middle_drive", "rear_drive"], xy, {"source": "loop_jitter benchmark"}
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ------------------------------------------------------------------------ rows


def _row(t: TimingStats, rate_hz: float, *, dropped: int, tripped: bool) -> dict:
    return {
        "cycles": t.cycles,
        "lateness_us": t.lateness_us,
        "overruns": t.overruns,
        "late_over_1ms": t.late_over_1ms,
        "cpu_fraction": t.cpu_s / t.wall_s if t.wall_s else 0.0,
        "wall_s": t.wall_s,
        "x_realtime": (t.cycles / rate_hz) / t.wall_s if t.wall_s else 0.0,
        "dropped_blocks": dropped,
        "tripped": tripped,
        "scheduling": t.scheduling,
    }


def bare_child(cycles: int, rate_hz: float) -> int:
    """The bare loop (run with ``--bare-child``): prints one JSON row."""
    gc.collect()
    gc.freeze()
    gc.disable()
    clock = RealTimeClock()
    lateness = np.zeros(cycles)
    saved = enter_realtime(10)
    cpu0 = time.process_time()
    try:
        clock.start(1.0 / rate_hz)
        t0 = time.perf_counter()
        for i in range(cycles):
            lateness[i] = clock.wait()
        wall = time.perf_counter() - t0
    finally:
        leave_realtime(saved)
    t = TimingStats.from_arrays(
        lateness,
        np.zeros(cycles),
        overruns=clock.overruns,
        realtime=True,
        wall_s=wall,
        cpu_s=time.process_time() - cpu0,
        scheduling=saved[2],
    )
    print(json.dumps(_row(t, rate_hz, dropped=0, tripped=False)))
    return 0


def run_bare(cycles: int, rate_hz: float) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "--bare-child", str(cycles), "--rate", str(rate_hz)],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.splitlines()[-1])


def run_drive(rig, drive, mode: str, out: Path, consumers=(), supervisor=None) -> dict:
    res = play_drive(
        rig,
        drive,
        clock="realtime",
        output=out,
        consumers=consumers,
        supervisor=supervisor,
        handle_signals=False,
        process=mode,
    )
    assert res.process == mode
    return _row(res.timing, rig.sample_rate_hz, dropped=res.dropped_blocks, tripped=res.tripped)


# ------------------------------------------------------------------ conditions


def _busy_loops() -> list[subprocess.Popen]:
    procs = []
    for cpu in sorted(os.sched_getaffinity(0)):
        code = f"import os; os.sched_setaffinity(0, {{{cpu}}})\nx = 0\nwhile True:\n    x += 1\n"
        procs.append(subprocess.Popen([sys.executable, "-c", code]))
    return procs


def _kill(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.kill(p.pid, signal.SIGKILL)
        p.wait()


class Subscribers:
    """Three ``rigctl monitor --json`` processes listening on loopback: a
    normal one, a slow one (stdout a pipe nobody reads) and one that is
    SIGKILLed ``kill_after_s`` after :meth:`start_run`."""

    def __init__(self, folder: Path, duration_s: float, kill_after_s: float) -> None:
        self.ports = [_free_port() for _ in range(3)]
        self.kill_after_s = kill_after_s
        env = {**os.environ}
        env.pop("RIGCTL_CONFIG", None)
        self.procs: list[subprocess.Popen] = []
        self._timer: threading.Timer | None = None
        self.killed = False
        for i, port in enumerate(self.ports):
            cmd = [
                *RIGCTL,
                "monitor",
                "--json",
                "--listen",
                f"tcp/127.0.0.1:{port}",
                "--duration",
                str(duration_s + 120),
            ]
            if i == 1:  # slow: nobody reads its stdout after "ready"
                self.procs.append(
                    subprocess.Popen(
                        cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env
                    )
                )
            else:
                with open(folder / f"sub{i}-{port}.jsonl", "wb") as f:
                    self.procs.append(
                        subprocess.Popen(cmd, stdout=f, stderr=subprocess.DEVNULL, env=env)
                    )
        self.files = [folder / f"sub{i}-{p}.jsonl" for i, p in enumerate(self.ports)]
        deadline = time.monotonic() + 60
        for i in (0, 2):
            while not (self.files[i].exists() and b'"ready"' in self.files[i].read_bytes()):
                if time.monotonic() > deadline:
                    raise SystemExit(f"subscriber {i} did not start")
                time.sleep(0.05)
        while b'"ready"' not in self.procs[1].stdout.readline():
            if time.monotonic() > deadline:
                raise SystemExit("subscriber 1 did not start")

    @property
    def endpoints(self) -> list[str]:
        return [f"tcp/127.0.0.1:{p}" for p in self.ports]

    def start_run(self) -> None:
        def kill() -> None:
            os.kill(self.procs[2].pid, signal.SIGKILL)
            self.killed = True

        self._timer = threading.Timer(self.kill_after_s, kill)
        self._timer.start()

    def received(self, i: int) -> int:
        lines = self.files[i].read_text().splitlines() if self.files[i].exists() else []
        return sum('"samples"' in x for x in lines)

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        _kill(self.procs)


def _monitor_rig(rig, endpoints: list[str]):
    data = rig.model_dump()
    data["monitoring"]["listen"] = [f"tcp/127.0.0.1:{_free_port()}"]
    data["monitoring"]["connect"] = endpoints
    data["monitoring"]["multicast_scouting"] = False
    return type(rig).model_validate(data)


def run_condition(
    cond: str, modes: list[str], rig, drive, cycles: int, tmp: Path, duration_s: float
) -> dict[str, dict]:
    rows: dict[str, dict] = {}
    busy = _busy_loops() if cond == "loaded" else []
    try:
        if busy:
            time.sleep(0.5)  # let them reach full speed
        for mode in modes:
            if mode == "bare":
                if cond == "monitor":  # the subscribers exist, nothing is published
                    subs = Subscribers(tmp, duration_s, duration_s / 3)
                    try:
                        rows[mode] = run_bare(cycles, rig.sample_rate_hz)
                    finally:
                        subs.close()
                else:
                    rows[mode] = run_bare(cycles, rig.sample_rate_hz)
                continue
            out = tmp / f"{cond}-{mode}.mcap"
            if cond != "monitor":
                rows[mode] = run_drive(rig, drive, mode, out)
                continue
            from rigctl.monitoring.attach import open_monitor
            from rigctl.runtime.safety import Supervisor

            subs = Subscribers(tmp, duration_s, duration_s / 3)
            try:
                mrig = _monitor_rig(rig, subs.endpoints)
                sup = Supervisor(mrig)
                with open_monitor(mrig, activity="benchmark", supervisor=sup, required=True) as mon:
                    subs.start_run()
                    row = run_drive(mrig, drive, mode, out, mon.consumers, sup)
                    row["published"] = mon.consumer.published
                    row["monitor_dropped"] = mon.consumer.dropped
                    time.sleep(0.5)
                row["received_normal"] = subs.received(0)
                row["killed_subscriber"] = subs.killed
                rows[mode] = row
            finally:
                subs.close()
    finally:
        _kill(busy)
    return rows


# ------------------------------------------------------------------- virtual time


def virtual_speed(rig, duration_s: float) -> dict:
    drive = _drive(duration_s, rig.sample_rate_hz)
    out: dict = {}
    t0 = time.perf_counter()
    res = play_drive(rig, drive, clock="virtual", handle_signals=False, process="inline")
    out["inline_s"] = time.perf_counter() - t0
    setpoints, _ = preflight(rig, drive)
    t0 = time.perf_counter()
    with RealtimeRunner(rig, clock="virtual") as runner:
        out["separate_start_s"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        res2 = runner.run(setpoints, [])
        out["separate_run_s"] = time.perf_counter() - t1
    out["separate_total_s"] = time.perf_counter() - t0
    out["same_response"] = bool(np.array_equal(res.response.samples, res2.response, equal_nan=True))
    out["rig_s"] = res.timing.cycles / rig.sample_rate_hz
    return out


# --------------------------------------------------------------------------- main


def _goal(row: dict, bare: dict | None) -> dict:
    if bare is None:
        return {}
    over = row["lateness_us"]["max"] - bare["lateness_us"]["max"]
    more = row["late_over_1ms"] - bare["late_over_1ms"]
    return {
        "max_over_bare_us": over,
        "late_over_bare": more,
        "meets_goal": over <= GOAL_MAX_OVER_BARE_US and more <= 0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="drive length per run (s)")
    ap.add_argument("--rate", type=float, default=1000.0, help="loop rate (Hz)")
    ap.add_argument(
        "--conditions", default=",".join(CONDITIONS), help=f"comma list of {', '.join(CONDITIONS)}"
    )
    ap.add_argument("--modes", default=",".join(MODES), help=f"comma list of {', '.join(MODES)}")
    ap.add_argument("--rounds", type=int, default=1, help="runs of every mode per condition")
    ap.add_argument(
        "--virtual-duration",
        type=float,
        default=60.0,
        help="drive length of the virtual-time comparison (s); 0 skips it",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--bare-child", type=int, metavar="CYCLES", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.bare_child:
        return bare_child(args.bare_child, args.rate)
    conds = [c.strip() for c in args.conditions.split(",") if c.strip()]
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    for c in conds:
        if c not in CONDITIONS:
            ap.error(f"unknown condition {c!r} ({', '.join(CONDITIONS)})")
    for m in modes:
        if m not in MODES:
            ap.error(f"unknown mode {m!r} ({', '.join(MODES)})")
    rig = load_rig_config(env={}, overrides={"sample_rate_hz": args.rate})
    drive = _drive(args.duration, args.rate)
    _, program = preflight(rig, drive)
    cycles = len(program.setpoints)
    table: list[tuple[str, str, dict]] = []
    with tempfile.TemporaryDirectory(prefix="rigctl-bench-jitter-") as tmp:
        for cond in conds:
            for r in range(args.rounds):
                order = modes if r % 2 == 0 else modes[::-1]
                rows = run_condition(cond, order, rig, drive, cycles, Path(tmp), args.duration)
                for m in modes:
                    if m in rows:
                        rows[m].update(_goal(rows[m], rows.get("bare")) if m != "bare" else {})
                        table.append((cond, m, rows[m]))
        virtual = virtual_speed(rig, args.virtual_duration) if args.virtual_duration > 0 else None
    if args.json:
        print(
            json.dumps(
                {
                    "rate_hz": args.rate,
                    "duration_s": args.duration,
                    "cycles": cycles,
                    "goal": {"max_over_bare_us": GOAL_MAX_OVER_BARE_US, "late_over_bare": 0},
                    "rows": [{"condition": c, "mode": m, **r} for c, m, r in table],
                    "virtual": virtual,
                }
            )
        )
        return 0
    print(
        f"drive loop at {args.rate:g} Hz, {cycles} cycles per run ({args.duration:g} s drive "
        f"+ ramps), sim + MCAP recorder"
    )
    head = (
        f"{'condition':<9} {'mode':<9}{'p50 us':>8}{'p99 us':>8}{'p99.9 us':>9}"
        f"{'max us':>9}{'overruns':>9}{'>1ms':>6}{'drops':>6}{'max-bare ms':>12}"
        f"{'>1ms-bare':>10}  goal"
    )
    print(head)
    print("-" * len(head))
    for cond, mode, r in table:
        lat = r["lateness_us"]
        over = r.get("max_over_bare_us")
        goal = r.get("meets_goal")
        print(
            f"{cond:<9} {mode:<9}{lat['p50']:8.1f}{lat['p99']:8.1f}{lat['p999']:9.1f}"
            f"{lat['max']:9.0f}{r['overruns']:9d}{r['late_over_1ms']:6d}"
            f"{r['dropped_blocks']:6d}"
            f"{'' if over is None else f'{over / 1e3:.2f}':>12}"
            f"{'' if over is None else r['late_over_bare']:>10}  "
            f"{'-' if goal is None else ('met' if goal else 'MISSED')}"
            + (
                f"  [published {r['published']}, normal subscriber got "
                f"{r['received_normal']}, killed: {r['killed_subscriber']}]"
                if "published" in r
                else ""
            )
        )
    sched = sorted({r["scheduling"] for _, _, r in table})
    print(f"scheduling: {'; '.join(sched)}")
    print(
        f"goal (separate): worst lateness within {GOAL_MAX_OVER_BARE_US / 1e3:g} ms of the "
        f"bare loop's, cycles over 1 ms late no more than the bare loop's"
    )
    if virtual:
        print(
            f"virtual time, {virtual['rig_s']:.1f} s of rig time: inline "
            f"{virtual['inline_s']:.2f} s ({virtual['rig_s'] / virtual['inline_s']:.0f}x real), "
            f"separate run {virtual['separate_run_s']:.2f} s "
            f"({virtual['rig_s'] / virtual['separate_run_s']:.0f}x real; ratio to inline "
            f"{virtual['separate_run_s'] / virtual['inline_s']:.2f}), process start "
            f"{virtual['separate_start_s']:.2f} s; same response: {virtual['same_response']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
