"""``rigctl model``: the pitch-plane vehicle model from the command line.

- ``model modes VEHICLE.toml``: natural frequencies, damping ratios, mode
  shapes and the paper's ``p_i`` / ``K_i``.
- ``model transfer VEHICLE.toml --speed-kmh V[,V...] [--freq ...]``: the
  road-to-shaker transfer functions ``Y_F/X_F``, ``Z_F/X_F`` (figures 4-5).
- ``model sweep-cg VEHICLE.toml [-o plot.png]``: ``p_i`` and the natural
  frequencies against the Cg position (figures 2-3).
- ``model estimate MODALTEST.toml [-o VEHICLE.toml]``: parameters from axle
  loads and a modal test (Appendix B).

matplotlib is imported only for ``--plot``/``-o`` plots (optional extra).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.cli._common import add_json_option, emit_json
from rigctl.errors import InputError
from rigctl.vehicle.response import MATCHES, shaker_transfer

if TYPE_CHECKING:
    from rigctl.vehicle.model import PitchPlaneModel
    from rigctl.vehicle.params import VehicleParameters

__all__ = ["parse_frequencies", "parse_number_list", "register"]

DEFAULT_FREQUENCIES = "0.1:20:400"


def parse_number_list(text: str, what: str) -> list[float]:
    """``"1,2.5,3"`` -> floats; InputError naming ``what`` otherwise."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if not values:
        raise InputError(f"{what}: no values given")
    return values


def parse_frequencies(text: str) -> np.ndarray:
    """``F1,F2,...`` (Hz) or ``START:STOP:N`` (N log-spaced frequencies, Hz)."""
    if ":" in text:
        parts = text.split(":")
        try:
            start, stop, n = float(parts[0]), float(parts[1]), int(parts[2])
        except (ValueError, IndexError):
            raise InputError(
                f"--freq: expected START:STOP:N (Hz, Hz, count), got {text!r}"
            ) from None
        if len(parts) != 3 or not (0 < start < stop) or n < 2:
            raise InputError(
                f"--freq: START:STOP:N needs 0 < START < STOP and N >= 2, got {text!r}"
            )
        return np.geomspace(start, stop, n)
    return np.asarray(parse_number_list(text, "--freq"))


def _load_model(path: str) -> PitchPlaneModel:
    from rigctl.config import load_vehicle_config
    from rigctl.vehicle.model import PitchPlaneModel

    return PitchPlaneModel.from_config(load_vehicle_config(path))


def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise InputError(
            "plotting needs matplotlib, which is not installed: pip install 'rigctl[plot]'"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str) -> None:
    try:
        fig.savefig(path, dpi=120)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot write plot {path}: {exc}") from None


# -- modes ---------------------------------------------------------------------------------


def _cmd_modes(args: argparse.Namespace) -> int:
    model = _load_model(args.vehicle)
    modes = model.modes()
    out = {"vehicle": model.params.name, **modes.to_dict()}
    if args.json:
        emit_json(out)
        return 0
    print(f"vehicle {model.params.name}: {model!r}")
    print(
        f"{'mode':>4} {'f (Hz)':>9} {'zeta':>7} {'x':>9} {'L*theta':>9} "
        f"{'front':>8} {'middle':>8} {'rear':>8} {'p':>11}"
    )
    for i in range(2):
        p = "-" if modes.p is None else f"{modes.p[i]:.5g}"
        ms, ax = modes.mode_shapes[:, i], modes.axle_mode_shapes[:, i]
        print(
            f"{i + 1:>4} {modes.frequencies_hz[i]:>9.4f} {modes.damping_ratios[i]:>7.4f} "
            f"{ms[0]:>9.4f} {ms[1]:>9.4f} {ax[0]:>8.4f} {ax[1]:>8.4f} {ax[2]:>8.4f} {p:>11}"
        )
    K = modes.stiffness_sums
    print(f"K_1 = {K[0]:.6g}, K_2 = {K[1]:.6g}, K_3 = {K[2]:.6g} s^-2 (per unit mass)")
    if modes.p_undefined_reason:
        print(f"p_i: {modes.p_undefined_reason}")
    return 0


