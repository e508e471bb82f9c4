"""Figures and the self-contained HTML page of ``rigctl assess`` and
``rigctl test bounce`` (matplotlib, the optional extra ``rigctl[plot]``,
imported lazily with the Agg backend)."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import InputError

if TYPE_CHECKING:
    from collections.abc import Sequence

    from rigctl.assess.decay import DecayAnalysis
    from rigctl.assess.measures import ForceAssessment
    from rigctl.assess.wheelforce import WheelForces
    from rigctl.signals import TimeHistory

__all__ = [
    "measures_table_html",
    "plot_decay",
    "plot_drive_comparison",
    "plot_force_spectra",
    "plot_wheel_forces",
    "pyplot",
    "write_html_page",
]


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend.

    Raises
    ------
    InputError
        When matplotlib is not installed.
    """
    try:
        import matplotlib
    except ImportError:
        raise InputError(
            "reports need matplotlib, which is not installed: pip install 'rigctl[plot]'"
        ) from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_wheel_forces(forces: WheelForces, *, title: str = "") -> Any:
    """Wheel force over static load of each axle against time."""
    plt = pyplot()
    n = len(forces.axles)
    fig, ax = plt.subplots(n, 1, figsize=(10, 2.6 * n), sharex=True, squeeze=False)
    t = np.arange(forces.force_n.shape[0]) / forces.sample_rate
    for j, name in enumerate(forces.axles):
        a = ax[j, 0]
        a.plot(t, forces.force_n[:, j] / forces.static_n[j], lw=0.6)
        a.axhline(1.0, color="k", lw=0.6)
        a.axhline(0.0, color="r", lw=0.6, ls="--")
        a.set_ylabel(f"{name}: F / F_static")
        a.grid(True, alpha=0.3)
    ax[-1, 0].set_xlabel("time (s)")
    if title:
        ax[0, 0].set_title(title)
    fig.tight_layout()
    return fig


def plot_force_spectra(assessment: ForceAssessment) -> Any:
    """PSD of each axle's dynamic wheel force, the body and wheel-hop peaks marked."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    f = assessment.freq_hz
    m = (f > 0) & (f <= 40.0)
    for j, a in enumerate(assessment.axles):
        line = ax.semilogy(f[m], assessment.psd_n2_hz[m, j], lw=1, label=a.axle)[0]
        for hz, what in ((a.body_peak_hz, "body"), (a.wheel_hop_peak_hz, "wheel hop")):
            if hz is not None:
                k = int(np.argmin(np.abs(f - hz)))
                ax.plot(f[k], assessment.psd_n2_hz[k, j], "o", color=line.get_color())
                ax.annotate(
                    f"{a.axle} {what} {hz:.2f} Hz",
                    (f[k], assessment.psd_n2_hz[k, j]),
                    textcoords="offset points",
                    xytext=(5, 5 + 10 * j),
                    fontsize=7,
                )
    for band in (assessment.body_band_hz, assessment.wheel_hop_band_hz):
        ax.axvspan(*band, color="0.93", zorder=0)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("dynamic wheel force PSD (N^2/Hz)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_drive_comparison(model: TimeHistory, iterated: TimeHistory, *, title: str = "") -> Any:
    """The model-based drive (EQ 24) and the iterated drive per post (the
    paper's figures 8 and 9: rear, then middle)."""
    plt = pyplot()
    names = [n for n in iterated.names if n in model.names]
    names.sort(key=lambda n: 0 if "rear" in n else 1)
    fig, ax = plt.subplots(
        len(names), 1, figsize=(10, 2.8 * len(names)), sharex=True, squeeze=False
    )
    for j, name in enumerate(names):
        a = ax[j, 0]
        a.plot(model.time - model.start_time, 1e3 * model[name], lw=0.8, label="model (EQ 24)")
        a.plot(
            iterated.time - iterated.start_time,
            1e3 * iterated[name],
            lw=0.8,
            alpha=0.8,
            label="iterated",
        )
        a.set_ylabel(f"{name} (mm)")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="upper right")
    ax[-1, 0].set_xlabel("time (s)")
    if title:
        ax[0, 0].set_title(title)
    fig.tight_layout()
    return fig


