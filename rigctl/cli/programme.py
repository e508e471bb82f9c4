"""``rigctl programme run|report``: test programmes (:mod:`rigctl.programme`).

``programme run PROGRAMME.toml [-o DIR]`` runs every road at every speed for
every vehicle load (target from the road, iterate, assess), then the bounce
test, into DIR (default ``./programmes/<name>``); run it again on the same
DIR after a crash and it continues where it stopped, losing only the step in
progress. Exit 0 every step done and every case converged (the bounce test's
verdict is a result, in the summary and the report), 1 a case not converged
or a trip (the programme stops at a trip), 2 bad input (nothing moved, or the
steps done before it are kept).

``programme report DIR [--compare DIR2] -o report.html``: the measures per
axle for every road and speed, DLC against speed per road class, the bounce
tests, and a side-by-side of two programmes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rigctl.cli._common import add_clock_options, add_json_option, emit_json
from rigctl.errors import InputError

__all__ = ["register"]

HELP = "test programmes: roads x speeds x loads iterated and assessed, the bounce test, the report"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "programme",
        help=HELP,
        description="Run a test programme (every road at every speed for every vehicle "
        "load: target, iterate, assess; then the bounce test), resumable, and report it.",
    )
    sub = p.add_subparsers(dest="programme_command", metavar="SUBCOMMAND", required=True)
    r = sub.add_parser(
        "run",
        help="run (or resume) a programme into its directory",
        description="Run a programme file into DIR; run it again on the same DIR to resume "
        "after a crash. Exit 0 every step done and every case converged (the bounce verdict "
        "is a result), 1 a case not converged or a trip, 2 bad input.",
    )
    r.add_argument("programme", metavar="PROGRAMME.toml", help="the programme file")
    r.add_argument(
        "-o",
        "--output",
        metavar="DIR",
        help="programme directory (default ./programmes/<programme name>); an existing one "
        "of the same programme is resumed",
    )
    r.add_argument(
        "--config",
        metavar="RIG.toml",
        help="rig configuration (default: the programme's rig, else $RIGCTL_CONFIG, else "
        "the built-in simulated rig)",
    )
    r.add_argument("--no-monitor", action="store_true", help="do not publish over Zenoh")
    add_clock_options(r.add_mutually_exclusive_group())
    add_json_option(r)
    r.set_defaults(func=_run, clock=None)
    q = sub.add_parser(
        "report",
        help="the lab's report of a programme (HTML), optionally beside another",
        description="DLC, peak and fourth-power force per axle for every road and speed, "
        "DLC against speed per road class, the bounce tests with pass/fail, and with "
        "--compare a side-by-side of two programmes.",
    )
    q.add_argument("directory", metavar="DIR", help="a programme directory")
    q.add_argument(
        "--compare", metavar="DIR2", help="a second programme directory to set beside it"
    )
    q.add_argument(
        "-o", "--output", required=True, metavar="report.html", help="the HTML file to write"
    )
    add_json_option(q)
    q.set_defaults(func=_report)


class _Display:
    """One line per step and per iteration on stdout (human mode)."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet

    def __call__(self, kind: str, data: dict[str, Any]) -> None:
        if self.quiet:
            return
        if kind == "step":
            head = f"[{data['index']}/{data['steps']}] {data['step']}"
            if data["status"] == "start":
                print(f"{head}: {data['kind']}", flush=True)
            elif data["status"] == "skipped":
                print(f"{head}: done in an earlier run, skipped", flush=True)
            else:
                print(f"{head}: {data['status']}", flush=True)
        elif kind == "identify":
            s = data["settings"]
            print(f"  identifying: {s['duration_s']:g} s of noise", flush=True)
        elif kind == "iteration":
            err = ", ".join(f"{c} {v:.2f}%" for c, v in data["rms_error_pct"].items())
            print(f"  iteration {data['iteration']}: RMS error {err}", flush=True)
        elif kind == "notice":
            print(f"  notice: {data['message']}", flush=True)


def _run(args: argparse.Namespace) -> int:
    from rigctl.cli._session import attach_supervisor, open_monitor_for
    from rigctl.config import load_rig_config
    from rigctl.programme import load_programme, run_programme
    from rigctl.programme.report import case_lines

    prog = load_programme(args.programme)
    rig = load_rig_config(args.config or prog.rig)
    out = Path(args.output) if args.output else Path("programmes") / prog.name
    play_options: dict[str, Any] = {"clock": args.clock}
    if not args.json and sys.stdout.isatty():
        from rigctl.cli.progress import ProgressDisplay

        play_options["progress"] = ProgressDisplay(sys.stdout)
    with open_monitor_for(rig, args, "programme") as monitor:
        attach_supervisor(monitor, rig, play_options)
        result = run_programme(
            prog,
            rig,
            out,
            on_event=_Display(args.json),
            monitor=monitor,
            play_options=play_options,
        )
    if args.json:
        emit_json(result.to_dict())
    else:
        print("\n".join(case_lines(result.steps)))
        if result.stopped:
            print(f"stopped: {result.stopped}; run again on {out} to continue")
        bounce = {None: "no bounce test", True: "bounce test PASS", False: "bounce test FAIL"}
        word = "complete, every case converged" if result.ok else "NOT complete or not converged"
        print(f"programme {out}: {word}; {bounce[result.bounce_pass]}")
    return 0 if result.ok else 1


def _report(args: argparse.Namespace) -> int:
    from rigctl.programme.report import write_report

    if not str(args.output).lower().endswith((".html", ".htm")):
        raise InputError(f"-o {args.output}: give a file ending in .html")
    written = write_report(args.directory, args.output, compare=args.compare)
    if args.json:
        emit_json(written)
    else:
        print(f"wrote {written['output']} ({len(written['figures'])} figures)")
    if written["incomplete"]:
        print(f"note: unfinished steps: {', '.join(written['incomplete'])}", file=sys.stderr)
    return 0