# -- transfer --------------------------------------------------------------------------------


def _pairs(z: np.ndarray) -> list[list[float]]:
    return [[float(c.real), float(c.imag)] for c in z]


def _plot_transfer(
    path: str, freq: np.ndarray, speeds_kmh: list[float], T: np.ndarray, *, match: str, name: str
) -> None:
    plt = _pyplot()
    fig, (ax_mag, ax_ph) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for s, v in enumerate(speeds_kmh):
        for row, label, style in ((0, "Y_F/X_F (middle)", "-"), (1, "Z_F/X_F (rear)", "--")):
            h = T[s, row]
            ax_mag.plot(freq, np.abs(h), style, label=f"{label}, {v:g} km/h")
            ax_ph.plot(freq, np.degrees(np.unwrap(np.angle(h))), style)
    ax_mag.set_ylabel("magnitude")
    ax_mag.set_title(f"{name}: road-to-shaker transfer functions (match {match})")
    ax_mag.grid(True, which="both", alpha=0.3)
    ax_mag.legend(fontsize="small")
    ax_ph.set_ylabel("phase (deg)")
    ax_ph.set_xlabel("frequency (Hz)")
    ax_ph.grid(True, which="both", alpha=0.3)
    ax_ph.set_xscale("log")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _cmd_transfer(args: argparse.Namespace) -> int:
    speeds_kmh = parse_number_list(args.speed_kmh, "--speed-kmh")
    bad = [v for v in speeds_kmh if not (np.isfinite(v) and v > 0)]
    if bad:
        raise InputError(f"--speed-kmh must be > 0 km/h, got {bad[0]:g}")
    freq = parse_frequencies(args.freq)
    model = _load_model(args.vehicle)
    T = shaker_transfer(model, freq, np.asarray(speeds_kmh) / 3.6, match=args.match)
    if args.plot:
        _plot_transfer(args.plot, freq, speeds_kmh, T, match=args.match, name=model.params.name)
    if args.json:
        out = {
            "vehicle": model.params.name,
            "match": args.match,
            "speed_kmh": speeds_kmh[0],
            "frequency_hz": freq.tolist(),
            "middle": _pairs(T[0, 0]),
            "rear": _pairs(T[0, 1]),
            "by_speed": [
                {"speed_kmh": v, "middle": _pairs(T[s, 0]), "rear": _pairs(T[s, 1])}
                for s, v in enumerate(speeds_kmh)
            ],
            "plot": args.plot,
        }
        emit_json(out)
        return 0
    print(f"vehicle {model.params.name}, match {args.match}: Y_F/X_F (middle), Z_F/X_F (rear)")
    for s, v in enumerate(speeds_kmh):
        print(f"speed {v:g} km/h")
        print(f"{'f (Hz)':>10} {'|middle|':>9} {'deg':>8} {'|rear|':>9} {'deg':>8}")
        for i, f in enumerate(freq):
            m, r = T[s, 0, i], T[s, 1, i]
            print(
                f"{f:>10.4g} {abs(m):>9.4f} {np.degrees(np.angle(m)):>8.2f} "
                f"{abs(r):>9.4f} {np.degrees(np.angle(r)):>8.2f}"
            )
    if args.plot:
        print(f"plot written to {args.plot}")
    return 0


# -- sweep-cg ----------------------------------------------------------------------------------


