"""Speed of ``play_drive`` in virtual time at 1 kHz on the default simulated rig.

Drive iteration plays 60 s drives several times plus a 120 s identification
in CI, so how many times real time a virtual-time play runs matters. This
script plays a band-limited random drive (2 mm RMS to 15 Hz on both posts,
well inside the limits) on the default nonlinear rig with ``clock="virtual"``
and prints samples per second and the multiple of real time (cycles, ramps
included, over the median wall time of the repeats):

* ``play_drive``: the whole procedure (its own driver, pre-flight, ramps);
* ``play_drive + MCAP``: the same with the MCAP recorder;
* ``DriveLoop, reused driver``: the loop alone on a configured driver (what
  a caller that keeps its driver, e.g. iteration, pays per play);
* ``DriveLoop, per cycle``: the same with one exchange per cycle
  (``speculative_rows=0``), the path the real-time clock takes.

Then a per-stage breakdown, each stage run alone over the same cycles:
the sim (one exchange per cycle, and speculative blocks), the supervisor
(``check`` per cycle, and ``check_block``), and what the loop costs beyond
the stages of the path it takes; the recorder's share is the extra wall time
of the MCAP play. Stages a tree does not have (an older version) are skipped,
so the script measures a before and an after.

    python tools/bench/play_speed.py [--seconds 20] [--repeats 5] [--json]

Timings on a shared machine vary: read the median, and the best repeat, the
one other processes on the machine disturbed least.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.sim import SimDriver
from rigctl.config import load_rig_config
from rigctl.runtime.loop import DriveLoop, VirtualClock
from rigctl.runtime.play import play_drive
from rigctl.runtime.safety import Supervisor
from rigctl.signals import TimeHistory

BLOCK = 500  # rows per speculative block in the stage breakdown


def _drive(n: int, fs: float, seed: int = 1) -> np.ndarray:
    """Band-limited (0.5-15 Hz) random setpoints of 2 mm RMS, eased in and out."""
    rng = np.random.default_rng(seed)
    spec = np.fft.rfft(rng.standard_normal((n, 2)), axis=0)
    f = np.fft.rfftfreq(n, 1.0 / fs)
    spec[(f < 0.5) | (f > 15.0)] = 0.0
    x = np.fft.irfft(spec, n, axis=0)
    x = 0.002 * x / x.std(axis=0)
    taper = np.minimum(1.0, np.minimum(np.arange(n), np.arange(n)[::-1]) / (0.5 * fs))
    return x * (taper * taper * (3.0 - 2.0 * taper))[:, None]


def _timed(fn) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _row(name: str, runs: list[tuple[float, object]], fs: float) -> dict:
    times = [r[0] for r in runs]
    cycles = runs[0][1].timing.cycles
    med = statistics.median(times)
    return {
        "case": name,
        "cycles": cycles,
        "tripped": any(r[1].trip is not None for r in runs),
        "dropped_blocks": max(r[1].dropped_blocks for r in runs),
        "median_s": med,
        "min_s": min(times),
        "samples_per_s": cycles / med,
        "x_real_time": cycles / fs / med,
        "best_x_real_time": cycles / fs / min(times),
    }


def _active_sim(rig) -> SimDriver:
    driver = SimDriver(rig)
    driver.configure()
    driver.activate()
    return driver


def _sim_per_cycle(rig, program: np.ndarray) -> float:
    driver = _active_sim(rig)
    exchange = driver.exchange
    t0 = time.perf_counter()
    for sp in program:
        exchange(sp)
    elapsed = time.perf_counter() - t0
    driver.close()
    return elapsed


def _sim_blocks(rig, program: np.ndarray) -> float | None:
    driver = _active_sim(rig)
    speculate = getattr(driver, "exchange_block_speculative", None)
    if speculate is None:
        driver.close()
        return None
    values = np.zeros((BLOCK, len(driver.channels)))
    stamps, status = np.zeros(BLOCK), np.zeros(BLOCK, dtype=np.int64)
    t0 = time.perf_counter()
    for k in range(0, len(program), BLOCK):
        sp = program[k : k + BLOCK]
        m = len(sp)
        speculate(sp, values[:m], stamps[:m], status[:m])
    elapsed = time.perf_counter() - t0
    driver.close()
    return elapsed


def _frames(rig, program: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames (values, timestamps, status) of ``program`` on a fresh sim."""
    driver = _active_sim(rig)
    values = np.empty((len(program), len(driver.channels)))
    stamps = np.empty(len(program))
    status = np.empty(len(program), dtype=np.int64)
    for i, sp in enumerate(program):
        frame = driver.exchange(sp)
        values[i], stamps[i], status[i] = frame.values, frame.timestamp, int(frame.status)
    driver.close()
    return values, stamps, status


def _armed(rig, program, values, stamps) -> Supervisor:
    sup = Supervisor(rig)
    sup.static_load_n[:] = values[0, sup._force_idx]
    sup.arm(values[0], program[0], 0.0, stamps[0] - 1e-3)
    return sup


def _check_per_cycle(rig, program, values, stamps, status) -> tuple[float, bool]:
    sup = _armed(rig, program, values, stamps)
    check, period = sup.check, 1.0 / rig.sample_rate_hz
    t0 = time.perf_counter()
    for i in range(len(program)):
        t = i * period
        if check(values[i], stamps[i], int(status[i]), program[i], t, cycle=i, now_s=t) is not None:
            return time.perf_counter() - t0, True
    return time.perf_counter() - t0, False


