"""Bring-up commands: ``rigctl check``, ``rigctl zero``, ``rigctl jog``,
``rigctl home``.

``check`` steps each actuator from rest by a small fraction of its stroke
(:mod:`rigctl.runtime.bringup`) and exits 1 on any mismatch of sign, scale
or latency; ``zero`` holds the rig at rest and measures the offsets
(:func:`rigctl.runtime.zeroing.read_at_rest`, the iteration's zeroing);
``jog`` and ``home`` are velocity-limited moves (:mod:`rigctl.runtime.moves`)
played under the supervisor. Exit 0 ok, 1 a mismatch or a trip, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rigctl.cli._common import (
    add_clock_options,
    add_config_option,
    add_json_option,
    emit_json,
    load_config,
)
from rigctl.errors import InputError

__all__ = ["register"]


def _common(p: argparse.ArgumentParser) -> None:
    add_clock_options(p.add_mutually_exclusive_group())
    add_config_option(p)
    add_json_option(p)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "check",
        help="bring-up check: a small slow step on each actuator; signs, scales and "
        "latency of every channel",
        description="Step each actuator from rest by a fraction of its stroke, one at a time, "
        "and check that its position follows with the right sign and scale, the other posts "
        "stay still, the latency is plausible and (with the vehicle on) its load cell reads "
        "more and its LVDT less, as the vehicle model predicts. Exit 0 all ok, 1 a mismatch "
        "or a trip, 2 bad input.",
    )
    p.add_argument(
        "--step",
        type=float,
        default=0.05,
        metavar="FRACTION",
        help="the step as a fraction of each stroke (default 0.05, at most 0.5)",
    )
    p.add_argument(
        "--no-vehicle",
        action="store_true",
        help="no vehicle on the posts: do not judge load cells and LVDTs",
    )
    p.add_argument(
        "--tolerance",
        type=float,
        default=0.2,
        help="position scale tolerance, relative (default 0.2)",
    )
    p.add_argument(
        "--max-latency",
        type=float,
        default=0.05,
        metavar="S",
        help="largest plausible latency (s, default 0.05)",
    )
    _common(p)
    p.set_defaults(func=run_check, clock=None)

    p = subparsers.add_parser(
        "zero",
        help="measure the offsets at rest (LVDT offsets, static wheel loads)",
        description="Hold the rig at rest (nothing is activated) and read every LVDT and "
        "load channel: mean, noise and drift; a drifting or dead channel is refused (exit 2). "
        "The same zeroing as rigctl iterate's.",
    )
    p.add_argument(
        "--duration", type=float, default=2.0, metavar="S", help="time held at rest (s, default 2)"
    )
    p.add_argument(
        "-o", "--output", metavar="ZERO.json", help="write the reading (JSON) to this file"
    )
    _common(p)
    p.set_defaults(func=run_zero, clock=None)

    p = subparsers.add_parser(
        "jog",
        help="move one actuator to a position and back, velocity-limited, supervised",
        description="Move ACTUATOR from home to POSITION (m, absolute, within home +/- "
        "stroke) with a minimum-jerk ramp within the ramp limits, dwell, and back home; "
        "played under the supervisor like any drive.",
    )
    p.add_argument("actuator", metavar="ACTUATOR", help="actuator name (or drive channel)")
    p.add_argument("position", metavar="POSITION", type=float, help="target position (m)")
    p.add_argument(
        "--dwell",
        type=float,
        default=1.0,
        metavar="S",
        help="time at the position (s, default 1, at most 60)",
    )
    _common(p)
    p.set_defaults(func=run_jog, clock=None)

    p = subparsers.add_parser(
        "home",
        help="ramp every actuator to home, velocity-limited, supervised",
        description="Ramp every actuator from where it stands to home (minimum-jerk, "
        "within the ramp limits), under the supervisor.",
    )
    _common(p)
    p.set_defaults(func=run_home, clock=None)


def _table(result) -> list[str]:
    lines = [
        f"{'actuator':<10} {'channel':<18} {'check':<9} {'measured':>12}  {'expected':<28} result"
    ]
    for a in result.actuators:
        if a.tripped:
            lines.append(
                f"{a.actuator:<10} {'':<18} {'step':<9} {'':>12}  {'':<28} TRIPPED: {a.tripped}"
            )
        for f in a.findings:
            lines.append(
                f"{a.actuator:<10} {f.channel:<18} {f.what:<9} {f.measured:>12.4g}  "
                f"{f.expected:<28} {'ok' if f.ok else 'MISMATCH'}"
            )
    lines.append("all channels ok" if result.ok else "MISMATCH: see the table")
    return lines


def expected_lvdt_ratios(rig) -> dict[str, float]:
    """Actuator name -> the configured vehicle's static deflection of its
    axle's suspension per metre of its post (actuators named after an axle)."""
    from rigctl.vehicle.model import PitchPlaneModel
    from rigctl.vehicle.params import AXLES
    from rigctl.vehicle.response import wheel_to_deflection

    if rig.vehicle is None:
        return {}
    g = wheel_to_deflection(PitchPlaneModel.from_config(rig.vehicle), [0.0])
    return {
        a.name: float(g[AXLES.index(a.name), AXLES.index(a.name), 0].real)
        for a in rig.actuators
        if a.name in AXLES
    }


