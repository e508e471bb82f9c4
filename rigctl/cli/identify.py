"""``rigctl identify``: system identification of the rig.

Plays band-limited random noise on every actuator at once (level, band,
duration, spectrum and signal from ``[iteration.identify]`` or the options),
estimates the FRF from the drives played to every measured channel and
writes it with its coherence, the settings, the raw excitation and response
to an MCAP file (``-o``, default ``frf.mcap``), and the run's log beside it
(``frf.log``: settings, notices, trips). A level that would exceed an
actuator limit is refused before anything moves (exit 2). ``--plot`` draws
magnitude, phase and coherence (needs matplotlib: ``rigctl[plot]``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from rigctl.cli._common import (
    add_clock_options,
    add_config_option,
    add_json_option,
    emit_json,
    load_config,
)
from rigctl.cli._session import attach_supervisor, open_monitor_for, parse_band
from rigctl.errors import InputError

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "identify",
        help="identify the rig: play noise, estimate the FRF (drives -> responses)",
        description="Play band-limited random noise on all actuators at once and estimate "
        "the frequency response from the drives to every measured channel. Exit 0 ok, "
        "1 tripped, 2 bad input (including a level over an actuator limit).",
    )
    p.add_argument(
        "-o",
        "--output",
        default="frf.mcap",
        metavar="FRF.mcap",
        help="FRF file to write (default frf.mcap); the log of the run is written beside it (.log)",
    )
    p.add_argument("--level-rms", type=float, metavar="M", help="RMS displacement per actuator (m)")
    p.add_argument("--band", metavar="LO,HI", help="excitation band (Hz)")
    p.add_argument("--duration", type=float, metavar="S", help="excitation length (s)")
    p.add_argument(
        "--spectrum",
        choices=("white", "pink"),
        help="displacement PSD over the band: flat, or proportional to 1/f "
        "(default from the config: pink)",
    )
    p.add_argument(
        "--signal",
        choices=("random", "periodic-random"),
        help="Gaussian noise, or random-phase multisine blocks whose periods give "
        "an FRF without leakage (default from the config: random)",
    )
    p.add_argument(
        "--segment-s",
        type=float,
        metavar="S",
        help="FRF segment length (s): the resolution is 1/S Hz",
    )
    p.add_argument("--seed", type=int, help="seed of the excitation")
    p.add_argument("--plot", metavar="OUT.png", help="plot magnitude, phase and coherence")
    p.add_argument("--no-monitor", action="store_true", help="do not publish over Zenoh")
    add_clock_options(p.add_mutually_exclusive_group())
    add_config_option(p)
    add_json_option(p)
    p.set_defaults(func=run, clock=None)


def _summary(ident, output: Path) -> dict:
    frf = ident.frf
    band = ident.settings["band_hz"]
    inband = (frf.freq_hz >= band[0]) & (frf.freq_hz <= band[1])
    coh = {n: float(np.min(frf.coherence[i, inband])) for i, n in enumerate(frf.output_names)}
    mean = {n: float(np.mean(frf.coherence[i, inband])) for i, n in enumerate(frf.output_names)}
    return {
        "output": str(output), "inputs": list(frf.input_names),
        "outputs": list(frf.output_names), "n_frequencies": frf.n_frequencies,
        "resolution_hz": frf.settings.get("resolution_hz"), "n_averages": frf.n_averages,
        "estimator": frf.estimator, "level_rms_m": ident.settings["level_used_rms_m"],
        "band_hz": band, "duration_s": ident.excitation.duration,
        "coherence_min_in_band": coh, "coherence_mean_in_band": mean,
        "notices": list(ident.notices), "settings": ident.settings, "clock": ident.clock,
    }  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from rigctl.cli.progress import ProgressDisplay
    from rigctl.iteration.identify import IdentifySettings, identify_rig, save_identification
    from rigctl.runtime.runlog import log_path_for, run_log

    rig = load_config(args)
    output = Path(args.output)
    if output.suffix.lower() != ".mcap":
        raise InputError(f"-o {output}: an FRF file is MCAP, give a name ending in .mcap")
    if args.plot:
        from rigctl.iteration.plots import require_matplotlib

        require_matplotlib()
    for name in ("level_rms", "duration", "segment_s"):
        v = getattr(args, name)
        if v is not None and not (np.isfinite(v) and v > 0):
            raise InputError(f"--{name.replace('_', '-')} must be > 0, got {v:g}")
    settings = IdentifySettings.from_config(
        rig.iteration.identify, level_rms_m=args.level_rms, band_hz=parse_band(args.band),
        duration_s=args.duration, spectrum=args.spectrum, signal=args.signal,
        segment_s=args.segment_s, seed=args.seed,
    )  # fmt: skip
    progress = ProgressDisplay(sys.stdout) if not args.json and sys.stdout.isatty() else None

    # The log is opened before anything moves: a directory that cannot take it
    # is a bad -o (exit 2), not a lost record of a run that happened.
    with (
        run_log(log_path_for(output), mode="w"),
        open_monitor_for(rig, args, "identify") as monitor,
    ):
        opts: dict = {}
        attach_supervisor(monitor, rig, opts)
        ident = identify_rig(rig, settings, progress=progress, clock=args.clock, **opts)
        save_identification(output, ident)
    summary = _summary(ident, output)
    if args.plot:
        from rigctl.iteration.plots import plot_frf

        plot_frf(ident.frf, args.plot, band_hz=ident.settings["band_hz"])
        summary["plot"] = args.plot
    if args.json:
        emit_json(summary)
        return 0
    for n in ident.notices:
        print(f"notice: {n}")
    print(
        f"wrote {output}: FRF {len(summary['outputs'])} responses x {len(summary['inputs'])} "
        f"drives, {summary['n_frequencies']} lines at {summary['resolution_hz']:.4g} Hz, "
        f"{summary['n_averages']} averages ({summary['estimator']})"
    )
    print(
        f"excitation {1e3 * summary['level_rms_m']:.3g} mm RMS, {band_text(summary['band_hz'])}, "
        f"{summary['duration_s']:.0f} s [{summary['clock']} clock]"
    )
    print(f"{'response':<16}{'coherence min':>14}{'mean':>8}")
    for n in summary["outputs"]:
        print(
            f"{n:<16}{summary['coherence_min_in_band'][n]:>14.3f}"
            f"{summary['coherence_mean_in_band'][n]:>8.3f}"
        )
    if args.plot:
        print(f"plot: {args.plot}")
    return 0


def band_text(band) -> str:
    return f"{band[0]:g}-{band[1]:g} Hz"
