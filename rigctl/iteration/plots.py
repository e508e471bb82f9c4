"""Figures of identification and iteration (matplotlib, an optional extra).

Each function draws one figure of a test report and returns the matplotlib
``Figure`` (saved to ``path`` when given): the FRF (magnitude, phase,
coherence), target/response overlays, the error per iteration, the error
spectra and the drive. matplotlib is imported lazily with the Agg backend;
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


def plot_frf(frf: FrequencyResponse, path: str | Path | None = None, *,
             outputs: Sequence[str] | None = None, band_hz: Sequence[float] | None = None) -> Any:
    """Magnitude (log), phase (deg) and multiple coherence of an FRF."""
    plt = require_matplotlib()
    sel = frf.select(outputs=list(outputs)) if outputs else frf
    f = sel.freq_hz
    lo = band_hz[0] / 2 if band_hz else max(f[1] if f.size > 1 else 0.1, 0.1)
    hi = band_hz[1] * 2 if band_hz else f[-1]
    m = (f >= lo) & (f <= hi)
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for o, out in enumerate(sel.output_names):
        for i, inp in enumerate(sel.input_names):
            label = f"{out} / {inp}"
            ax[0].loglog(f[m], np.abs(sel.H[o, i, m]), label=label)
            ax[1].semilogx(f[m], np.degrees(np.angle(sel.H[o, i, m])), label=label)
        ax[2].semilogx(f[m], sel.coherence[o, m], label=out)
    ax[0].set_ylabel("|H|")
    ax[1].set_ylabel("phase (deg)")
    ax[2].set_ylabel("multiple coherence")
    ax[2].set_ylim(0, 1.05)
    ax[2].set_xlabel("frequency (Hz)")
    ax[0].set_title(f"FRF ({sel.estimator}, {sel.n_averages} averages)")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    ax[0].legend(fontsize=7, ncol=2)
    ax[2].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return _save(fig, path)


def plot_overlay(target: TimeHistory, response: TimeHistory, path: str | Path | None = None,
                 *, title: str = "") -> Any:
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


def plot_error_history(history: Sequence[dict[str, Any]], path: str | Path | None = None, *,
                       tolerance_pct: float | None = None) -> Any:
    """RMS error (%) per channel against the iteration number."""
    plt = require_matplotlib()
    fig, ax = plt.subplots(figsize=(7, 4))
    ks = [h["iteration"] for h in history]
    for ch in history[0]["rms_error_pct"] if history else []:
        ax.semilogy(ks, [h["rms_error_pct"][ch] for h in history], "o-", label=ch)
    if tolerance_pct is not None:
        ax.axhline(tolerance_pct, color="k", ls="--", lw=0.8, label="tolerance")
    ax.set_xlabel("iteration")
    ax.set_ylabel("RMS error (%)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_error_spectra(target: TimeHistory, responses: Sequence[tuple[int, TimeHistory]],
                       path: str | Path | None = None) -> Any:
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
