"""``rigctl report SESSION -o report.html``: a test report of an iteration session.

One self-contained HTML file (figures embedded as PNG, no external files)
or, with ``-o DIR/``, the PNG figures in a folder: target vs response of
the best iteration, the RMS error per iteration, the error spectra, the FRF
(magnitude, phase, coherence), the best drive and the error budget (a
stacked bar per channel: below/above the error band, repeatability,
lift-off samples, drive-limit clipping, rest), with a summary table per
iteration and channel (RMS error % in the error band and over the full band,
peak error %, correlation), the budget's table, the zeroing at rest and the
session's notices. Needs matplotlib (``rigctl[plot]``).
"""

from __future__ import annotations

import argparse
import base64
import html
import io
from pathlib import Path
from typing import Any

from rigctl.cli._common import add_json_option, emit_json
from rigctl.errors import InputError

__all__ = ["build_figures", "register", "run", "write_html"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report",
        help="write a test report (HTML or PNG files) of an iteration session",
        description="Make a report of an iteration session: target vs response, error per "
        "iteration, error spectra, FRF and coherence, the drive, a summary table.",
    )
    p.add_argument("session", metavar="SESSION", help="session directory of `rigctl iterate`")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="report.html|DIR/",
        help="an .html file, or a directory (ending in /) for PNG files",
    )
    add_json_option(p)
    p.set_defaults(func=run)


def _load(session: Path) -> dict[str, Any]:
    from rigctl.io.mcap import read_time_history
    from rigctl.iteration import session as ses
    from rigctl.iteration.identify import load_frf

    if not (session / ses.SESSION_FILE).exists():
        raise InputError(f"{session}: not an iteration session (no {ses.SESSION_FILE})")
    rec = ses.read_json(session / ses.SESSION_FILE)
    summary = (
        ses.read_json(session / ses.SUMMARY_FILE) if (session / ses.SUMMARY_FILE).exists() else {}
    )
    ks = ses.completed_iterations(session)
    if not ks:
        raise InputError(f"{session}: no completed iteration to report on")
    history = [ses.read_json(ses.iteration_dir(session, k) / ses.METRICS_FILE) for k in ks]
    target = read_time_history(session / ses.TARGET_FILE, "/target")
    best = summary.get("best_iteration") or min(
        ks, key=lambda k: history[k - 1]["worst_rms_error_pct"]
    )
    bdir = ses.iteration_dir(session, best)
    responses = [
        (k, read_time_history(ses.iteration_dir(session, k) / ses.RESPONSE_FILE, "/response"))
        for k in sorted({ks[0], best, ks[-1]})
    ]
    frf = load_frf(session / ses.FRF_FILE) if (session / ses.FRF_FILE).exists() else None
    from rigctl.io.mcap import list_topics
    from rigctl.iteration.outcome import BUDGET_FILE

    budget = ses.read_json(session / BUDGET_FILE) if (session / BUDGET_FILE).exists() else None
    model_drive = (
        read_time_history(session / ses.TARGET_FILE, "/drive")
        if "/drive" in list_topics(session / ses.TARGET_FILE)
        else None
    )
    assessed = _assess(session, best)
    return {
        "budget": budget, "model_drive": model_drive, "assessment": assessed,
        "record": rec, "summary": summary, "history": history, "target": target, "best": best,
        "best_drive": read_time_history(bdir / ses.DRIVE_FILE, "/drive"),
        "best_response": read_time_history(bdir / ses.RESPONSE_FILE, "/response"),
        "responses": responses, "frf": frf,
    }  # fmt: skip


def _assess(session: Path, best: int) -> tuple[Any, Any] | str:
    """(wheel forces, assessment) of the best iteration, or why there are none."""
    from rigctl.cli._assess_input import load_session_run
    from rigctl.cli.assess import assess_input

    try:
        return assess_input(load_session_run(session, best))
    except InputError as exc:  # a rig without load cells: the report goes on without
        return str(exc)


def drive_comparison(model: Any, iterated: Any) -> dict[str, dict[str, float]]:
    """Per post: RMS of the model-based and the iterated drive (m), the RMS of
    their difference over the iterated drive's RMS (%), their correlation,
    and the lag (s) of the largest cross-correlation (iterated later: > 0)."""
    import numpy as np

    out = {}
    for name in iterated.names:
        if name not in model.names:
            continue
        n = min(model.n_samples, iterated.n_samples)
        a, b = model[name][:n], iterated[name][:n]
        rms_b = float(np.sqrt(np.mean(b**2)))
        xc = np.correlate(b - b.mean(), a - a.mean(), mode="full")
        lag = (int(np.argmax(xc)) - (n - 1)) / iterated.sample_rate
        out[name] = {
            "model_rms_m": float(np.sqrt(np.mean(a**2))), "iterated_rms_m": rms_b,
            "difference_pct": float(100 * np.sqrt(np.mean((a - b) ** 2)) / rms_b)
            if rms_b > 0 else float("nan"),
            "correlation": float(np.corrcoef(a, b)[0, 1]), "lag_s": lag,
        }  # fmt: skip
    return out


