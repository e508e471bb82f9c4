"""``rigctl play``: play a drive file on the rig.

Validates the drive against the rig (nothing moves on a bad one, exit 2),
and the whole commanded sequence with it: a drive that starts or ends moving
is refused, or with ``--join ramp`` joined to rest by a ramp within the
limits. Ramps in from the actuators' positions, plays, ramps out to home,
records the whole run to MCAP with ``-o`` and prints a summary. The clock
follows the driver's declared capabilities; ``--virtual`` on a driver that
cannot run in virtual time exits 2 before anything moves. Exit 0 after a clean run,
1 after a trip or an abort, 2 on bad input or configuration.

``--service`` plays the drive through a running ``rigctl serve`` instead
(:mod:`rigctl.cli.play_service`), with the same checks, output and exit codes;
so does a plain ``rigctl play`` when the rig's lock is held by a service (a
rig is never opened by two processes, and the service is the one that has it).
"""

from __future__ import annotations

import argparse
import logging
import sys

from rigctl.cli._common import (
    add_clock_options,
    add_config_option,
    add_json_option,
    emit_json,
    load_config,
)
from rigctl.errors import InputError
from rigctl.io.drives import DRIVE_TOPIC, read_drive

__all__ = ["DRIVE_TOPIC", "read_drive", "register", "run"]

logger = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "play",
        help="play a drive file on the rig (validate, ramp in, play, ramp out, record)",
        description=(
            "Play DRIVE on the rig. The drive is checked against the actuator limits and the "
            "rig's sample rate and channels before anything moves; the actuators ramp in from "
            "where they are and ramp out to home. Ctrl-C ramps to home (a second Ctrl-C does "
            "not skip the ramp). Exit 0 ok, 1 tripped or aborted, 2 bad input."
        ),
    )
    p.add_argument("drive", metavar="DRIVE", help="drive file (.mcap, .drv/.rsp/.tim, .csv, .erd)")
    p.add_argument(
        "-o", "--output", metavar="RESPONSE.mcap", help="record the run to this MCAP file"
    )
    clock = p.add_mutually_exclusive_group()
    add_clock_options(clock)
    p.add_argument("--no-monitor", action="store_true", help="do not publish live data over Zenoh")
    p.add_argument(
        "--join",
        choices=("refuse", "ramp"),
        default=None,
        help="a drive that starts or ends moving: refuse it, or join it to rest "
        "with a ramp within the limits (default: config safety.join, 'refuse')",
    )
    p.add_argument(
        "--service",
        action="store_true",
        help="play through a running 'rigctl serve' (upload, lease, play, follow the job) "
        "instead of opening the rig here",
    )
    p.add_argument(
        "--rig",
        metavar="NAME",
        help="with --service: rig name in the key prefix (default: the configuration's rig name)",
    )
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="with --service: the service's Zenoh endpoint, e.g. tcp/127.0.0.1:7447 "
        "(repeatable; default: the configuration's monitoring.listen)",
    )
    add_config_option(p)
    add_json_option(p)
    p.set_defaults(func=run, clock=None)


def _summary_lines(result, drive_path: str, rig_name: str) -> list[str]:
    t = result.timing
    lat = t.lateness_us
    lines = [
        f"played {result.samples / result.response.sample_rate:.3f} s ({result.samples} samples) "
        f"of {drive_path} on {rig_name} [{result.clock} clock]",
        f"ramp in {result.ramp_in_s:.2f} s, ramp out {result.ramp_out_s:.2f} s, {t.cycles} cycles",
    ]
    joins = [
        f"{what} {s * 1e3:.0f} ms"
        for what, s in (
            ("the moving start", result.join_in_s),
            ("the moving end", result.join_out_s),
        )
        if s
    ]
    if joins:
        lines.append(f"join ramps added (within the ramps): {', '.join(joins)}")
    if result.clock != "virtual":
        lines.append(
            f"lateness p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, p99.9 {lat['p999']:.0f} "
            f"us, max {lat['max']:.0f} us; {t.overruns} overruns"
        )
    cpu = t.compute_us
    lines.append(
        f"cycle compute p50 {cpu['p50']:.0f} us, p99 {cpu['p99']:.0f} us; "
        f"{result.dropped_blocks} blocks dropped"
    )
    if result.recording is not None:
        lines.append(f"recording: {result.recording}")
    for name, err in result.consumer_errors.items():
        lines.append(f"WARNING: {name} failed: {err}")
    if result.trip is not None:
        tr = result.trip
        where = f" on {tr.channel}" if tr.channel else ""
        value = "" if tr.value is None else f", value {tr.value:.6g}"
        limit = "" if tr.limit is None else f", limit {tr.limit:.6g}"
        word = "ABORTED" if tr.kind == "abort" else "TRIPPED"
        lines.append(
            f"{word} at t = {tr.time_s:.3f} s ({tr.reason}{where}{value}{limit}): "
            f"{tr.message}; ramped to home"
        )
        d = tr.to_event().get("details") or {}
        if "sender_claim" in d:
            error = f"; unreadable request: {d['parse_error']}" if d.get("parse_error") else ""
            lines.append(
                f"remote abort: sender claims {d['sender_claim']!r}, authenticated "
                f"identity {d['authenticated_identity']}{error}"
            )
    return lines


