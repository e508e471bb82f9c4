"""Figures of identification and iteration (matplotlib, an optional extra).

Each function draws one figure of a test report and returns the matplotlib
``Figure`` (saved to ``path`` when given): the FRF (magnitude, phase,
coherence), target/response overlays, the error per iteration, the error
spectra, the drive and the error budget. matplotlib is imported lazily with the Agg backend;
:func:`require_matplotlib` raises a clear :class:`~rigctl.errors.InputError`
when it is missing (``pip install rigctl[plot]``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import InputError

if TYPE_CHECKING:
    from rigctl.dsp.frf import FrequencyResponse
    from rigctl.signals import TimeHistory

__all__ = [
    "plot_drive",
    "plot_error_budget",
    "plot_error_history",
    "plot_error_spectra",
    "plot_frf",
    "plot_overlay",
    "require_matplotlib",
]


def require_matplotlib() -> Any:
    """``matplotlib.pyplot`` with the non-interactive Agg backend.

    Raises
    ------
    InputError
        When matplotlib is not installed.
    """
    try:
        import matplotlib
    except ImportError:
        raise InputError(
            "plots need matplotlib, which is not installed: pip install 'rigctl[plot]'"
        ) from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path | None) -> Any:
    if path is not None:
        fig.savefig(path, dpi=90)
    return fig


def plot_frf(
    frf: FrequencyResponse,
    path: str | Path | None = None,
    *,
    outputs: Sequence[str] | None = None,
    band_hz: Sequence[float] | None = None,
) -> Any:
    """Magnitude, phase and coherence of an FRF: one column per drive, the
    chosen outputs overlaid (pass outputs of one unit, e.g. the LVDTs, so the
    magnitude axis means something).

    Parameters
    ----------
    outputs : sequence of str, optional
        Output channels to show (default: those named ``*_lvdt`` if any, else all).
    band_hz : (float, float), optional
        Excitation band (Hz): the axis spans it with a margin, and lines outside
        it, or without coherence, are not drawn (they carry no information).
    """
    plt = require_matplotlib()
    if outputs is None:
        lvdts = [n for n in frf.output_names if n.endswith("_lvdt")]
        outputs = lvdts or list(frf.output_names)
    sel = frf.select(outputs=list(outputs))
    f = sel.freq_hz
    if band_hz is None:
        band_hz = sel.settings.get("band_hz") or (max(f[1] if f.size > 1 else 0.1, 0.1), f[-1])
    lo, hi = float(band_hz[0]), float(band_hz[1])
    view = (f >= max(lo / 2, f[1] if f.size > 1 else 0.0)) & (f <= hi * 1.15)
    n_in = len(sel.input_names)
    fig, ax = plt.subplots(3, n_in, figsize=(5.2 * n_in, 8), sharex=True, squeeze=False)
    for i, inp in enumerate(sel.input_names):
        for o, out in enumerate(sel.output_names):
            h = sel.H[o, i]
            # H is set to 0 where nothing was excited; leave those lines out
            shown = view & (np.abs(h) > 0) & (sel.coherence[o] > 0)
            mag = np.where(shown, np.abs(h), np.nan)
            ph = np.where(shown, np.degrees(np.angle(h)), np.nan)
            ax[0, i].loglog(f, mag, label=out, lw=1)
            ax[1, i].semilogx(f, ph, label=out, lw=1)
            line = ax[2, i].semilogx(
                f, np.where(view, sel.coherence[o], np.nan), lw=1, ls="--", label=f"{out} multiple"
            )[0]
            if sel.ordinary_coherence is not None:
                ax[2, i].semilogx(
                    f,
                    np.where(view, sel.ordinary_coherence[o, i], np.nan),
                    lw=1,
                    color=line.get_color(),
                    label=f"{out} with {inp}",
                )
        ax[0, i].set_title(f"from {inp}")
        ax[1, i].set_ylim(-180, 180)
        ax[1, i].set_yticks([-180, -90, 0, 90, 180])
        ax[2, i].set_xlabel("frequency (Hz)")
        for a in ax[:, i]:
            a.axvspan(lo, hi, color="0.9", zorder=0)
            a.grid(True, which="both", alpha=0.3)
    ax[0, 0].set_ylabel("|H| (output unit per m of drive)")
    ax[1, 0].set_ylabel("phase (deg)")
    ax[2, 0].set_ylabel("coherence (dashed: multiple)")
    for a in ax[2]:
        a.set_ylim(0, 1.05)
        a.legend(fontsize=7)
    ax[0, 0].legend(fontsize=8)
    fig.suptitle(
        f"FRF {sel.estimator}, {sel.n_averages} averages; shaded: excitation band {lo:g}-{hi:g} Hz"
    )
    fig.tight_layout()
    return _save(fig, path)


def plot_overlay(
    target: TimeHistory, response: TimeHistory, path: str | Path | None = None, *, title: str = ""
) -> Any:
    """Target and response of each channel against time."""
    plt = require_matplotlib()
    n = target.n_channels
    fig, ax = plt.subplots(n, 1, figsize=(10, 2.6 * n), sharex=True, squeeze=False)
    t = target.time
    for j, name in enumerate(target.names):
        a = ax[j, 0]
        a.plot(t, target[name], lw=0.8, label="target")
        a.plot(t, response[name][: t.size], lw=0.8, alpha=0.8, label="response")
        a.set_ylabel(f"{name} ({target.channel(name).unit})")
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, loc="upper right")
    ax[-1, 0].set_xlabel("time (s)")
    if title:
        ax[0, 0].set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_error_history(
    history: Sequence[dict[str, Any]],
    path: str | Path | None = None,
    *,
    tolerance_pct: float | None = None,
    error_band_hz: Sequence[float] | None = None,
) -> Any:
    """RMS error (%) per channel against the iteration number: the judged
    figure (in the error band, solid) and the full-band one (dashed)."""
    plt = require_matplotlib()
    fig, ax = plt.subplots(figsize=(7, 4))
    ks = [h["iteration"] for h in history]
    band = "" if error_band_hz is None else f" {error_band_hz[0]:g}-{error_band_hz[1]:g} Hz"
    for ch in history[0]["rms_error_pct"] if history else []:
        line = ax.semilogy(
            ks, [h["rms_error_pct"][ch] for h in history], "o-", label=f"{ch}{band}"
        )[0]
        if all(ch in (h.get("rms_error_full_pct") or {}) for h in history):
            ax.semilogy(
                ks,
                [h["rms_error_full_pct"][ch] for h in history],
                "s--",
                ms=3,
                lw=0.8,
                color=line.get_color(),
                label=f"{ch} full band",
            )
    if tolerance_pct is not None:
        ax.axhline(tolerance_pct, color="k", ls="--", lw=0.8, label="tolerance")
    ax.set_xlabel("iteration")
    ax.set_ylabel("RMS error (%)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_error_spectra(
    target: TimeHistory,
    responses: Sequence[tuple[int, TimeHistory]],
    path: str | Path | None = None,
) -> Any:
    """PSD of the target and of the error of each iteration, per channel."""
    from rigctl.dsp.metrics import error_spectrum

    plt = require_matplotlib()
    n = target.n_channels
    fig, ax = plt.subplots(n, 1, figsize=(9, 3 * n), sharex=True, squeeze=False)
    seg = min(8192, target.n_samples)
    zero = np.zeros_like(target.samples)
    f, p_t = error_spectrum(target.samples, zero, target.sample_rate, segment_length=seg)
    m = (f > 0) & (f <= 60)
    for j in range(n):
        ax[j, 0].loglog(f[m], p_t[m, j], "k", lw=1.2, label="target")
    for k, resp in responses:
        r = resp.select(target.names).samples[: target.n_samples]
        _, p = error_spectrum(target.samples, r, target.sample_rate, segment_length=seg)
        for j in range(n):
            ax[j, 0].loglog(f[m], p[m, j], lw=0.8, label=f"error, iteration {k}")
    for j, name in enumerate(target.names):
        ax[j, 0].set_ylabel(f"{name} PSD")
        ax[j, 0].grid(True, which="both", alpha=0.3)
        ax[j, 0].legend(fontsize=7)
    ax[-1, 0].set_xlabel("frequency (Hz)")
    fig.tight_layout()
    return _save(fig, path)


def plot_drive(drive: TimeHistory, path: str | Path | None = None, *, title: str = "") -> Any:
    """The drive of each actuator against time (mm)."""
    plt = require_matplotlib()
    fig, ax = plt.subplots(figsize=(10, 3.2))
    for name in drive.names:
        ax.plot(drive.time, 1e3 * drive[name], lw=0.8, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("drive (mm)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


#: Colours of the budget's parts (below/above the band in greys: no update's).
_PART_COLOURS = {
    "below_band": "0.55",
    "above_band": "0.8",
    "repeatability": "tab:purple",
    "liftoff": "tab:orange",
    "clipping": "tab:red",
    "rest": "tab:blue",
}


def plot_error_budget(budget: dict[str, Any], path: str | Path | None = None) -> Any:
    """The error budget as one stacked bar per channel: each part's share of
    the squared RMS error (they add up; :mod:`rigctl.iteration.budget`),
    labelled with its RMS-equivalent % of the target.

    Parameters
    ----------
    budget : dict
        ``budget.json`` of a session (``iteration``, ``error_band_hz``,
        ``channels``).
    """
    from rigctl.iteration.budget import LABELS, PARTS

    plt = require_matplotlib()
    chans = list(budget["channels"])
    fig, ax = plt.subplots(figsize=(8, 1.2 + 0.9 * len(chans)))
    for i, ch in enumerate(chans):
        b = budget["channels"][ch]
        left = 0.0
        for part in PARTS:
            v = b["parts"][part]
            share = 100 * v["share"]
            ax.barh(
                i,
                share,
                left=left,
                color=_PART_COLOURS[part],
                label=LABELS[part] if i == 0 else None,
                edgecolor="white",
                lw=0.5,
            )
            if share >= 6:
                ax.text(
                    left + share / 2, i, f"{v['pct']:.2f}%", ha="center", va="center", fontsize=7
                )
            left += share
        ax.text(
            101,
            i,
            f"{b['rms_error_full_pct']:.2f}% full, {b['rms_error_pct']:.2f}% in band",
            va="center",
            fontsize=8,
        )
    ax.set_yticks(range(len(chans)), chans)
    ax.set_xlim(0, 135)
    ax.set_xticks([0, 25, 50, 75, 100])
    ax.set_xlabel("share of the squared RMS error (%); labels: RMS % of the target")
    lo, hi = budget["error_band_hz"]
    ax.set_title(f"error budget, iteration {budget['iteration']} (error band {lo:g}-{hi:g} Hz)")
    ax.legend(
        fontsize=7,
        ncol=3,
        loc="upper center",
        bbox_to_anchor=(0.4, -0.35 if len(chans) < 3 else -0.2),
    )
    fig.tight_layout()
    return _save(fig, path)