def build_figures(data: dict[str, Any]) -> dict[str, Any]:
    """Name -> matplotlib Figure for every figure of the report."""
    from rigctl.iteration import plots

    t = data["target"]
    settings = data["record"]["settings"]
    tol = settings["tolerance_pct"]
    figs = {
        "overlay": plots.plot_overlay(
            t, data["best_response"], title=f"target vs response, iteration {data['best']}"
        ),
        "error-history": plots.plot_error_history(
            data["history"], tolerance_pct=tol, error_band_hz=_error_band(settings)
        ),
        "error-spectra": plots.plot_error_spectra(t, data["responses"]),
        "drive": plots.plot_drive(data["best_drive"], title=f"drive, iteration {data['best']}"),
    }
    if data["frf"] is not None:
        figs["frf"] = plots.plot_frf(
            data["frf"], outputs=list(t.names), band_hz=data["record"]["settings"]["band_hz"]
        )
    if data.get("budget"):
        figs["error-budget"] = plots.plot_error_budget(data["budget"])
    from rigctl.assess import plots as aplots

    if not isinstance(data["assessment"], str):
        forces, assessment = data["assessment"]
        figs["wheel-forces"] = aplots.plot_wheel_forces(
            forces, title=f"wheel forces, iteration {data['best']}"
        )
        figs["force-spectra"] = aplots.plot_force_spectra(assessment)
    if data["model_drive"] is not None:
        figs["model-vs-iterated-drive"] = aplots.plot_drive_comparison(
            data["model_drive"],
            data["best_drive"],
            title=f"model-based drive (EQ 24) vs iterated drive, iteration {data['best']}",
        )
    return figs


def _error_band(settings: dict[str, Any]) -> list[float]:
    return list(settings.get("error_band_hz") or settings["band_hz"])


def _table_html(history: list[dict[str, Any]], best: int) -> str:
    chans = list(history[0]["rms_error_pct"])
    head = "".join(
        f"<th>{html.escape(c)} RMS %</th><th>full %</th><th>peak %</th><th>corr</th>" for c in chans
    )
    rows = []
    for h in history:
        full = h.get("rms_error_full_pct") or {}
        cells = "".join(
            f"<td>{h['rms_error_pct'][c]:.2f}</td>"
            + (f"<td>{full[c]:.2f}</td>" if c in full else "<td>-</td>")
            + f"<td>{h['peak_error_pct'][c]:.1f}</td><td>{h['correlation'][c]:.4f}</td>"
            for c in chans
        )
        mark = ' class="best"' if h["iteration"] == best else ""
        rows.append(f"<tr{mark}><td>{h['iteration']}</td><td>{h['gain']:.3g}</td>{cells}</tr>")
    return f"<table><tr><th>iteration</th><th>gain</th>{head}</tr>" + "".join(rows) + "</table>"


def _budget_html(budget: dict[str, Any] | None) -> str:
    """The error budget as a table: RMS % of the target (share of the squared error)."""
    from rigctl.iteration.budget import LABELS, PARTS

    if not budget:
        return "<p>no error budget (the session did not finish)</p>"
    head = "".join(f"<th>{html.escape(LABELS[p])}</th>" for p in PARTS)
    rows = []
    for ch, b in budget["channels"].items():
        cells = "".join(
            "<td>not measured</td>"
            if p == "repeatability" and not b["repeat_measured"]
            else f"<td>{b['parts'][p]['pct']:.2f} ({100 * b['parts'][p]['share']:.0f}%)</td>"
            for p in PARTS
        )
        rows.append(
            f"<tr><td>{html.escape(ch)}</td><td>{b['rms_error_full_pct']:.2f}</td>"
            f"<td>{b['rms_error_pct']:.2f}</td>{cells}</tr>"
        )
    lo, hi = budget["error_band_hz"]
    return (
        f"<p>Iteration {budget['iteration']}; RMS error as % of the target's RMS (share of "
        f"the squared error); error band {lo:g}-{hi:g} Hz. The parts' squares add up to the "
        f"full band's.</p><table><tr><th>channel</th><th>full %</th><th>in band %</th>"
        f"{head}</tr>" + "".join(rows) + "</table>"
    )


def _zero_html(record: dict[str, Any]) -> str:
    zero = record.get("zero")
    if not zero:
        return "<p>not zeroed at rest</p>"
    rows = "".join(
        f"<tr><td>{html.escape(n)}</td><td>{c['mean']:.6g}</td><td>{c['noise_std']:.3g}</td>"
        f"<td>{c['drift']:.3g}</td><td>{html.escape(c['unit'])}</td></tr>"
        for n, c in zero["channels"].items()
    )
    return (
        f"<p>Held at rest for {zero['duration_s']:g} s before the first motion; LVDT means "
        f"are subtracted from the responses (deflections from ride height), load means are "
        f"the static wheel loads.</p><table><tr><th>channel</th><th>mean</th><th>noise "
        f"std</th><th>drift</th><th>unit</th></tr>{rows}</table>"
    )


