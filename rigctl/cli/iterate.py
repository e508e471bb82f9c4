"""``rigctl iterate``: drive-file iteration until the rig reproduces a target.

``rigctl iterate TARGET.mcap`` identifies the rig (unless ``--frf`` names an
FRF from ``rigctl identify``), builds the first drive (inverse FRF, the
target file's model-based ``/drive``, or both and keeps the better: ``auto``),
then plays, compares and updates until every target channel's RMS error in
the error band (``--error-band``, default the correction band ``--band``) is
within ``--tolerance-pct`` or ``--max-iterations`` is reached; the full-band
error is shown beside it. Before the first motion the rig is zeroed at rest
(LVDT offsets and static wheel loads, :mod:`rigctl.runtime.zeroing`); at the end the
best drive is played once more (``--repeat-best``) and the remaining error
is split into an error budget (below/above the band, repeatability,
clipping, lift-off, rest). Everything is written to a session directory
(``--session``, default ``./sessions/<timestamp>/``) that ``--resume
SESSION`` continues after a crash. The clock follows the driver's declared
capabilities (``--realtime`` / ``--virtual`` as for ``rigctl play``). Exit 0
converged, 1 not converged or tripped, 2 bad input (a channel drifting at
rest included: nothing moved).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rigctl.cli._common import (
    add_clock_options,
    add_config_option,
    add_json_option,
    emit_json,
    load_config,
)
from rigctl.cli._session import attach_supervisor, open_monitor_for, parse_band
from rigctl.errors import InputError

__all__ = ["parse_error_band", "register", "run"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "iterate",
        help="iterate drive files until the rig reproduces a target",
        description="Identify the rig (or use --frf), build the first drive, then play, "
        "compare and update until every target channel is within the tolerance. Exit 0 "
        "converged, 1 not converged or tripped, 2 bad input.",
    )
    p.add_argument(
        "target",
        nargs="?",
        metavar="TARGET.mcap",
        help="target file (/target, optionally the model drive /drive)",
    )
    p.add_argument(
        "--frf", metavar="FRF.mcap", help="FRF from `rigctl identify` (default: identify first)"
    )
    p.add_argument(
        "--tolerance-pct",
        type=float,
        metavar="P",
        help="RMS error goal per channel (%%, default from the config: 3)",
    )
    p.add_argument(
        "--max-iterations",
        type=int,
        metavar="N",
        help="stop after N iterations (default from the config: 8); with --resume, "
        "may extend a finished session",
    )
    p.add_argument("--gain", type=float, metavar="G", help="update gain (0-2]")
    p.add_argument(
        "--update",
        choices=("classic", "anderson", "newton"),
        help="drive update: the classic step with the identified FRF (the reference), "
        "the describing-function step from the Anderson-mixed "
        "last two iterations, or Newton steps on the vehicle model calibrated "
        "from the iterations, then the secant and Anderson steps (default from the config: "
        "iteration.update)",
    )
    p.add_argument(
        "--model-steps",
        type=int,
        metavar="N",
        help="newton update: model steps before the data-driven steps take over "
        "(default from the config: 2)",
    )
    p.add_argument(
        "--initial-drive",
        choices=("frf", "model", "auto"),
        help="first drive: the inverse FRF applied to the target, the target "
        "file's model-based /drive, or both played and the better kept "
        "(default from the config: auto)",
    )
    p.add_argument(
        "--band",
        metavar="LO,HI",
        help="correction band (Hz; default from the config: iteration.band_hz)",
    )
    p.add_argument(
        "--error-band",
        metavar="LO,HI",
        help="band of the judged RMS error (Hz), inside the correction band "
        "(default from the config: iteration.error_band_hz, else the "
        "correction band)",
    )
    p.add_argument(
        "--repeat-best",
        choices=("auto", "always", "never"),
        help="play the best drive once more at the end for the error budget's "
        "repeatability floor (auto: in virtual time only; default from the "
        "config: iteration.repeat_best)",
    )
    p.add_argument(
        "--session",
        "-o",
        metavar="DIR",
        help="session directory (default ./sessions/<UTC timestamp>/)",
    )
    p.add_argument("--resume", metavar="SESSION", help="continue a session after a crash")
    p.add_argument("--no-monitor", action="store_true", help="do not publish over Zenoh")
    add_clock_options(p.add_mutually_exclusive_group())
    add_config_option(p)
    add_json_option(p)
    p.set_defaults(func=run, clock=None)


class _Display:
    """Progress lines on stdout (human mode), a notice per guard decision."""

    def __init__(self, quiet: bool, monitor: Any) -> None:
        self.quiet = quiet
        self.monitor = monitor

    def __call__(self, kind: str, data: dict[str, Any]) -> None:
        if kind == "iteration" and self.monitor is not None:
            rec = data["record"]
            self.monitor.publish_iteration(
                {
                    k: rec[k]
                    for k in ("iteration", "rms_error_pct", "peak_error_pct", "correlation", "gain")
                }
            )
        if self.quiet:
            return
        if kind == "identify":
            s = data["settings"]
            print(
                f"identifying: {s['duration_s']:g} s of {s['spectrum']} {s['signal']} noise, "
                f"{s['band_hz'][0]:g}-{s['band_hz'][1]:g} Hz",
                flush=True,
            )
        elif kind == "play":
            if sys.stdout.isatty():
                print(f"playing {data['label']} ({data['duration_s']:.1f} s)", flush=True)
        elif kind == "notice":
            print(f"notice: {data['message']}", flush=True)
        elif kind == "zero":
            print(data["message"], flush=True)
        elif kind == "iteration":
            rec = data["record"]
            full = rec.get("rms_error_full_pct", {})
            parts = ", ".join(
                f"{c} {v:.2f}%" + (f" (full {full[c]:.2f}%)" if c in full else "")
                for c, v in rec["rms_error_pct"].items()
            )
            print(
                f"iteration {rec['iteration']}: RMS error {parts} (gain {rec['gain']:.3g})",
                flush=True,
            )


def _table(result: Any) -> list[str]:
    lines = []
    chans = list(result.history[0]["rms_error_pct"]) if result.history else []
    band = result.error_band_hz
    if band is not None:
        lines.append(
            f"RMS error in the error band {band[0]:g}-{band[1]:g} Hz (judged) and over "
            "the full band:"
        )
    head = f"{'iter':>4} {'gain':>6}" + "".join(
        f" {c + ' rms%':>18} {'full%':>7} {'peak%':>7} {'corr':>6}" for c in chans
    )
    lines.append(head)
    for h in result.history:
        row = f"{h['iteration']:>4} {h['gain']:>6.3g}"
        full = h.get("rms_error_full_pct") or {}
        for c in chans:
            f = f"{full[c]:>7.2f}" if c in full else f"{'-':>7}"
            row += (
                f" {h['rms_error_pct'][c]:>18.2f} {f} {h['peak_error_pct'][c]:>7.1f}"
                f" {h['correlation'][c]:>6.3f}"
            )
        lines.append(row + ("  <- best" if h["iteration"] == result.best_iteration else ""))
    return lines


def _budget_lines(result: Any) -> list[str]:
    from rigctl.iteration.budget import budget_message

    b = result.budget
    if not b:
        return []
    return [
        f"error budget of iteration {b['iteration']} (RMS % of the target; share of the "
        f"squared error):",
        *("  " + line for line in budget_message(b["channels"], b["error_band_hz"])),
    ]


def parse_error_band(
    text: str | None, correction_band: tuple[float, float]
) -> tuple[float, float] | None:
    """``--error-band LO,HI`` (Hz), checked against the correction band."""
    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(
            f"--error-band: expected LO,HI in Hz (e.g. 0.5,20), got {text!r}"
        ) from None
    if not 0 < lo < hi:
        raise InputError(f"--error-band: need 0 < LO < HI Hz, got {text!r}")
    b_lo, b_hi = correction_band
    if lo < b_lo or hi > b_hi:
        raise InputError(
            f"--error-band {lo:g},{hi:g} Hz must lie inside the correction band "
            f"{b_lo:g}-{b_hi:g} Hz (--band / iteration.band_hz): no update corrects "
            f"the error outside it"
        )
    return lo, hi


def run(args: argparse.Namespace) -> int:
    from rigctl.cli.progress import ProgressDisplay
    from rigctl.iteration.run import resume_session, run_session
    from rigctl.iteration.session import default_session_dir
    from rigctl.iteration.update import IterationSettings

    if (args.target is None) == (args.resume is None):
        raise InputError("give a TARGET file, or --resume SESSION (not both)")
    for name, v in (("tolerance_pct", args.tolerance_pct), ("gain", args.gain)):
        if v is not None and not v > 0:
            raise InputError(f"--{name.replace('_', '-')} must be > 0, got {v:g}")
    if args.max_iterations is not None and args.max_iterations < 1:
        raise InputError(f"--max-iterations must be >= 1, got {args.max_iterations}")
    play_options: dict[str, Any] = {"clock": args.clock}
    if not args.json and sys.stdout.isatty():
        play_options["progress"] = ProgressDisplay(sys.stdout)
    if args.resume is not None:
        if args.frf or args.session or args.config or args.band or args.error_band:
            raise InputError(
                "--resume uses the session's own target, FRF, bands and "
                "configuration; drop --frf/--session/--config/--band/--error-band"
            )
        from rigctl.config import RigConfig
        from rigctl.iteration.session import SESSION_FILE, read_json

        rig = RigConfig.model_validate(read_json(Path(args.resume) / SESSION_FILE)["rig"])
        with open_monitor_for(rig, args, "iterate") as monitor:
            attach_supervisor(monitor, rig, play_options)
            result = resume_session(
                args.resume,
                on_event=_Display(args.json, monitor),
                play_options=play_options,
                max_iterations=args.max_iterations,
            )
    else:
        rig = load_config(args)
        band = parse_band(args.band)
        settings = IterationSettings.from_config(
            rig.iteration, tolerance_pct=args.tolerance_pct, max_iterations=args.max_iterations,
            gain=args.gain, update=args.update, initial_drive=args.initial_drive,
            band_hz=band, model_steps=args.model_steps, repeat_best=args.repeat_best,
            error_band_hz=parse_error_band(args.error_band, band or rig.iteration.band_hz),
        )  # fmt: skip
        session = Path(args.session) if args.session else default_session_dir()
        with open_monitor_for(rig, args, "iterate") as monitor:
            attach_supervisor(monitor, rig, play_options)
            result = run_session(
                rig,
                args.target,
                session,
                settings=settings,
                frf_path=args.frf,
                on_event=_Display(args.json, monitor),
                play_options=play_options,
            )
    if args.json:
        emit_json(result.to_dict())
    else:
        print("\n".join(_table(result)))
        word = "converged" if result.converged else f"NOT converged ({result.stopped})"
        if result.converged and result.tripped:
            word = "converged, but the rig tripped afterwards"
        print(
            f"{word} after {result.iterations} iterations [{result.clock} clock]; "
            f"session {result.session}"
        )
        if result.best_drive is not None:
            print(f"best drive: {result.best_drive} (iteration {result.best_iteration})")
        lines = _budget_lines(result)
        if lines:
            print("\n".join(lines))
    return 0 if result.converged and not result.tripped else 1
