"""``rigctl target from-road``: targets and model-based drives from a road profile.

``target from-road PROFILE --speed-kmh V -o TARGET.mcap`` reads a road
profile (an ``.erd`` or distance-based ``.csv`` file, or ``iso8608:C`` for a
synthetic ISO 8608 road of class C), runs it through the pitch-plane model
of the vehicle (``--vehicle VEHICLE.toml``, default the rig configuration's
vehicle) at a constant speed (``--speed-table SPEED.csv|.toml``: a speed
varying along the road, a time or distance to speed table), and writes an
MCAP target file with topics
``/target`` (``middle_lvdt``, ``rear_lvdt``: the on-road suspension
deflections), ``/drive`` (``middle_drive``, ``rear_drive``: the EQ 24 shaker
drives) and one ``/metadata`` record saying how they were made. The drive is
checked against the rig's actuator limits (stroke, velocity, acceleration);
a drive outside them is still written, with a warning, since iteration or a
lower speed may be the operator's next step.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any, Literal

import numpy as np

from rigctl import __version__
from rigctl.cli._common import add_config_option, add_json_option, emit_json, load_config
from rigctl.config import RigConfig, load_vehicle_config
from rigctl.errors import InputError
from rigctl.road import iso8608_profile, target_from_road
from rigctl.signals import TimeHistory

__all__ = ["drive_limit_report", "load_profile", "register"]

ISO_PREFIX = "iso8608:"
DEFAULT_ISO_LENGTH_M = 1000.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "target",
        help="make target files (targets and model-based drives)",
        description="Make target files for drive iteration.",
    )
    sub = p.add_subparsers(dest="target_command", metavar="SUBCOMMAND", required=True)
    q = sub.add_parser(
        "from-road",
        help="targets and shaker drives from a road profile through the vehicle model",
        description="Compute the on-road suspension deflections (targets) and the "
        "model-based shaker drives for a road profile at a constant speed (or a speed "
        "varying along the road, --speed-table), and write them "
        "to an MCAP target file (/target, /drive, /metadata).",
    )
    q.add_argument(
        "profile",
        metavar="PROFILE",
        help="road profile: an .erd or .csv file, or iso8608:CLASS (A..H)",
    )
    q.add_argument(
        "--vehicle",
        metavar="VEHICLE.toml",
        help="vehicle parameters (default: the rig configuration's vehicle)",
    )
    speed = q.add_mutually_exclusive_group()
    speed.add_argument("--speed-kmh", type=float, metavar="V", help="constant vehicle speed (km/h)")
    speed.add_argument(
        "--speed-table",
        metavar="SPEED.csv|SPEED.toml",
        help="a speed that varies along the road: CSV with a header time_s,speed_kmh or "
        "distance_m,speed_kmh (from the road's start), or TOML with axis and points",
    )
    q.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="TARGET.mcap",
        help="target file to write (overwritten)",
    )
    q.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="sample rate of the target and drive (Hz; default the rig's)",
    )
    q.add_argument(
        "--length-m",
        type=float,
        metavar="L",
        help=f"iso8608: profile length (m, default {DEFAULT_ISO_LENGTH_M:g}); "
        "file: use the first L m",
    )
    q.add_argument(
        "--seed", type=int, metavar="S", help="iso8608: seed of the random phases (default 0)"
    )
    q.add_argument(
        "--spacing-m",
        type=float,
        default=0.05,
        metavar="DX",
        help="iso8608: sample spacing of the profile (m, default 0.05)",
    )
    q.add_argument(
        "--channel",
        metavar="NAME",
        help="profile track to use (default: the only one, or the mean of all)",
    )
    q.add_argument(
        "--detrend",
        choices=("parabola", "mean", "none"),
        help="remove a fitted parabola (default for files), the mean (default for "
        "iso8608) or nothing",
    )
    q.add_argument(
        "--wavelength-m",
        metavar="SHORT,LONG",
        help="band-pass the profile to wavelengths SHORT..LONG m first (either may be empty)",
    )
    q.add_argument(
        "--taper-s",
        type=float,
        default=2.0,
        metavar="T",
        help="fade the road in and out over T s of travel (default 2)",
    )
    q.add_argument(
        "--settle-s",
        type=float,
        metavar="T",
        help="level road before and after (s; default: until the body settles)",
    )
    q.add_argument(
        "--compression",
        choices=("none", "zstd", "lz4"),
        default="none",
        help="MCAP chunk compression (zstd saves about 10%% on road signals; default none)",
    )
    add_config_option(q)
    add_json_option(q)
    q.set_defaults(func=_from_road)


def load_profile(
    spec: str, *, length_m: float | None, seed: int | None, spacing_m: float
) -> TimeHistory:
    """The profile named by ``spec``: ``iso8608:CLASS`` or a file path.

    Raises
    ------
    InputError
        An unknown class, a file that is not a distance-axis profile, a
        ``--seed`` for a file, or a ``--length-m`` longer than the file's profile.
    """
    if spec.lower().startswith(ISO_PREFIX):
        road_class = spec[len(ISO_PREFIX) :]
        length = DEFAULT_ISO_LENGTH_M if length_m is None else length_m
        return iso8608_profile(
            road_class, length, spacing_m=spacing_m, seed=0 if seed is None else seed
        )
    from rigctl.io import read_time_history

    if seed is not None:
        raise InputError(f"--seed applies to iso8608 profiles only, not to the file {spec}")
    profile = read_time_history(spec)
    axis = profile.metadata.get("axis")
    if axis != "distance":
        raise InputError(
            f"{spec}: not a road profile: its samples are on a {axis or 'time'} axis, a profile "
            f"needs distance (ERD with XUNITS in m/ft, or a CSV with a distance column)"
        )
    profile = profile.replace(metadata=dict(profile.metadata, source=str(spec)))
    if length_m is not None:
        have = (profile.n_samples - 1) / profile.sample_rate
        if not (math.isfinite(length_m) and 0 < length_m <= have + 1e-9):
            raise InputError(
                f"--length-m {length_m:g} m: must be > 0 and at most the profile's {have:g} m"
            )
        profile = profile.slice(
            profile.start_time, profile.start_time + length_m + 0.5 / profile.sample_rate
        )
    return profile


def drive_limit_report(drive: TimeHistory, rig: RigConfig) -> dict[str, dict[str, Any]]:
    """Peak stroke (m), velocity (m/s) and acceleration (m/s^2) of each drive
    channel against its actuator's limits; ``ok`` False where one is exceeded."""
    out: dict[str, dict[str, Any]] = {}
    dt = 1.0 / drive.sample_rate
    for ch in drive.names:
        x = drive[ch]
        try:
            act = rig.actuator(ch)
        except InputError:
            continue
        peak = float(np.abs(x - act.home_m).max())
        vel = float(np.abs(np.diff(x)).max() / dt) if x.size > 1 else 0.0
        acc = float(np.abs(np.diff(x, 2)).max() / dt**2) if x.size > 2 else 0.0
        out[ch] = {
            "actuator": act.name,
            "peak_m": peak,
            "stroke_m": act.stroke_m,
            "peak_velocity_m_s": vel,
            "velocity_m_s": act.velocity_m_s,
            "peak_acceleration_m_s2": acc,
            "acceleration_m_s2": act.acceleration_m_s2,
            "ok": peak <= act.stroke_m and vel <= act.velocity_m_s and acc <= act.acceleration_m_s2,
        }
    return out


