"""How well a response reproduces its target: the acceptance figures of
drive-file iteration (step 5 of ``docs/iteration.md``).

All functions are vectorised over channels: ``target`` and ``response`` are
``(n_samples, n_channels)`` arrays (or 1-D for one channel) or time histories
with the same channel names (the response's channels are matched to the
target's by name, so a recording with extra channels can be passed whole).

- :func:`rms_error_pct`: ``100 * rms(target - response) / rms(target)``;
- :func:`peak_error_pct`: ``100 * (peak(response) - peak(target)) / peak(target)``
  with ``peak = max |x|`` (signed: positive means the response overshoots);
- :func:`correlation`: Pearson correlation coefficient per channel;
- :func:`error_spectrum`: Welch PSD of ``target - response`` per channel;
- :func:`noise_floor_pct`: the RMS error a perfect drive would still show
  when the response carries measurement noise of a given standard deviation,
  ``100 * sigma / rms(target)`` (the noise is uncorrelated with the target);
- :func:`tracking_metrics`: all of the above per channel, as a dict;
- :func:`band_pass`: a zero-phase band-pass (a mask on the record's own DFT);
- :func:`band_split`: the mean square of a signal below, in and above a
  band, which add up exactly to its mean square (Parseval on the record's
  DFT: the three parts are orthogonal), and :func:`band_rms_error_pct`, the
  RMS error in a band relative to the whole target's RMS, so the band and
  full-band figures share one denominator and their squares add.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.signal import welch

from rigctl.errors import SignalError
from rigctl.signals import TimeHistory

__all__ = [
    "band_pass",
    "band_rms_error_pct",
    "band_split",
    "correlation",
    "error_spectrum",
    "noise_floor_pct",
    "peak_error_pct",
    "rms",
    "rms_error_pct",
    "tracking_metrics",
]


def _pair(target: Any, response: Any) -> tuple[np.ndarray, np.ndarray, tuple[str, ...]]:
    """Both as float arrays of the same shape (n, n_ch), plus channel names."""
    if isinstance(target, TimeHistory):
        names = target.names
        if isinstance(response, TimeHistory):
            missing = [n for n in names if n not in response]
            if missing:
                raise SignalError(
                    f"response has no channel {missing[0]!r}; it has {list(response.names)}"
                )
            if abs(response.sample_rate - target.sample_rate) > 1e-9 * target.sample_rate:
                raise SignalError(
                    f"response is sampled at {response.sample_rate:g} Hz, the target at "
                    f"{target.sample_rate:g} Hz"
                )
            r = response.select(names).samples
        else:
            r = np.asarray(response, dtype=float)
        t = target.samples
    else:
        t = np.asarray(target, dtype=float)
        r = response.samples if isinstance(response, TimeHistory) else np.asarray(response, float)
        names = tuple(f"ch{i}" for i in range(t.shape[1] if t.ndim == 2 else 1))
    if t.ndim == 1:
        t = t[:, None]
    if r.ndim == 1:
        r = r[:, None]
    if t.ndim != 2 or t.shape != r.shape:
        raise SignalError(
            f"target has shape {t.shape} but response has {r.shape}: they must match "
            "(n_samples, n_channels)"
        )
    if t.shape[0] == 0:
        raise SignalError("target and response are empty")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(r))):
        raise SignalError("target and response must be finite")
    return t, r, names


def rms(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Root mean square along ``axis`` (same unit as ``x``)."""
    return np.sqrt(np.mean(np.square(x), axis=axis))


def _target_rms(t: np.ndarray, names: Sequence[str]) -> np.ndarray:
    r = rms(t)
    zero = np.flatnonzero(r == 0)
    if zero.size:
        raise SignalError(
            f"target channel {names[zero[0]]!r} has zero RMS: a relative error is undefined "
            "(drop the channel or compare absolute errors)"
        )
    return r


def rms_error_pct(target: Any, response: Any) -> np.ndarray:
    """RMS error per channel, ``100 * rms(target - response) / rms(target)`` (%).

    Parameters
    ----------
    target, response : array_like, shape (n_samples, n_channels), or TimeHistory

    Returns
    -------
    numpy.ndarray, shape (n_channels,)

    Raises
    ------
    SignalError
        For mismatched shapes, empty or non-finite data, or a zero-RMS target channel.
    """
    t, r, names = _pair(target, response)
    return 100.0 * rms(t - r) / _target_rms(t, names)


