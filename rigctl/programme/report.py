"""The report of a programme (``rigctl programme report``): the table a lab
hands over (DLC, peak and fourth-power force per axle for every road and
speed), DLC against speed per road class, the bounce tests with pass/fail,
and a side-by-side of two programmes. One self-contained HTML page, the
figures embedded as PNG (:func:`rigctl.assess.plots.write_html_page`)."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

from rigctl.errors import InputError
from rigctl.iteration.session import read_json
from rigctl.programme.state import STATE_FILE

__all__ = ["case_lines", "case_rows", "read_programme_dir", "write_report"]


def read_programme_dir(directory: str | Path) -> dict[str, Any]:
    """The state record of a programme directory.

    Raises
    ------
    InputError
        Not a programme directory.
    """
    d = Path(directory)
    if not (d / STATE_FILE).is_file():
        raise InputError(f"{d}: not a programme directory (no {STATE_FILE})")
    rec = read_json(d / STATE_FILE)
    if "steps" not in rec or "programme" not in rec:
        raise InputError(f"{d / STATE_FILE}: not a programme state file")
    return rec


def case_rows(steps: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per finished case and axle: the case and its axle's measures."""
    rows = []
    for sid, s in steps.items():
        r = s.get("result") or {}
        if s["kind"] != "case" or s["status"] != "done" or "assessment" not in r:
            continue
        for axle, m in r["assessment"]["axles"].items():
            rows.append(
                {
                    "case": sid,
                    "load": r["load"],
                    "road": r["road"],
                    "road_class": r["road_class"],
                    "speed_kmh": r["speed_kmh"],
                    "speed_table": r.get("speed_table"),
                    "converged": r["converged"],
                    "rms_error_pct": r["rms_error_pct"],
                    "axle": axle,
                    **{k: m[k] for k in ("static_n", "dlc", "peak", "p99", "fourth_power")},
                    "off_post_s": m["off_post_s"],
                }
            )
    return rows


def case_lines(steps: dict[str, dict[str, Any]]) -> list[str]:
    """The terminal's summary: a line per case and axle, a line per bounce test."""
    lines = [
        f"{'case':<34}{'axle':<8}{'DLC':>8}{'peak':>8}{'4th pow':>9}  iteration",
    ]
    for row in case_rows(steps):
        worst = max(row["rms_error_pct"].values(), default=float("nan"))
        conv = "converged" if row["converged"] else "NOT converged"
        lines.append(
            f"{row['case']:<34}{row['axle']:<8}{row['dlc']:>8.4f}{row['peak']:>8.3f}"
            f"{row['fourth_power']:>9.4f}  {conv} ({worst:.2f}%)"
        )
    for sid, s in steps.items():
        r = s.get("result") or {}
        if s["kind"] == "bounce" and s["status"] == "done":
            axles = ", ".join(
                f"{a} {v['frequency_hz']:.2f} Hz D {v['damping_annex']:.3f}"
                for a, v in r["axles"].items()
            )
            lines.append(f"{sid}: {axles}: {'PASS' if r['pass'] else 'FAIL'}")
        elif s["status"] not in ("done", "pending"):
            lines.append(f"{sid}: {s['status']}")
    return lines


def _td(v: Any, fmt: str = "{:.4f}") -> str:
    return f"<td>{'-' if v is None else fmt.format(v)}</td>"


def _speed_td(r: dict[str, Any]) -> str:
    if r.get("speed_table"):  # the road's own speed record: its mean over the road
        name = html.escape(Path(r["speed_table"]).name)
        return f"<td>{r['speed_kmh']:.1f} (mean of {name})</td>"
    return _td(r["speed_kmh"], "{:g}")