def _from_road(args: argparse.Namespace) -> int:
    from rigctl.io.mcap import write_mcap
    from rigctl.road import read_speed_table
    from rigctl.vehicle.model import PitchPlaneModel

    rig = load_config(args)
    vehicle = load_vehicle_config(args.vehicle) if args.vehicle else rig.vehicle
    if args.speed_kmh is None and args.speed_table is None:
        raise InputError("give --speed-kmh or --speed-table (the vehicle's speed on the road)")
    table = None if args.speed_table is None else read_speed_table(args.speed_table)
    if table is None and not (math.isfinite(args.speed_kmh) and args.speed_kmh > 0):
        raise InputError(f"--speed-kmh must be finite and > 0 km/h, got {args.speed_kmh:g}")
    rate = rig.sample_rate_hz if args.rate is None else args.rate
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"--rate must be finite and > 0 Hz, got {rate:g}")
    output = Path(args.output)
    if output.suffix.lower() != ".mcap":
        raise InputError(f"-o {output}: a target file is MCAP, give a name ending in .mcap")
    iso = args.profile.lower().startswith(ISO_PREFIX)
    profile = load_profile(
        args.profile, length_m=args.length_m, seed=args.seed, spacing_m=args.spacing_m
    )
    detrend: Literal["parabola", "mean", "none"] = args.detrend or ("mean" if iso else "parabola")
    model = PitchPlaneModel.from_config(vehicle)
    speed = table if table is not None else args.speed_kmh / 3.6
    target, drive = target_from_road(
        profile,
        model,
        speed,
        rate,
        wavelength_m=_wavelengths(args.wavelength_m),
        channel=args.channel,
        detrend=detrend,
        taper_s=args.taper_s,
        settle_s=args.settle_s,
    )
    limits = drive_limit_report(drive, rig)
    modes = model.modes()
    record = {
        **{k: v for k, v in drive.metadata.items() if k not in ("role", "created")},
        "created_by": "rigctl target from-road",
        "rigctl_version": __version__,
        "profile": args.profile,
        "vehicle_parameters": vehicle.model_dump(mode="json"),
        "vehicle_file": args.vehicle,
        "modes_hz": modes.frequencies_hz.tolist(),
        "damping_ratios": modes.damping_ratios.tolist(),
        "drive_limits": limits,
    }
    output.parent.mkdir(parents=True, exist_ok=True)
    write_mcap(
        output,
        {"/target": target, "/drive": drive},
        records={"/metadata": [record]},
        metadata={"created_by": "rigctl target from-road", "profile": args.profile},
        compression=args.compression,
    )
    stats = {**target.statistics(), **drive.statistics()}
    summary = {
        "output": str(output),
        "duration_s": drive.duration,
        "samples": drive.n_samples,
        "sample_rate_hz": rate,
        "channels": [*target.names, *drive.names],
        "rms": {k: v["rms"] for k, v in stats.items()},
        "target_peak_m": {k: max(abs(stats[k]["max"]), abs(stats[k]["min"])) for k in target.names},
        "drive_peak_m": {k: max(abs(stats[k]["max"]), abs(stats[k]["min"])) for k in drive.names},
        "speed_kmh": drive.metadata["speed_kmh"],
        "speed_table": None if table is None else table.to_dict(),
        "speed_table_file": args.speed_table,
        "road_duration_s": drive.metadata["road_duration_s"],
        "profile": args.profile,
        "road_rms_m": drive.metadata["road_rms_m"],
        "road_start_s": drive.metadata["road_start_s"],
        "lead_in_s": drive.metadata["lead_in_s"],
        "lead_out_s": drive.metadata["lead_out_s"],
        "within_limits": all(v["ok"] for v in limits.values()),
        "drive_limits": limits,
        "vehicle": vehicle.name,
    }
    for key in ("road_class", "seed"):
        if key in drive.metadata:
            summary[key] = drive.metadata[key]
    if args.json:
        emit_json(summary)
    else:
        _print_summary(summary)
    return 0