def peak_error_pct(target: Any, response: Any) -> np.ndarray:
    """Signed peak error per channel, ``100 * (max|response| - max|target|) / max|target|`` (%)."""
    t, r, names = _pair(target, response)
    _target_rms(t, names)
    pt = np.max(np.abs(t), axis=0)
    return 100.0 * (np.max(np.abs(r), axis=0) - pt) / pt


def correlation(target: Any, response: Any) -> np.ndarray:
    """Pearson correlation coefficient per channel, in [-1, 1] (0 for a constant response)."""
    t, r, names = _pair(target, response)
    _target_rms(t, names)
    tc = t - t.mean(axis=0)
    rc = r - r.mean(axis=0)
    den = np.sqrt(np.sum(tc**2, axis=0) * np.sum(rc**2, axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(den > 0, np.sum(tc * rc, axis=0) / np.where(den > 0, den, 1.0), 0.0)
    return np.clip(c, -1.0, 1.0)


def error_spectrum(
    target: Any,
    response: Any,
    fs_hz: float | None = None,
    *,
    segment_length: int = 4096,
    window: str = "hann",
) -> tuple[np.ndarray, np.ndarray]:
    """Welch PSD of the error ``target - response`` per channel.

    Parameters
    ----------
    target, response : array_like, shape (n_samples, n_channels), or TimeHistory
    fs_hz : float, optional
        Sample rate (Hz); from the target when it is a TimeHistory.
    segment_length : int, optional
        Samples per Welch segment (50 % overlap); shortened to the record.
    window : str, optional

    Returns
    -------
    freq_hz : numpy.ndarray, shape (n_f,)
    psd : numpy.ndarray, shape (n_f, n_channels)
        In unit^2/Hz; its integral over frequency is the error's mean square.
    """
    t, r, _ = _pair(target, response)
    fs = fs_hz if fs_hz is not None else getattr(target, "sample_rate", None)
    if fs is None or not np.isfinite(fs) or fs <= 0:
        raise SignalError(f"fs_hz must be a positive sample rate (Hz), got {fs!r}")
    nper = int(min(segment_length, t.shape[0]))
    if nper < 2:
        raise SignalError(f"segment_length must be >= 2 samples, got {segment_length!r}")
    freq, psd = welch(t - r, fs=fs, window=window, nperseg=nper, axis=0, detrend=False)
    return freq, psd


def noise_floor_pct(target: Any, noise_std: float | Sequence[float]) -> np.ndarray:
    """RMS error (%) a perfect drive still shows under measurement noise.

    If the response is ``target + n`` with ``n`` zero-mean noise of standard
    deviation ``noise_std`` uncorrelated with the target, ``rms(target -
    response) = noise_std``: no iteration can push the RMS error below this.

    Parameters
    ----------
    target : array_like, shape (n_samples, n_channels), or TimeHistory
    noise_std : float or sequence of float
        Noise standard deviation per channel (target units), >= 0.

    Returns
    -------
    numpy.ndarray, shape (n_channels,)
    """
    t, _, names = _pair(target, target)
    sigma = np.broadcast_to(np.asarray(noise_std, dtype=float), (t.shape[1],)).copy()
    if not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
        raise SignalError(f"noise_std must be finite and >= 0, got {noise_std!r}")
    return 100.0 * sigma / _target_rms(t, names)


def tracking_metrics(target: Any, response: Any) -> dict[str, dict[str, float]]:
    """RMS error %, peak error %, correlation, target and response RMS per channel.

    Returns
    -------
    dict of str to dict
        Keyed by channel name (``ch0``, ``ch1``... for plain arrays), each with
        ``rms_error_pct``, ``peak_error_pct``, ``correlation``, ``target_rms``,
        ``response_rms``: JSON-compatible floats.
    """
    t, r, names = _pair(target, response)
    rms_err = rms_error_pct(t, r)
    peak = peak_error_pct(t, r)
    corr = correlation(t, r)
    t_rms, r_rms = rms(t), rms(r)
    return {
        name: {
            "rms_error_pct": float(rms_err[j]),
            "peak_error_pct": float(peak[j]),
            "correlation": float(corr[j]),
            "target_rms": float(t_rms[j]),
            "response_rms": float(r_rms[j]),
        }
        for j, name in enumerate(names)
    }


def _band_masks(n: int, fs_hz: float, band_hz: Sequence[float]) -> tuple[np.ndarray, ...]:
    """Lines of an ``n``-sample record's rfft below, in and above ``band_hz``
    (edges belong to the band), and each line's weight in Parseval's sum."""
    if not (np.isfinite(fs_hz) and fs_hz > 0):
        raise SignalError(f"fs_hz must be a positive sample rate (Hz), got {fs_hz!r}")
    lo, hi = (float(v) for v in band_hz)
    if not (0 <= lo < hi):
        raise SignalError(f"band must be (low, high) Hz with 0 <= low < high, got {band_hz!r}")
    f = np.fft.rfftfreq(n, 1.0 / fs_hz)
    weight = np.full(f.size, 2.0)
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0  # the Nyquist line appears once in the full spectrum
    return f < lo, (f >= lo) & (f <= hi), f > hi, weight


def band_pass(x: np.ndarray, fs_hz: float, band_hz: Sequence[float]) -> np.ndarray:
    """Zero-phase band-pass of each column: the content of ``band_hz`` only.

    The record's DFT is kept on the lines inside the band (edges included)
    and zeroed elsewhere, DC included: no phase shift, and a signal is
    exactly the sum of its parts below, in and above the band.

    Parameters
    ----------
    x : numpy.ndarray, shape (n_samples,) or (n_samples, n_channels)
    fs_hz : float
        Sample rate (Hz).
    band_hz : (float, float)
        Pass band (Hz), ``0 <= low < high``.

    Returns
    -------
    numpy.ndarray, the shape of ``x``
    """
    a = np.asarray(x, dtype=float)
    n = a.shape[0]
    _, inband, _, _ = _band_masks(n, fs_hz, band_hz)
    spec = np.fft.rfft(a, axis=0)
    spec[~inband] = 0.0
    return np.fft.irfft(spec, n=n, axis=0)


def band_split(
    x: np.ndarray, fs_hz: float, band_hz: Sequence[float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean square of each column (about its mean) below, in and above a band.

    Parameters
    ----------
    x : numpy.ndarray, shape (n_samples, n_channels) or (n_samples,)
        E.g. the error ``target - response``.
    fs_hz : float
        Sample rate (Hz).
    band_hz : (float, float)
        The band (Hz); its edges belong to it.

    Returns
    -------
    below, inside, above : numpy.ndarray, shape (n_channels,)
        In unit^2; ``below + inside + above`` is the mean square of ``x``
        about its mean (to rounding), by Parseval's theorem on the record's DFT.
    """
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    n = a.shape[0]
    if n < 2:
        raise SignalError(f"a band split needs at least 2 samples, got {n}")
    lower, inband, upper, weight = _band_masks(n, fs_hz, band_hz)
    p = np.abs(np.fft.rfft(a - a.mean(axis=0), axis=0)) ** 2 * (weight / n**2)[:, None]
    return p[lower].sum(axis=0), p[inband].sum(axis=0), p[upper].sum(axis=0)


def band_rms_error_pct(
    target: Any, response: Any, fs_hz: float, band_hz: Sequence[float]
) -> np.ndarray:
    """RMS error (%) in a band: ``100 * rms(bandpass(e)) / rms(target)``.

    ``e`` is the error about its mean and the denominator is the whole
    target's RMS about its mean, the denominator of :func:`rms_error_pct`
    computed about the means: the squares of the figures below, in and above
    the band add up to the square of the full-band figure.

    Parameters
    ----------
    target, response : array_like, shape (n_samples, n_channels), or TimeHistory
    fs_hz : float
        Sample rate (Hz).
    band_hz : (float, float)
        The error band (Hz).

    Returns
    -------
    numpy.ndarray, shape (n_channels,)
    """
    t, r, names = _pair(target, response)
    t_rms = _target_rms(t - t.mean(axis=0), names)
    _, inside, _ = band_split(t - r, fs_hz, band_hz)
    return 100.0 * np.sqrt(inside) / t_rms
