"""``rigctl test bounce``: the bounce test of EU Directive 96/53/EC Annex II
(and VSB 11) on the rig (:mod:`rigctl.assess.bounce`).

Moves the rig: both posts rise slowly, drop 80 mm as fast as the limits
allow and rest while the free decay is recorded, ``--repeats`` times. Exit
0 when every criterion passes, 1 when one fails or the rig tripped, 2 on
bad input (a decay too short for two peaks, a missing channel, a bad
baseline).
"""

from __future__ import annotations

import argparse
import html
import json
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
from rigctl.errors import InputError

__all__ = ["register", "run_bounce"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "test",
        help="standard tests on the rig (bounce)",
        description="Standard tests run on the rig.",
    )
    sub = p.add_subparsers(dest="test", metavar="TEST", required=True)
    b = sub.add_parser(
        "bounce",
        help="the bounce test of EU 96/53/EC Annex II (frequency, damping of the free decay)",
        description="Drop both posts 80 mm (or as far as the stroke allows) as fast as the "
        "limits allow, record the free decay of the suspension above the middle and rear "
        "axles, and judge it by the Annex's method (frequency <= 2.0 Hz, mean damping D > "
        "0.20; dampers disabled: D <= 50 % of the damped run's) and VSB 11 (load sharing "
        "within 5 %, friction <= 50 % of the damping). Exit 0 pass, 1 fail or trip, 2 bad "
        "input.",
    )
    b.add_argument("--repeats", type=int, default=3, help="drops (default 3)")
    b.add_argument(
        "--settle-s",
        type=float,
        default=12.0,
        help="rest after each drop: the decay recorded (s, default 12)",
    )
    b.add_argument(
        "--drop-mm",
        type=float,
        default=80.0,
        help="height to drop (mm, default 80; less if the stroke is shorter)",
    )
    b.add_argument(
        "--dampers-disabled",
        action="store_true",
        help="the dampers are disconnected for this run (the operator says so)",
    )
    b.add_argument(
        "--baseline",
        metavar="BOUNCE.json",
        help="the --json result of the damped run: the dampers-disabled ratio",
    )
    b.add_argument(
        "--channels",
        metavar="AXLE=CHANNEL,...",
        help="suspension-deflection channel above each axle (default <axle>_lvdt)",
    )
    b.add_argument(
        "-o",
        "--output",
        metavar="report.html",
        help="write a self-contained HTML report (needs rigctl[plot])",
    )
    b.add_argument("--record", metavar="RUN.mcap", help="record the run to MCAP")
    b.add_argument("--no-monitor", action="store_true", help="do not publish live data over Zenoh")
    clock = b.add_mutually_exclusive_group()
    add_clock_options(clock)
    add_config_option(b)
    add_json_option(b)
    b.set_defaults(func=run_bounce, clock=None)


def _channels(text: str | None) -> dict[str, str] | None:
    if not text:
        return None
    out = {}
    for item in text.split(","):
        axle, sep, ch = item.partition("=")
        if not sep or not axle.strip() or not ch.strip():
            raise InputError(f"--channels: expected AXLE=CHANNEL, got {item!r}")
        out[axle.strip()] = ch.strip()
    return out


def _baseline(path: str | None) -> dict[str, float] | None:
    if path is None:
        return None
    p = Path(path)
    try:
        obj = json.loads(p.read_text())
        base = {a: float(s["damping_annex"]) for a, s in obj["axles"].items()}
    except FileNotFoundError:
        raise InputError(f"--baseline {p}: no such file") from None
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(
            f"--baseline {p}: not a `rigctl test bounce --json` result ({exc})"
        ) from None
    if obj.get("dampers_disabled"):
        raise InputError(
            f"--baseline {p}: that run had its dampers disabled; the baseline is the damped run"
        )
    if not all(v > 0 for v in base.values()):
        raise InputError(f"--baseline {p}: damping must be > 0, got {base}")
    return base


def _lines(d: dict[str, Any]) -> list[str]:
    lines = [
        f"bounce test: {d['repeats']} drops of {1e3 * d['drop_m']:.0f} mm in "
        f"{1e3 * d['drop_s']:.0f} ms" + (", dampers disabled" if d["dampers_disabled"] else "")
    ]
    for axle, s in d["axles"].items():
        verdict = ", ".join(
            f"{k} {'PASS' if v else 'FAIL'}" for k, v in s["pass"].items() if v is not None
        )
        ratio = (
            ""
            if s["dampers_disabled_ratio"] is None
            else f", ratio to the damped run {s['dampers_disabled_ratio']:.3f}"
        )
        fric = "-" if s["friction_fraction"] is None else f"{s['friction_fraction']:.2f}"
        lines.append(
            f"{axle} ({s['channel']}): {s['frequency_hz']:.3f} +/- {s['frequency_hz_std']:.3f} Hz,"
            f" D (Annex) {s['damping_annex']:.4f} +/- {s['damping_annex_std']:.4f}, zeta (exact) "
            f"{s['damping_ratio']:.4f}; fit {s['fit']['frequency_hz']:.3f} Hz, zeta "
            f"{s['fit']['damping_ratio']:.4f}; friction share {fric}{ratio}: {verdict}"
        )
    ls = d["load_sharing"]
    lines.append(
        "load sharing at rest: "
        + ", ".join(f"{a} {v:.3f}" for a, v in ls["lsc"].items())
        + f" ({'PASS' if ls['pass'] else 'FAIL'}, within 5 %)"
    )
    lines += [f"note: {n}" for n in d["notes"]]
    if d["tripped"]:
        lines.append(f"TRIPPED: {d['trip']}")
    lines.append("PASS" if d["pass"] else "FAIL")
    return lines


