"""False trips from position-transducer noise: the raw first difference the
supervisor used to check against its velocity estimator.

Plays a near-limit drive many times on the default simulated rig, in virtual
time, with white noise of ``--noise-mm`` RMS on both actuator position
channels (a new sim seed per play), and counts the plays that trip:

* ``supervisor``: what the supervisor of this tree decided (its trip record);
* ``first difference``: the old rule, ``|z_k - z_(k-1)| * fs > 1.2 x the
  velocity limit`` on any cycle, evaluated on the same measured positions;
* ``estimator fc=...``: the estimator of :mod:`rigctl.runtime.motion` at other
  corners, re-run offline on the same positions from the rest position,
  against 1.2 x the velocity and 1.5 x the acceleration limit, with the
  cycles a run-away at 1.5 x the velocity limit (from a standstill or slower
  motion) needs to reach the velocity trip (skipped in a tree without the
  estimator, so that the script measures a before and an after).

The drive: a 9.5 Hz sine, opposite on the two posts, 1.2 s with 0.2 s fades,
scaled so that the posts' true peak velocity (a noise-free run) is
``--fraction`` of the 1 m/s limit; its acceleration then peaks near 0.85 x
the 60 m/s^2 limit. Also printed: the median and largest over the plays of
each play's peak estimate, against the trip levels.

    python tools/bench/trip_noise.py [--plays 200] [--noise-mm 0.1] [--fraction 0.85]
                                     [--corners 40,60,80] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time

import numpy as np

from drivers.sim import SimDriver
from rigctl.config import load_rig_config
from rigctl.runtime.loop import BlockConsumer, DriveLoop, VirtualClock

VELOCITY_MARGIN, ACCELERATION_MARGIN = 1.2, 1.5
W = 60.0  # rad/s: the drive's acceleration / velocity ratio (60 m/s^2 over 1 m/s)


class _Positions(BlockConsumer):
    """Keeps the actuator positions of every cycle of a run (ramps included)."""

    name = "positions"

    def __init__(self, idx: list[int]) -> None:
        super().__init__(capacity=10_000, poll_s=0.001)
        self.idx, self.rows = idx, []

    def handle_block(self, block) -> None:
        self.rows.append(block.values[:, self.idx].copy())


def _drive(scale: float) -> np.ndarray:
    t = np.arange(1200) / 1000.0
    fade = np.clip(np.minimum(t, t[-1] - t) / 0.2, 0.0, 1.0)
    x = scale * 0.85 / W * np.sin(W * t) * np.sin(np.pi / 2 * fade) ** 2
    return np.c_[x, -x]


def _rig(noise_m: float, seed: int):
    rig = load_rig_config(env={})
    rig.driver.settings = {
        "seed": seed,
        "sensors": {a.position_channel: {"noise_std": noise_m} for a in rig.actuators},
    }
    return rig


def _play(rig, drive, settings=None):
    drv = SimDriver(rig, settings)
    drv.configure()
    names = [c.name for c in rig.channels]
    col = _Positions([names.index(a.position_channel) for a in rig.actuators])
    try:
        res = DriveLoop(rig, drv, clock=VirtualClock(), consumers=[col]).run(drive)
    finally:
        drv.close()
    return res, np.concatenate(col.rows)


def _estimate_peaks(z: np.ndarray, corner_hz: float, fs: float) -> tuple[float, float]:
    """Largest |velocity| and |acceleration| estimates over ``z`` (n, n_act),
    the estimator started at rest on the first reading."""
    from rigctl.runtime.motion import MotionFilter

    mf = MotionFilter(corner_hz, fs)
    vmax = amax = 0.0
    for j in range(z.shape[1]):
        x, v, a = float(z[0, j]), 0.0, 0.0
        for zk in z[1:, j].tolist():
            x, v, a = mf.run([zk], (x, v, a), math.inf, math.inf)
            vmax, amax = max(vmax, abs(v)), max(amax, abs(a))
    return vmax, amax


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plays", type=int, default=200)
    ap.add_argument("--noise-mm", type=float, default=0.1, help="position noise RMS (mm)")
    ap.add_argument(
        "--fraction", type=float, default=0.85, help="true peak velocity / the velocity limit"
    )
    ap.add_argument(
        "--corners",
        default="40,60,80",
        help="estimator corners (Hz) to re-run offline, comma separated",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    corners = [float(c) for c in args.corners.split(",") if c]
    try:
        import rigctl.runtime.motion  # noqa: F401
    except ImportError:  # an older tree (the raw first difference): its supervisor row only
        corners = []
    noise_m = args.noise_mm * 1e-3
    base = load_rig_config(env={})
    fs = float(base.sample_rate_hz)
    v_trip = VELOCITY_MARGIN * min(a.velocity_m_s for a in base.actuators)
    a_trip = ACCELERATION_MARGIN * min(a.acceleration_m_s2 for a in base.actuators)

    quiet = {"noise": False, "default_bits": 0}  # the true motion: no noise, no ADC
    _, probe = _play(_rig(0.0, 0), _drive(1.0), quiet)
    drive = _drive(args.fraction / (np.abs(np.diff(probe, axis=0)).max() * fs))
    _, true_pos = _play(_rig(0.0, 0), drive, quiet)
    true_v = float(np.abs(np.diff(true_pos, axis=0)).max() * fs)
    true_a = float(np.abs(np.diff(true_pos, 2, axis=0)).max() * fs**2)

    t0 = time.perf_counter()
    sup_trips: dict[str, int] = {}
    diff_trips = 0
    diff_peaks: list[float] = []
    offline = {c: {"trips": 0, "v": [], "a": []} for c in corners}
    for seed in range(args.plays):
        res, z = _play(_rig(noise_m, seed), drive)
        if res.trip is not None:
            sup_trips[res.trip.reason] = sup_trips.get(res.trip.reason, 0) + 1
        peak = float(np.abs(np.diff(z, axis=0)).max() * fs)
        diff_peaks.append(peak)
        diff_trips += peak > v_trip
        for c in corners:
            v, a = _estimate_peaks(z, c, fs)
            o = offline[c]
            o["v"].append(v)
            o["a"].append(a)
            o["trips"] += v > v_trip or a > a_trip
    wall = time.perf_counter() - t0

    rows = [
        {"rule": "supervisor (this tree)", "trips": sum(sup_trips.values()), "reasons": sup_trips}
    ]
    rows.append(
        {
            "rule": "first difference",
            "trips": int(diff_trips),
            "median_peak_v": statistics.median(diff_peaks),
            "max_peak_v": max(diff_peaks),
        }
    )
    for c in corners:
        from rigctl.runtime.motion import MotionFilter

        mf, o = MotionFilter(c, fs), offline[c]
        clean_v, clean_a = _estimate_peaks(true_pos, c, fs)
        rows.append(
            {
                "rule": f"estimator fc={c:g} Hz",
                "trips": int(o["trips"]),
                "median_peak_v": statistics.median(o["v"]),
                "max_peak_v": max(o["v"]),
                "median_peak_a": statistics.median(o["a"]),
                "max_peak_a": max(o["a"]),
                "noise_free_peak_v": clean_v,
                "noise_free_peak_a": clean_a,
                "runaway_cycles_1p5x": mf.cycles_to_reach(VELOCITY_MARGIN / 1.5),
                "velocity_noise_m_s": mf.velocity_noise_gain() * noise_m,
                "acceleration_noise_m_s2": mf.acceleration_noise_gain() * noise_m,
            }
        )
    info = {
        "benchmark": "trip_noise",
        "plays": args.plays,
        "noise_mm": args.noise_mm,
        "true_peak_velocity_m_s": true_v,
        "true_peak_acceleration_m_s2": true_a,
        "velocity_trip_m_s": v_trip,
        "acceleration_trip_m_s2": a_trip,
        "motion_filter_hz": base.safety.motion_filter_hz
        if hasattr(base.safety, "motion_filter_hz")
        else None,
        "wall_s": wall,
        "python": sys.version.split()[0],
        "machine": platform.machine(),
        "rows": rows,
    }
    if args.json:
        print(json.dumps(info))
        return 0
    print(
        f"{args.plays} plays, {args.noise_mm:g} mm RMS position noise, true peaks "
        f"{true_v:.3f} m/s and {true_a:.1f} m/s^2; trips at {v_trip:g} m/s and "
        f"{a_trip:g} m/s^2 ({wall:.1f} s)"
    )
    print(
        f"{'rule':<26}{'trip rate':>10}{'median peak v':>15}{'max peak v':>12}"
        f"{'median peak a':>15}{'max peak a':>12}{'runaway cycles':>16}"
    )
    for r in rows:
        rate = f"{100.0 * r['trips'] / args.plays:.1f} %"
        cells = [f"{r[k]:.3f}" if k in r else "-" for k in ("median_peak_v", "max_peak_v")]
        cells += [f"{r[k]:.1f}" if k in r else "-" for k in ("median_peak_a", "max_peak_a")]
        cyc = str(r.get("runaway_cycles_1p5x", "-"))
        print(
            f"{r['rule']:<26}{rate:>10}{cells[0]:>15}{cells[1]:>12}{cells[2]:>15}"
            f"{cells[3]:>12}{cyc:>16}"
        )
        if r.get("reasons"):
            print(f"{'':<26}reasons: {r['reasons']}")
    for r in rows[2:]:
        print(
            f"{r['rule']}: noise-free peaks {r['noise_free_peak_v']:.3f} m/s, "
            f"{r['noise_free_peak_a']:.1f} m/s^2; noise alone {r['velocity_noise_m_s']:.4f} "
            f"m/s, {r['acceleration_noise_m_s2']:.2f} m/s^2 RMS"
        )
    print(
        "peaks in m/s and m/s^2, per play, over every cycle (ramps included); runaway "
        "cycles: a velocity step to 1.5 x the limit until the velocity trip"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