def _service_holding(rig) -> dict | None:
    """The holder of the rig's lock when it is a ``rigctl serve``, else None."""
    from rigctl.runtime.riglock import RigBusyError, RigLock

    try:
        RigLock(rig, "rigctl play").acquire().release()
    except RigBusyError as exc:
        if exc.holder and exc.holder.get("service"):
            return exc.holder
        raise
    return None


def _run_service(rig, args: argparse.Namespace, held_by: str | None = None) -> int:
    from rigctl.cli.play_service import play_through_service, summary_view

    if not args.service:
        raise InputError("--rig and --connect choose a service: add --service")
    via = "with --service" if held_by is None else f"when {held_by} holds the rig"
    for flag, value in (("--output", args.output), ("--virtual/--realtime", args.clock)):
        if value is not None:
            raise InputError(
                f"{flag} is the service's business {via} (its clock; its "
                f"recording, whose path the result gives)"
            )
    rec, result = play_through_service(rig, args)
    if args.json:
        emit_json(result)
    else:
        print(
            "\n".join(
                _summary_lines(summary_view(result, rig.sample_rate_hz), str(args.drive), rig.name)
            )
        )
        print(f"job {rec['id']} on the service: {rec['status']}")
    return 0 if rec["status"] == "done" and not result.get("tripped") else 1


def run(args: argparse.Namespace) -> int:
    from rigctl.cli.progress import ProgressDisplay
    from rigctl.monitoring.attach import open_monitor
    from rigctl.runtime.play import play_drive, preflight
    from rigctl.runtime.safety import Supervisor

    rig = load_config(args)
    drive = read_drive(args.drive)
    # Refuse a bad drive (or join) before the monitoring session opens or a
    # driver is made: exit 2, nothing touched.
    preflight(rig, drive, join=args.join)
    if args.service or args.rig or args.connect:
        return _run_service(rig, args)
    holder = _service_holding(rig)
    if holder is not None:
        who = f"rigctl serve (pid {holder.get('pid', '?')})"
        logger.warning("the rig is held by %s: playing %s through it", who, args.drive)
        args.service = True
        listen = holder.get("listen")
        if isinstance(listen, list) and listen:
            args.connect = [str(e) for e in listen]
        return _run_service(rig, args, held_by=who)
    progress = None
    if not args.json and sys.stdout.isatty():
        progress = ProgressDisplay(sys.stdout)
    supervisor = Supervisor(rig)
    # Live monitoring (on unless --no-monitor or monitoring.enabled = false): the
    # publisher is one more block consumer, and <prefix>/cmd/abort reaches the
    # supervisor. A session that cannot open only warns: monitoring never gates motion.
    with open_monitor(
        rig, enabled=not args.no_monitor, activity=f"play {args.drive}", supervisor=supervisor
    ) as monitor:
        if monitor.error:
            logger.warning("%s", monitor.error)
        result = play_drive(
            rig,
            drive,
            clock=args.clock,
            output=args.output,
            progress=progress,
            consumers=monitor.consumers,
            supervisor=supervisor,
            join=args.join,
            metadata={"command": "rigctl play", "drive_file": str(args.drive)},
        )
    failed = result.tripped or (args.output is not None and "recorder" in result.consumer_errors)
    if args.json:
        emit_json(result.to_dict())
    else:
        print("\n".join(_summary_lines(result, str(args.drive), rig.name)))
    return 1 if failed else 0