def run_check(args: argparse.Namespace) -> int:
    from rigctl.runtime.bringup import check_rig

    for name, v in (("--tolerance", args.tolerance), ("--max-latency", args.max_latency)):
        if not v > 0:
            raise InputError(f"{name} must be > 0, got {v:g}")
    rig = load_config(args)
    result = check_rig(
        rig,
        fraction=args.step,
        vehicle=not args.no_vehicle,
        clock=args.clock,
        lvdt_expected=expected_lvdt_ratios(rig),
        position_tolerance=args.tolerance,
        max_latency_s=args.max_latency,
    )
    if args.json:
        emit_json(result.to_dict())
    else:
        print("\n".join(_table(result)))
    return 0 if result.ok else 1


def run_zero(args: argparse.Namespace) -> int:
    from drivers.base import create_driver
    from rigctl.runtime.riglock import RigLock
    from rigctl.runtime.zeroing import read_at_rest

    rig = load_config(args)
    with RigLock(rig, "rigctl zero").acquire():
        driver = create_driver(rig)
        try:
            reading = read_at_rest(rig, driver, duration_s=args.duration, clock=args.clock)
        finally:
            driver.close()
    data = reading.to_dict()
    if args.output:
        try:
            Path(args.output).write_text(json.dumps(data, indent=2) + "\n")
        except OSError as exc:
            raise InputError(f"-o {args.output}: cannot write: {exc.strerror or exc}") from None
    if args.json:
        emit_json(data)
    else:
        print(reading.message())
        if args.output:
            print(f"written to {args.output}")
    return 0


def _play(args: argparse.Namespace, rig, drive, what: str) -> int:
    from rigctl.runtime.play import play_drive, preflight

    preflight(rig, drive)  # nothing moves on a refused move: exit 2
    result = play_drive(rig, drive, clock=args.clock, metadata={"command": f"rigctl {what}"})
    if args.json:
        emit_json(result.to_dict())
    elif result.tripped and result.trip is not None:
        print(f"{what}: TRIPPED ({result.trip.reason}): {result.trip.message}; ramped to home")
    else:
        total = result.ramp_in_s + result.samples / rig.sample_rate_hz + result.ramp_out_s
        print(f"{what}: done in {total:.2f} s, at home")
    return 1 if result.tripped else 0


def run_jog(args: argparse.Namespace) -> int:
    from rigctl.runtime.moves import jog_drive

    rig = load_config(args)
    by_name = {a.name: a for a in rig.actuators} | {a.drive_channel: a for a in rig.actuators}
    act = by_name.get(args.actuator)
    if act is None:
        raise InputError(
            f"jog: no actuator {args.actuator!r}; actuators are "
            f"{', '.join(a.name for a in rig.actuators)}"
        )
    lo, hi = act.home_m - act.stroke_m, act.home_m + act.stroke_m
    if not lo <= args.position <= hi:
        raise InputError(
            f"jog: position {args.position:g} m of {act.name!r} is outside its "
            f"stroke [{lo:g}, {hi:g}] m"
        )
    drive = jog_drive(
        rig, {act.name: args.position - act.home_m}, args.dwell, source=f"jog {act.name}"
    )
    return _play(args, rig, drive, "jog")


def run_home(args: argparse.Namespace) -> int:
    from rigctl.runtime.moves import home_drive

    rig = load_config(args)
    return _play(args, rig, home_drive(rig), "home")