def _wavelengths(text: str | None) -> tuple[float | None, float | None] | None:
    """``"SHORT,LONG"`` (m, either may be empty) -> a wavelength band."""
    if text is None:
        return None
    parts = [t.strip() for t in text.split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        short, long = (float(t) if t else None for t in parts)
    except ValueError:
        raise InputError(
            f"--wavelength-m: expected SHORT,LONG in m (e.g. 1,100 or ,100), got {text!r}"
        ) from None
    return short, long


def _print_summary(s: dict[str, Any]) -> None:
    print(
        f"wrote {s['output']}: {s['samples']} samples at {s['sample_rate_hz']:g} Hz "
        f"({s['duration_s']:.1f} s; road from {s['road_start_s']:.1f} s, "
        f"lead-in/out {s['lead_in_s']:.1f}/{s['lead_out_s']:.1f} s)"
    )
    at = (
        f"{s['speed_kmh']:g} km/h"
        if s["speed_table"] is None
        else f"the speeds of {s['speed_table_file']} (mean {s['speed_kmh']:.1f} km/h)"
    )
    print(
        f"profile {s['profile']} (road RMS {1e3 * s['road_rms_m']:.2f} mm) at {at}, "
        f"vehicle {s['vehicle']}"
    )
    print(f"{'channel':<14}{'rms (mm)':>10}{'peak (mm)':>11}")
    peaks = {**s["target_peak_m"], **s["drive_peak_m"]}
    for ch in s["channels"]:
        print(f"{ch:<14}{1e3 * s['rms'][ch]:>10.2f}{1e3 * peaks[ch]:>11.2f}")
    for ch, lim in s["drive_limits"].items():
        if not lim["ok"]:
            print(
                f"warning: {ch} exceeds the {lim['actuator']} actuator's limits: "
                f"peak {1e3 * lim['peak_m']:.1f} mm (stroke {1e3 * lim['stroke_m']:.0f} mm), "
                f"{lim['peak_velocity_m_s']:.2f} m/s (limit {lim['velocity_m_s']:g}), "
                f"{lim['peak_acceleration_m_s2']:.1f} m/s^2 (limit {lim['acceleration_m_s2']:g})"
            )