def _plot_sweep(path: str, sweep: Any, name: str) -> None:
    plt = _pyplot()
    fig, (ax_p, ax_f) = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    for i, label in ((0, "lower mode"), (1, "higher mode")):
        p = sweep.p[:, i].copy()
        # p passes through infinity (pure bounce) where it flips sign at large |p|:
        # do not draw a line across the pole
        pole = (np.sign(p[1:]) != np.sign(p[:-1])) & (np.abs(p[1:]) > 1) & (np.abs(p[:-1]) > 1)
        alpha = np.insert(sweep.alpha, np.flatnonzero(pole) + 1, np.nan)
        p = np.insert(p, np.flatnonzero(pole) + 1, np.nan)
        ax_p.plot(alpha, p, ".-", label=f"p ({label})")
        ax_f.plot(sweep.alpha, sweep.frequencies_hz[:, i], ".-", label=label)
    for ax in (ax_p, ax_f):
        ax.axvline(sweep.critical_alpha, color="grey", lw=0.8, ls=":")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    ax_p.set_yscale("symlog", linthresh=1.0)
    ax_p.set_ylabel("p_i (y_i = L theta + p_i x)")
    ax_p.set_title(f"{name}: modes against Cg position (critical alpha {sweep.critical_alpha:.4f})")
    ax_f.set_ylabel("natural frequency (Hz)")
    ax_f.set_xlabel("alpha (Cg behind the front axle, / L)")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def _cmd_sweep_cg(args: argparse.Namespace) -> int:
    lo_hi = parse_number_list(args.alpha_range, "--alpha-range")
    if len(lo_hi) != 2 or not 0 < lo_hi[0] < lo_hi[1] < 1:
        raise InputError(
            f"--alpha-range must be LOW,HIGH with 0 < LOW < HIGH < 1, got {args.alpha_range!r}"
        )
    if args.points < 2:
        raise InputError(f"--points must be >= 2, got {args.points}")
    model = _load_model(args.vehicle)
    from rigctl.vehicle.sweep import sweep_cg

    sweep = sweep_cg(model.params, np.linspace(lo_hi[0], lo_hi[1], args.points))
    if args.output:
        _plot_sweep(args.output, sweep, model.params.name)
    if args.json:
        emit_json(
            {
                "vehicle": model.params.name,
                "critical_alpha": sweep.critical_alpha,
                "rows": sweep.rows(),
                "plot": args.output,
            }
        )
        return 0
    print(f"vehicle {model.params.name}: critical alpha (K_2 = 0) {sweep.critical_alpha:.4f}")
    print(f"{'alpha':>7} {'Cg (m)':>7} {'f1 (Hz)':>8} {'f2 (Hz)':>8} {'p (f1)':>11} {'p (f2)':>11}")
    for a, c, f, p in zip(
        sweep.alpha, sweep.cg_from_front_m, sweep.frequencies_hz, sweep.p, strict=True
    ):
        ps = ["-" if np.isnan(v) else f"{v:.4g}" for v in p]
        print(f"{a:>7.4f} {c:>7.3f} {f[0]:>8.4f} {f[1]:>8.4f} {ps[0]:>11} {ps[1]:>11}")
    if args.output:
        print(f"plot written to {args.output}")
    return 0


# -- estimate ----------------------------------------------------------------------------------