def plot_decay(analyses: Sequence[tuple[str, DecayAnalysis]], *, title: str = "") -> Any:
    """Free decays with the fitted damped oscillation and the Annex's cycles marked."""
    plt = pyplot()
    n = len(analyses)
    fig, ax = plt.subplots(n, 1, figsize=(10, 2.8 * n), squeeze=False)
    for j, (label, d) in enumerate(analyses):
        a = ax[j, 0]
        t = np.arange(d.signal.size) / d.sample_rate
        a.plot(t, 1e3 * d.signal, lw=0.8, label="measured")
        a.plot(t, 1e3 * d.fitted, lw=0.8, ls="--", label="fit")
        pk = np.asarray(d.annex.peak_index, dtype=int)
        if pk.size:
            a.plot(t[pk], 1e3 * d.signal[pk], "v", label="peaks used (Annex)")
        zc = np.asarray(d.annex.crossing_times_s)
        if zc.size:
            a.plot(zc, np.zeros_like(zc), "|", color="k", ms=10, label="crossings (cycles timed)")
        a.set_ylabel(f"{label} (mm)")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="upper right")
    ax[-1, 0].set_xlabel("time from the end of the drop (s)")
    if title:
        ax[0, 0].set_title(title)
    fig.tight_layout()
    return fig


def measures_table_html(assessment: ForceAssessment) -> str:
    """The per-axle measures as an HTML table."""
    rows = [
        ("static load (kN)", lambda a: f"{a.static_n / 1e3:.2f}"),
        ("DLC", lambda a: f"{a.dlc:.4f}"),
        ("peak F / F_static", lambda a: f"{a.peak:.3f}"),
        ("95th percentile", lambda a: f"{a.p95:.3f}"),
        ("99th percentile", lambda a: f"{a.p99:.3f}"),
        ("fourth-power force / F_static", lambda a: f"{a.fourth_power:.4f}"),
        (
            "load-sharing coefficient (mean)",
            lambda a: "-" if a.lsc_mean is None else f"{a.lsc_mean:.4f}",
        ),
        (
            "load-sharing coefficient (dynamic)",
            lambda a: "-" if a.lsc_dynamic is None else f"{a.lsc_dynamic:.4f}",
        ),
        ("body peak (Hz)", lambda a: "-" if a.body_peak_hz is None else f"{a.body_peak_hz:.2f}"),
        (
            "wheel-hop peak (Hz)",
            lambda a: "-" if a.wheel_hop_peak_hz is None else f"{a.wheel_hop_peak_hz:.2f}",
        ),
        ("time off the post (s)", lambda a: f"{a.off_post_s:.3f}"),
    ]
    head = "".join(f"<th>{html.escape(a.axle)}</th>" for a in assessment.axles)
    body = "".join(
        f"<tr><td style='text-align:left'>{html.escape(label)}</td>"
        + "".join(f"<td>{fmt(a)}</td>" for a in assessment.axles)
        + "</tr>"
        for label, fmt in rows
    )
    return f"<table><tr><th>measure</th>{head}</tr>{body}</table>"


def figure_img_html(name: str, fig: Any) -> str:
    """One figure as an ``<img>`` with the PNG embedded."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    b64 = base64.b64encode(buf.getvalue()).decode("ascii")
    return (
        f'<h2>{html.escape(name)}</h2><img alt="{html.escape(name)}" '
        f'src="data:image/png;base64,{b64}">'
    )


def write_html_page(path: str | Path, title: str, body_html: str, figures: dict[str, Any]) -> Path:
    """Write a self-contained HTML page: ``body_html`` then every figure (PNG inline)."""
    imgs = "".join(figure_img_html(n, f) for n, f in figures.items())
    page = f"""<!DOCTYPE html><html><head><meta charset="utf-8">
<title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}
table{{border-collapse:collapse;margin:8px 0}}td,th{{border:1px solid #999;padding:2px 6px;
text-align:right}}.fail{{background:#fdd}}.pass{{background:#dfd}}img{{max-width:100%}}</style>
</head><body><h1>{html.escape(title)}</h1>
{body_html}
{imgs}
</body></html>
"""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(page)
    return p
