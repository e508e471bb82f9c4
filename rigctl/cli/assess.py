"""``rigctl assess SESSION|RECORDING [--json] [-o report.html]``: the road
friendliness of a run from its wheel forces (:mod:`rigctl.assess`).

SESSION is an iteration session directory (its best iteration, with the
rig configuration stored in the session); RECORDING is an MCAP file of
``rigctl play -o`` (the drive part of ``/samples``, the static loads its
``/summary`` measured at rest) or any time-history file with the rig's
load-cell channels (``--config`` names the rig). Exit 0 on success, 2 on
bad input (no load cells, an unreadable file).
"""

from __future__ import annotations

import argparse
import html
from pathlib import Path

from rigctl.cli._common import add_config_option, add_json_option, emit_json, load_config
from rigctl.errors import InputError

__all__ = ["assess_input", "register", "run", "summary_lines"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "assess",
        help="road-friendliness measures of a run's wheel forces (DLC, peaks, fourth power)",
        description="Wheel forces from the load cells (less the platens' inertia) and their "
        "measures per axle: static load, dynamic load coefficient, peak and percentiles, the "
        "fourth-power aggregate force, load sharing, the force spectrum's body and wheel-hop "
        "peaks, time off the post. Exit 0 ok, 2 bad input.",
    )
    p.add_argument(
        "source",
        metavar="SESSION|RECORDING",
        help="iteration session directory, or a recording (.mcap, .rsp, .csv...)",
    )
    p.add_argument(
        "-o",
        "--output",
        metavar="report.html",
        help="also write a self-contained HTML report (needs rigctl[plot])",
    )
    p.add_argument(
        "--iteration",
        type=int,
        default=None,
        help="a session's iteration to assess (default: its best)",
    )
    p.add_argument(
        "--accel-cutoff-hz",
        type=float,
        default=50.0,
        help="low-pass before a post's position is differentiated (Hz)",
    )
    add_config_option(p)
    add_json_option(p)
    p.set_defaults(func=run)


def assess_input(src, *, accel_cutoff_hz: float = 50.0):
    """(wheel forces, assessment) of an :class:`~rigctl.cli._assess_input.AssessInput`."""
    from rigctl.assess import assess_wheel_forces, wheel_forces

    if not 0 < accel_cutoff_hz <= 1000:
        raise InputError(f"--accel-cutoff-hz must be in (0, 1000] Hz, got {accel_cutoff_hz}")
    forces = wheel_forces(
        src.history, src.rig, static_n=src.static_n, accel_cutoff_hz=accel_cutoff_hz
    )
    return forces, assess_wheel_forces(forces, liftoff_fraction=src.rig.iteration.liftoff_fraction)


def summary_lines(source: str, assessment) -> list[str]:
    lines = [
        f"{source}: {assessment.duration_s:.1f} s, static loads "
        f"{'measured at rest' if assessment.static_source == 'rest' else 'the run means'}"
    ]
    for a in assessment.axles:
        lsc = (
            ""
            if a.lsc_mean is None
            else (f", load sharing {a.lsc_mean:.3f} (dynamic {a.lsc_dynamic:.3f})")
        )
        body = "-" if a.body_peak_hz is None else f"{a.body_peak_hz:.2f}"
        hop = "-" if a.wheel_hop_peak_hz is None else f"{a.wheel_hop_peak_hz:.2f}"
        lines.append(
            f"{a.axle}: static {a.static_n / 1e3:.2f} kN, DLC {a.dlc:.4f}, peak {a.peak:.3f} "
            f"(p95 {a.p95:.3f}, p99 {a.p99:.3f}), fourth power {a.fourth_power:.4f}{lsc}; "
            f"body peak {body} Hz, wheel hop {hop} Hz; off the post {a.off_post_s:.3f} s"
        )
    for name, mp in assessment.platen_kg.items():
        if mp == 0:
            lines.append(
                f"note: actuator {name!r} has platen_mass_kg = 0: no inertia "
                f"correction of its load cell"
            )
    return lines


def run(args: argparse.Namespace) -> int:
    from rigctl.cli._assess_input import load_assess_input, load_session_run

    src_path = Path(args.source)
    if args.output is not None and not str(args.output).lower().endswith((".html", ".htm")):
        raise InputError(f"-o {args.output}: give a file ending in .html")
    if args.iteration is not None:
        if not src_path.is_dir():
            raise InputError("--iteration applies to a session directory only")
        src = load_session_run(src_path, args.iteration)
    else:
        src = load_assess_input(src_path, load_config(args) if not src_path.is_dir() else None)
    forces, assessment = assess_input(src, accel_cutoff_hz=args.accel_cutoff_hz)
    written = None
    if args.output is not None:
        from rigctl.assess import plots

        plt = plots.pyplot()
        figs = {
            "wheel forces": plots.plot_wheel_forces(forces, title=src.source),
            "force spectra": plots.plot_force_spectra(assessment),
        }
        body = (
            f"<p>{html.escape(src.source)}</p>"
            + plots.measures_table_html(assessment)
            + "<ul>"
            + "".join(
                f"<li>{html.escape(line)}</li>" for line in summary_lines(src.source, assessment)
            )
            + "</ul>"
        )
        written = str(
            plots.write_html_page(args.output, "rigctl road-friendliness assessment", body, figs)
        )
        for f in figs.values():
            plt.close(f)
    if args.json:
        emit_json({"source": src.source, **assessment.to_dict(), "output": written})
    else:
        print("\n".join(summary_lines(src.source, assessment)))
        if written:
            print(f"wrote {written}")
    return 0