def _cmd_estimate(args: argparse.Namespace) -> int:
    from rigctl.vehicle.modaltest import (
        estimate_vehicle,
        load_modal_test,
        vehicle_config_from_estimate,
        vehicle_toml,
    )
    from rigctl.vehicle.model import PitchPlaneModel

    test = load_modal_test(args.modal_test)
    estimate = estimate_vehicle(test)
    config = vehicle_config_from_estimate(test, estimate)
    if args.output:
        text = vehicle_toml(
            config,
            header=(
                f"Vehicle parameters estimated by `rigctl model estimate` from {args.modal_test}\n"
                f"({estimate.method} method; see rigctl/vehicle/estimate.py)"
            ),
        )
        try:
            Path(args.output).write_text(text, encoding="utf-8")
        except OSError as exc:
            raise InputError(f"cannot write vehicle file {args.output}: {exc}") from None
    p: VehicleParameters = estimate.parameters
    modes = PitchPlaneModel(p).modes()
    if args.json:
        emit_json(
            {
                "method": estimate.method,
                "vehicle": config.model_dump(),
                "p": None if estimate.p is None else list(estimate.p),
                "K": list(estimate.stiffness_sums),
                "lambda_per_mode_s": list(estimate.lambda_per_mode_s),
                "error_gain": estimate.error_gain,
                "warnings": estimate.warnings,
                "model_frequencies_hz": modes.frequencies_hz.tolist(),
                "output": args.output,
            }
        )
        return 0
    print(f"{test.name}: {estimate.method} estimate")
    print(
        f"  mass {p.mass_kg:.6g} kg, L {p.wheelbase_m:.6g} m, alpha/beta/gamma "
        f"{p.alpha:.5f}/{p.beta:.5f}/{p.gamma:.5f}"
    )
    k = p.stiffness_per_mass
    print(
        f"  I_r {p.inertia_ratio:.4f}, k/m {k[0]:.3f}/{k[1]:.3f}/{k[2]:.3f} N/(kg m), "
        f"lambda {p.damping_lambda_s:.5f} s"
    )
    print(f"  model modes {modes.frequencies_hz[0]:.4f} Hz, {modes.frequencies_hz[1]:.4f} Hz")
    for w in estimate.warnings:
        print(f"  warning: {w}")
    if args.output:
        print(f"vehicle file written to {args.output}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``rigctl model ...``."""
    parser = subparsers.add_parser(
        "model",
        help="pitch-plane vehicle model: modes, transfer functions, estimation",
        description="The pitch-plane vehicle model of de Pont, Thakur & Costache: modes, "
        "road-to-shaker transfer functions, Cg sweeps, parameter estimation.",
    )
    sub = parser.add_subparsers(dest="model_command", metavar="MODEL_COMMAND", required=True)

    p = sub.add_parser("modes", help="natural frequencies, damping, mode shapes, p_i and K_i")
    p.add_argument("vehicle", metavar="VEHICLE.toml", help="vehicle parameter file")
    add_json_option(p)
    p.set_defaults(func=_cmd_modes)

    p = sub.add_parser("transfer", help="road-to-shaker transfer functions Y_F/X_F, Z_F/X_F")
    p.add_argument("vehicle", metavar="VEHICLE.toml", help="vehicle parameter file")
    p.add_argument(
        "--speed-kmh",
        required=True,
        metavar="V[,V...]",
        help="vehicle speed(s) in km/h, e.g. 85 or 85,55",
    )
    p.add_argument(
        "--freq",
        default=DEFAULT_FREQUENCIES,
        metavar="F1,F2,...",
        help="frequencies in Hz, or START:STOP:N for N log-spaced values "
        f"(default {DEFAULT_FREQUENCIES})",
    )
    p.add_argument(
        "--match",
        choices=MATCHES,
        default="x2x3",
        help="x2x3: independent shakers matching X_2 and X_3 (default); x1/x2/x3: "
        "one delayed excitation matching one deflection",
    )
    p.add_argument("--plot", metavar="out.png", help="write magnitude and phase plots")
    add_json_option(p)
    p.set_defaults(func=_cmd_transfer)

    p = sub.add_parser("sweep-cg", help="p_i and natural frequencies against the Cg position")
    p.add_argument("vehicle", metavar="VEHICLE.toml", help="vehicle parameter file")
    p.add_argument("-o", "--output", metavar="plot.png", help="write the plot (figures 2-3)")
    p.add_argument(
        "--alpha-range",
        default="0.3,0.8",
        metavar="LOW,HIGH",
        help="range of alpha (default 0.3,0.8)",
    )
    p.add_argument("--points", type=int, default=51, help="number of Cg positions (default 51)")
    add_json_option(p)
    p.set_defaults(func=_cmd_sweep_cg)

    p = sub.add_parser("estimate", help="vehicle parameters from axle loads and a modal test")
    p.add_argument(
        "modal_test",
        metavar="MODALTEST.toml",
        help="axle loads and measured modes (see config/modal-test-example.toml)",
    )
    p.add_argument("-o", "--output", metavar="VEHICLE.toml", help="write a vehicle file")
    add_json_option(p)
    p.set_defaults(func=_cmd_estimate)