def _cases_table(rows: list[dict[str, Any]]) -> str:
    head = (
        "<tr><th>load</th><th>road</th><th>class</th><th>speed (km/h)</th><th>axle</th>"
        "<th>static (kN)</th><th>DLC</th><th>peak</th><th>p99</th><th>fourth power</th>"
        "<th>off post (s)</th><th>RMS error (%)</th></tr>"
    )
    body = "".join(
        f"<tr><td>{html.escape(r['load'])}</td><td>{html.escape(r['road'])}</td>"
        f"<td>{html.escape(r['road_class'])}</td>{_speed_td(r)}"
        f"<td>{html.escape(r['axle'])}</td>{_td(r['static_n'] / 1e3, '{:.2f}')}"
        f"{_td(r['dlc'])}{_td(r['peak'], '{:.3f}')}{_td(r['p99'], '{:.3f}')}"
        f"{_td(r['fourth_power'])}{_td(r['off_post_s'], '{:.3f}')}"
        f"<td class='{'pass' if r['converged'] else 'fail'}'>"
        f"{max(r['rms_error_pct'].values(), default=float('nan')):.2f}</td></tr>"
        for r in rows
    )
    return f"<table>{head}{body}</table>"


def _bounce_table(steps: dict[str, dict[str, Any]]) -> str:
    rows = []
    for sid, s in steps.items():
        r = s.get("result") or {}
        if s["kind"] != "bounce" or s["status"] != "done":
            continue
        for axle, a in r["axles"].items():
            verdicts = "".join(
                f"<td class='{'pass' if v else 'fail'}'>{k}: {'pass' if v else 'fail'}</td>"
                for k, v in a["pass"].items()
                if v is not None
            )
            rows.append(
                f"<tr><td>{html.escape(sid)}</td><td>{html.escape(axle)}</td>"
                f"{_td(a['frequency_hz'], '{:.3f}')}{_td(a['damping_annex'])}"
                f"{_td(a['damping_ratio'])}{_td(a['fit']['frequency_hz'], '{:.3f}')}"
                f"{_td(a['fit']['damping_ratio'])}{verdicts}</tr>"
            )
        ls = r["load_sharing"]
        rows.append(
            f"<tr><td>{html.escape(sid)}</td><td>load sharing</td><td colspan=5>"
            + ", ".join(f"{html.escape(a)} {v:.3f}" for a, v in ls["lsc"].items())
            + f"</td><td class='{'pass' if ls['pass'] else 'fail'}'>within 5 %: "
            f"{'pass' if ls['pass'] else 'fail'}</td></tr>"
        )
        rows.append(
            f"<tr><td>{html.escape(sid)}</td><td colspan=6>overall</td>"
            f"<td class='{'pass' if r['pass'] else 'fail'}'>{'PASS' if r['pass'] else 'FAIL'}"
            "</td></tr>"
        )
    if not rows:
        return "<p>no bounce test in this programme.</p>"
    head = (
        "<tr><th>test</th><th>axle</th><th>f Annex (Hz)</th><th>D Annex</th><th>zeta exact</th>"
        "<th>f fit (Hz)</th><th>zeta fit</th><th colspan=4>criteria</th></tr>"
    )
    return f"<table>{head}{''.join(rows)}</table>"


def _compare_table(a: list[dict[str, Any]], b: list[dict[str, Any]], names: tuple[str, str]) -> str:
    key = ("load", "road", "speed_kmh", "axle")
    other = {tuple(r[k] for k in key): r for r in b}
    rows = []
    for r in a:
        s = other.get(tuple(r[k] for k in key))
        if s is None:
            continue
        cells = "".join(
            _td(r[m]) + _td(s[m]) + _td(100 * (s[m] - r[m]) / r[m], "{:+.1f}")
            for m in ("dlc", "fourth_power")
        )
        rows.append(
            f"<tr><td>{html.escape(r['load'])}</td><td>{html.escape(r['road'])}</td>"
            f"{_td(r['speed_kmh'], '{:g}')}<td>{html.escape(r['axle'])}</td>{cells}</tr>"
        )
    if not rows:
        return "<p>the two programmes have no case in common (load, road, speed).</p>"
    na, nb = (html.escape(n) for n in names)
    head = (
        f"<tr><th>load</th><th>road</th><th>speed (km/h)</th><th>axle</th><th>DLC {na}</th>"
        f"<th>DLC {nb}</th><th>change (%)</th><th>fourth power {na}</th>"
        f"<th>fourth power {nb}</th><th>change (%)</th></tr>"
    )
    return f"<table>{head}{''.join(rows)}</table>"