def _check_blocks(rig, program, values, stamps, status) -> tuple[float, bool] | None:
    sup = _armed(rig, program, values, stamps)
    check_block = getattr(sup, "check_block", None)
    if check_block is None:
        return None
    period = 1.0 / rig.sample_rate_hz
    t0 = time.perf_counter()
    for k in range(0, len(program), BLOCK):
        s = slice(k, k + BLOCK)
        n = len(program[s])
        if not check_block(values[s], stamps[s], status[s], program[s], (k + n - 1) * period):
            return time.perf_counter() - t0, True
    return time.perf_counter() - t0, False


def _median(fn, repeats: int) -> float | None:
    runs = [fn() for _ in range(repeats)]
    if runs[0] is None:
        return None
    return statistics.median(r[0] if isinstance(r, tuple) else r for r in runs)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="drive length per play (s)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    rig = load_rig_config(env={})
    fs = float(rig.sample_rate_hz)
    n = round(args.seconds * fs)
    drive = TimeHistory(fs, rig.drive_channels, _drive(n, fs), {"source": "play_speed"})
    # The warm-up drive is eased in and out as the measured one is: a cut of
    # the long drive would end moving, and the pre-flight refuses that join.
    short = TimeHistory(fs, rig.drive_channels, _drive(min(n, 2000), fs))
    reps = args.repeats

    def play(output=None):
        return play_drive(rig, drive, clock="virtual", output=output, handle_signals=False)

    driver = SimDriver(rig)
    driver.configure()
    per_cycle_supported = "speculative_rows" in DriveLoop.__init__.__code__.co_varnames

    def loop(**kw):
        return DriveLoop(rig, driver, clock=VirtualClock(), **kw).run(drive.samples)

    rows: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        play_drive(rig, short, clock="virtual", handle_signals=False)  # warm-up
        rows.append(_row("play_drive", [_timed(play) for _ in range(reps)], fs))
        out = Path(tmp) / "r.mcap"
        rows.append(_row("play_drive + MCAP", [_timed(lambda: play(out)) for _ in range(reps)], fs))
        rows.append(_row("DriveLoop, reused driver", [_timed(loop) for _ in range(reps)], fs))
        if per_cycle_supported:
            rows.append(
                _row(
                    "DriveLoop, per cycle",
                    [_timed(lambda: loop(speculative_rows=0)) for _ in range(reps)],
                    fs,
                )
            )
    driver.close()

    cycles = rows[0]["cycles"]
    # The stages alone over as many cycles as the play ran (ramps included).
    program = np.vstack([np.repeat(drive.samples[:1], cycles - n, axis=0), drive.samples])
    frames = _frames(rig, program)
    stage_s = {
        "sim, per cycle": _median(lambda: _sim_per_cycle(rig, program), reps),
        "sim, blocks": _median(lambda: _sim_blocks(rig, program), reps),
        "check, per cycle": _median(lambda: _check_per_cycle(rig, program, *frames), reps),
        "check_block": _median(lambda: _check_blocks(rig, program, *frames), reps),
    }
    blocks = stage_s["sim, blocks"] is not None and stage_s["check_block"] is not None
    used = ("sim, blocks", "check_block") if blocks else ("sim, per cycle", "check, per cycle")
    loop_s = rows[2]["median_s"]
    stage_s["loop (rest of DriveLoop.run)"] = max(0.0, loop_s - sum(stage_s[k] for k in used))
    stage_s["play_drive beyond the loop"] = max(0.0, rows[0]["median_s"] - loop_s)
    stage_s["recorder (MCAP - plain)"] = max(0.0, rows[1]["median_s"] - rows[0]["median_s"])
    breakdown = [
        {
            "stage": k,
            "s": v,
            "us_per_cycle": 1e6 * v / cycles,
            "in_play": k in used or not k.startswith(("sim", "check")),
        }
        for k, v in stage_s.items()
        if v is not None
    ]
    info = {
        "benchmark": "play_speed",
        "sample_rate_hz": fs,
        "seconds": args.seconds,
        "repeats": reps,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "rows": rows,
        "stages": breakdown,
    }
    if args.json:
        print(json.dumps(info))
        return 0
    print(
        f"virtual clock, default nonlinear sim at {fs:.0f} Hz, {args.seconds:g} s drive "
        f"({cycles} cycles with the ramps), median of {reps}"
    )
    print(
        f"{'case':<27}{'samples/s':>11}{'x real time':>13}{'best x rt':>11}{'median s':>10}"
        f"{'dropped':>9}"
    )
    for r in rows:
        print(
            f"{r['case']:<27}{r['samples_per_s']:>11.0f}{r['x_real_time']:>13.1f}"
            f"{r['best_x_real_time']:>11.1f}{r['median_s']:>10.3f}{r['dropped_blocks']:>9}"
        )
    print(f"\n{'stage (run alone)':<32}{'us/cycle':>10}   * = on the path play_drive takes")
    for b in breakdown:
        print(f"{b['stage']:<32}{b['us_per_cycle']:>10.2f}   {'*' if b['in_play'] else ''}")
    print(
        "x real time: cycles / rate / median wall clock; best: the fastest repeat "
        "(least disturbed by other processes on a shared machine)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