def _report(path: str, result, d: dict[str, Any]) -> str:
    from rigctl.assess import plots

    plt = plots.pyplot()
    figs = {
        f"decay {axle}": plots.plot_decay(
            [(f"{axle} drop {k + 1}", a) for k, a in enumerate(an)],
            title=f"{axle}: free decays ({result.channels[axle]}), fitted oscillation dashed",
        )
        for axle, an in result.analyses.items()
    }
    rows = []
    for axle, s in d["axles"].items():
        for k, r in enumerate(s["repeats"]):
            rows.append(
                f"<tr><td>{html.escape(axle)}</td><td>{k + 1}</td>"
                f"<td>{r['frequency_hz']:.4f}</td><td>{r['damping_annex']:.4f}</td>"
                f"<td>{r['damping_ratio']:.4f}</td><td>{r['fit']['frequency_hz']:.4f}</td>"
                f"<td>{r['fit']['damping_ratio']:.4f}</td><td>{r['cycles']:g}</td>"
                f"<td>{r['peaks']}</td></tr>"
            )
    crit = "".join(
        f"<tr><td>{html.escape(axle)}</td>"
        + "".join(
            f"<td class='{'pass' if v else 'fail'}'>{k}: {'pass' if v else 'fail'}</td>"
            for k, v in s["pass"].items()
            if v is not None
        )
        + "</tr>"
        for axle, s in d["axles"].items()
    )
    body = (
        "<pre>" + html.escape("\n".join(_lines(d))) + "</pre>"
        "<h2>per drop</h2><table><tr><th>axle</th><th>drop</th><th>f Annex (Hz)</th>"
        "<th>D Annex</th><th>zeta exact</th><th>f fit (Hz)</th><th>zeta fit</th>"
        "<th>cycles</th><th>peaks</th></tr>" + "".join(rows) + "</table>"
        "<h2>criteria</h2><table>" + crit + "</table>"
    )
    out = str(plots.write_html_page(path, "rigctl bounce test (96/53/EC Annex II)", body, figs))
    for f in figs.values():
        plt.close(f)
    return out


def run_bounce(args: argparse.Namespace) -> int:
    from rigctl.assess.bounce import decay_channels, run_bounce_test
    from rigctl.assess.bouncedrive import bounce_drive
    from rigctl.cli.progress import ProgressDisplay
    from rigctl.monitoring.attach import open_monitor
    from rigctl.runtime.play import preflight
    from rigctl.runtime.safety import Supervisor

    if args.output is not None and not str(args.output).lower().endswith((".html", ".htm")):
        raise InputError(f"-o {args.output}: give a file ending in .html")
    rig = load_config(args)
    channels = _channels(args.channels)
    baseline = _baseline(args.baseline)
    if baseline is not None and not args.dampers_disabled:
        raise InputError("--baseline is the damped run's result, for a --dampers-disabled run")
    # everything that can be refused is refused before anything moves
    decay_channels(rig, channels)
    preflight(
        rig,
        bounce_drive(
            rig, repeats=args.repeats, drop_m=args.drop_mm / 1e3, settle_s=args.settle_s
        ).drive,
    )
    progress = ProgressDisplay(sys.stdout) if not args.json and sys.stdout.isatty() else None
    supervisor = Supervisor(rig)
    with open_monitor(
        rig, enabled=not args.no_monitor, activity="test bounce", supervisor=supervisor
    ) as monitor:
        if monitor.error:
            print(f"rigctl test: WARNING: {monitor.error}", file=sys.stderr)
        result = run_bounce_test(
            rig,
            repeats=args.repeats,
            dampers_disabled=args.dampers_disabled,
            baseline_damping=baseline,
            channels=channels,
            drop_m=args.drop_mm / 1e3,
            settle_s=args.settle_s,
            play_options={
                "clock": args.clock,
                "output": args.record,
                "progress": progress,
                "consumers": monitor.consumers,
                "supervisor": supervisor,
            },
        )
    d = result.to_dict()
    if args.output is not None:
        d["output"] = _report(args.output, result, d)
    if args.json:
        emit_json(d)
    else:
        print("\n".join(_lines(d)))
        if args.output is not None:
            print(f"wrote {d['output']}")
    return 0 if d["pass"] else 1