def _dlc_figures(sets: list[tuple[str, list[dict[str, Any]]]]) -> dict[str, Any]:
    """One figure per road class: DLC against speed, a line per road, axle,
    load and programme."""
    from rigctl.assess.plots import pyplot

    plt = pyplot()
    classes = sorted({r["road_class"] for _, rows in sets for r in rows})
    figs = {}
    styles = ("-", "--")
    for cls in classes:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        for (name, rows), ls in zip(sets, styles, strict=False):
            lines: dict[tuple[str, str, str], list[tuple[float, float]]] = {}
            for r in rows:
                if r["road_class"] == cls:
                    lines.setdefault((r["load"], r["road"], r["axle"]), []).append(
                        (r["speed_kmh"], r["dlc"])
                    )
            for (load, road, axle), pts in sorted(lines.items()):
                pts.sort()
                label = f"{road} {axle} ({load})" + (f" [{name}]" if len(sets) > 1 else "")
                ax.plot(*zip(*pts, strict=True), ls=ls, marker="o", label=label)
        what = "profile files" if cls == "profile" else f"ISO 8608 class {cls}"
        ax.set_title(f"DLC against speed: {what}")
        ax.set_xlabel("speed (km/h)")
        ax.set_ylabel("dynamic load coefficient")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        figs[f"DLC against speed, {what}"] = fig
    return figs


def write_report(
    directory: str | Path, output: str | Path, *, compare: str | Path | None = None
) -> dict[str, Any]:
    """Write the HTML report of a programme directory (beside ``compare``'s).

    Returns
    -------
    dict
        ``output`` (the file), ``figures`` (their titles), ``cases`` (rows
        written), ``incomplete`` (steps not done).

    Raises
    ------
    InputError
        Not a programme directory, or one without a finished case.
    """
    from rigctl.assess.plots import pyplot, write_html_page

    rec = read_programme_dir(directory)
    rows = case_rows(rec["steps"])
    if not rows:
        raise InputError(f"{directory}: no finished case to report")
    sets = [(str(rec["name"]), rows)]
    body = [
        f"<p>programme <b>{html.escape(str(rec['name']))}</b> ({html.escape(str(directory))})"
        f": {html.escape(str(rec['programme'].get('description', '')))}</p>",
        "<h2>wheel forces per axle, every road and speed</h2>",
        "<p>DLC: standard deviation of the dynamic wheel force over the static load; peak "
        "and p99: wheel force over static; fourth power: (mean F<sup>4</sup>)<sup>1/4</sup> "
        "over static. RMS error: the iterated drive's worst channel (red: not converged).</p>",
        _cases_table(rows),
        "<h2>bounce tests (EU 96/53/EC Annex II, VSB 11)</h2>",
        _bounce_table(rec["steps"]),
    ]
    if compare is not None:
        other = read_programme_dir(compare)
        other_rows = case_rows(other["steps"])
        names = (str(rec["name"]), str(other["name"]))
        if names[0] == names[1]:
            names = (str(directory), str(compare))
        sets = [(names[0], rows), (names[1], other_rows)]
        body += [
            f"<h2>side by side: {html.escape(names[0])} and {html.escape(names[1])}</h2>",
            _compare_table(rows, other_rows, names),
            f"<h3>bounce tests of {html.escape(names[1])}</h3>",
            _bounce_table(other["steps"]),
        ]
    figs = _dlc_figures(sets)
    incomplete = [k for k, s in rec["steps"].items() if s["status"] != "done"]
    if incomplete:
        body.append("<p class='fail'>not finished: " + html.escape(", ".join(incomplete)) + "</p>")
    plt = pyplot()
    out = write_html_page(output, f"rigctl programme report: {rec['name']}", "".join(body), figs)
    for f in figs.values():
        plt.close(f)
    return {"output": str(out), "figures": list(figs), "cases": len(rows), "incomplete": incomplete}
