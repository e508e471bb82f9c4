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
- :func:`tracking_metrics`: all of the above per channel, as a dict.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.signal import welch

from rigctl.errors import SignalError
from rigctl.signals import TimeHistory

__all__ = [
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