def write_html(path: Path, data: dict[str, Any], figs: dict[str, Any]) -> None:
    """Write the self-contained HTML report."""
    rec, summary = data["record"], data["summary"]
    imgs = []
    for name, fig in figs.items():
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=90)
        b64 = base64.b64encode(buf.getvalue()).decode("ascii")
        imgs.append(
            f'<h2>{html.escape(name)}</h2><img alt="{name}" src="data:image/png;base64,{b64}">'
        )
    notices = "".join(
        f"<li>{html.escape(n)}</li>" for h in data["history"] for n in h.get("notices", [])
    )
    s = rec["settings"]
    band = _error_band(s)

    def esc(v: object) -> str:
        return html.escape(str(v))

    status = "converged" if summary.get("converged") else "not converged"
    from rigctl.assess.plots import measures_table_html

    if isinstance(data["assessment"], str):
        measures = f"<p>no wheel forces: {esc(data['assessment'])}</p>"
    else:
        a = data["assessment"][1]
        measures = (
            f"<p>best iteration; static loads "
            f"{'measured at rest' if a.static_source == 'rest' else 'the run means'}; "
            f"platen masses {esc(a.platen_kg)} kg.</p>" + measures_table_html(a)
        )
    if data["model_drive"] is not None:
        rows = "".join(
            f"<tr><td>{esc(n)}</td><td>{1e3 * c['model_rms_m']:.2f}</td>"
            f"<td>{1e3 * c['iterated_rms_m']:.2f}</td><td>{c['difference_pct']:.1f}</td>"
            f"<td>{c['correlation']:.3f}</td><td>{1e3 * c['lag_s']:.0f}</td></tr>"
            for n, c in drive_comparison(data["model_drive"], data["best_drive"]).items()
        )
        measures += (
            "<h2>model-based drive (EQ 24) vs iterated drive</h2><table><tr>"
            "<th>post</th><th>model RMS (mm)</th><th>iterated RMS (mm)</th>"
            "<th>difference RMS %</th><th>correlation</th><th>lag (ms)</th></tr>"
            f"{rows}</table>"
        )
    body = f"""<!DOCTYPE html><html><head><meta charset="utf-8">
<title>rigctl iteration report</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}
table{{border-collapse:collapse}}td,th{{border:1px solid #999;padding:2px 6px;text-align:right}}
tr.best{{background:#dfd}}img{{max-width:100%}}</style></head><body>
<h1>Drive iteration report</h1>
<p>Session <code>{esc(summary.get("session", ""))}</code>, rig <b>{esc(rec["rig"]["name"])}</b>,
target <code>{esc(rec["target_source"])}</code> (sha256 {esc(rec["target_sha256"])[:16]}...),
created {esc(rec["created"])}.</p>
<p><b>{status}</b> after {len(data["history"])} iterations; best iteration {data["best"]};
tolerance {s["tolerance_pct"]:g}% RMS in the error band {band[0]:g}-{band[1]:g} Hz, update
{esc(s["update"])}, gain {s["gain"]:g}, correction band {s["band_hz"][0]:g}-{s["band_hz"][1]:g} Hz,
initial drive {esc(s["initial_drive"])}.</p>
{_table_html(data["history"], data["best"])}
<h2>error budget</h2>{_budget_html(data.get("budget"))}
<h2>zeroing at rest</h2>{_zero_html(rec)}
<h2>notices</h2><ul>{notices or "<li>none</li>"}</ul>
<h2>road friendliness (wheel forces)</h2>
{measures}
{"".join(imgs)}
</body></html>
"""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(body)


def run(args: argparse.Namespace) -> int:
    from rigctl.iteration.plots import require_matplotlib

    plt = require_matplotlib()
    session = Path(args.session)
    out = str(args.output)
    as_dir = out.endswith(("/", "\\")) or Path(out).is_dir()
    if not as_dir and not out.lower().endswith((".html", ".htm")):
        raise InputError(f"-o {out}: give a file ending in .html, or a directory ending in /")
    data = _load(session)
    figs = build_figures(data)
    written: list[str] = []
    if as_dir:
        d = Path(out)
        d.mkdir(parents=True, exist_ok=True)
        for name, fig in figs.items():
            p = d / f"{name}.png"
            fig.savefig(p, dpi=90)
            written.append(str(p))
    else:
        write_html(Path(out), data, figs)
        written.append(out)
    for fig in figs.values():
        plt.close(fig)
    if args.json:
        assessed = data["assessment"]
        emit_json(
            {
                "session": str(session),
                "files": written,
                "figures": list(figs),
                "best_iteration": data["best"],
                "iterations": len(data["history"]),
                "road_friendliness": (None if isinstance(assessed, str) else assessed[1].to_dict()),
                "drive_comparison": (
                    None
                    if data["model_drive"] is None
                    else drive_comparison(data["model_drive"], data["best_drive"])
                ),
            }
        )
    else:
        print("wrote " + ", ".join(written))
    return 0
