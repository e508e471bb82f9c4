"""Frequency-band weights with smooth (raised-cosine) edges.

One definition of "a band" shared by the excitation generator (the spectrum
of the identification noise) and the inverse model (the band the drive
correction is limited to), so both mean the same thing by ``band_hz``:

- weight 1 inside ``[f_low, f_high]``;
- a raised-cosine roll-off over ``edge_octaves`` outside each edge, to 0 at
  ``f_low / 2**edge_octaves`` and at ``f_high * 2**edge_octaves``;
- 0 beyond, and always 0 at DC (a drive never carries a mean offset from
  these tools).

A hard rectangular band (``edge_octaves=0``) is allowed but rings in time:
the smooth edge is what keeps the drive free of long tails.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rigctl.errors import InputError

__all__ = ["band_weight", "check_band"]


def check_band(band_hz: Sequence[float], *, nyquist_hz: float | None = None) -> tuple[float, float]:
    """Validate a frequency band.

    Parameters
    ----------
    band_hz : (float, float)
        Lower and upper edge (Hz), ``0 < f_low < f_high``.
    nyquist_hz : float, optional
        When given, the upper edge must lie below it (Hz).

    Returns
    -------
    (float, float)
        The band as floats.

    Raises
    ------
    InputError
        For a band that is not two increasing positive finite numbers, or one
        that reaches the Nyquist frequency.
    """
    try:
        lo, hi = (float(v) for v in band_hz)
    except (TypeError, ValueError):
        raise InputError(f"band_hz must be two numbers (Hz), got {band_hz!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo <= 0 or hi <= lo:
        raise InputError(f"band_hz must satisfy 0 < low < high (Hz), got ({lo:g}, {hi:g})")
    if nyquist_hz is not None and hi >= nyquist_hz:
        raise InputError(
            f"band upper edge {hi:g} Hz must be below the Nyquist frequency {nyquist_hz:g} Hz"
        )
    return lo, hi


def band_weight(
    freq_hz: np.ndarray, band_hz: Sequence[float], *, edge_octaves: float = 0.25
) -> np.ndarray:
    """Weight of each frequency line in a band with raised-cosine edges.

    Parameters
    ----------
    freq_hz : array_like, shape (n_f,)
        Frequencies (Hz), non-negative.
    band_hz : (float, float)
        Flat part of the band (Hz).
    edge_octaves : float, optional
        Width of each roll-off outside the flat part, in octaves (>= 0).
        Default 0.25 (a quarter octave: 0.5 Hz rolls off to 0.42 Hz).

    Returns
    -------
    numpy.ndarray, shape (n_f,)
        Weights in [0, 1].

    Raises
    ------
    InputError
        For a bad band or a negative edge width.
    """
    lo, hi = check_band(band_hz)
    if not np.isfinite(edge_octaves) or edge_octaves < 0:
        raise InputError(f"edge_octaves must be >= 0, got {edge_octaves!r}")
    f = np.asarray(freq_hz, dtype=float)
    w = ((f >= lo) & (f <= hi)).astype(float)
    if edge_octaves > 0:
        ratio = 2.0**edge_octaves
        # The roll-off is a raised cosine in log-frequency: octave bands are
        # how the band is specified, and it keeps both edges the same shape.
        with np.errstate(divide="ignore"):
            logf = np.log2(np.where(f > 0, f, np.nan))
        lower = (f < lo) & (f > lo / ratio)
        u = (logf[lower] - np.log2(lo / ratio)) / edge_octaves
        w[lower] = 0.5 - 0.5 * np.cos(np.pi * u)
        upper = (f > hi) & (f < hi * ratio)
        u = (np.log2(hi * ratio) - logf[upper]) / edge_octaves
        w[upper] = 0.5 - 0.5 * np.cos(np.pi * u)
    w[f <= 0] = 0.0
    return w
