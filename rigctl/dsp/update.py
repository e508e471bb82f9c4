"""The classic drive update of drive-file iteration.

Steps 3 and 4 of ``docs/iteration.md``: the first drive is ``d_1 = H^-1 target`` and
each iteration corrects it with the response error,

    d_{k+1} = d_k + g * H^-1 (target - response_k),

where ``H^-1`` is the regularised inverse of the identified FRF
(:mod:`rigctl.dsp.inverse`) and ``g`` a gain per drive channel, optionally
shaped over frequency. Both products are filtered over the whole record by
:func:`rigctl.dsp.filtering.apply_frequency_response` (no circular
wrap-around), so the record length and the FRF resolution are independent.

The classic update keeps ``H`` fixed. The updates that learn from the
iterations (a secant model update, describing functions, Anderson mixing,
Newton steps on the vehicle model) are in :mod:`rigctl.iteration.updates`.

Everything here is pure numerics: arrays or time histories in and out.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from rigctl.dsp.bands import band_weight
from rigctl.dsp.filtering import apply_frequency_response
from rigctl.dsp.inverse import InverseFrf
from rigctl.errors import InputError, SignalError
from rigctl.signals import Channel, TimeHistory

__all__ = [
    "band_gains",
    "correction_filter",
    "drive_correction",
    "initial_drive",
    "update_drive",
]


def _gain_matrix(
    gain: float | Sequence[float] | np.ndarray, n_in: int, freq_hz: np.ndarray
) -> np.ndarray:
    """Gain as (n_in, n_f): a scalar, one per drive, or one per drive and line."""
    g = np.asarray(gain, dtype=float)
    if g.ndim == 0:
        g = np.full((n_in, freq_hz.size), float(g))
    elif g.ndim == 1 and g.size == n_in:
        g = np.repeat(g[:, None], freq_hz.size, axis=1)
    elif g.ndim == 2 and g.shape == (n_in, freq_hz.size):
        g = g.copy()
    else:
        raise InputError(
            f"gain must be a number, {n_in} numbers (one per drive) or shape "
            f"({n_in}, {freq_hz.size}) (per drive and frequency line), got shape {g.shape}"
        )
    if not np.all(np.isfinite(g)) or np.any(g < 0) or np.any(g > 2):
        raise InputError("gain must be finite and within [0, 2]")
    return g


def band_gains(
    freq_hz: np.ndarray,
    gains: Sequence[tuple[float, float, float]],
    *,
    default: float = 1.0,
    edge_octaves: float = 0.25,
) -> np.ndarray:
    """A frequency-shaped gain from ``(f_low_hz, f_high_hz, gain)`` bands.

    Between bands the gain is ``default``; each band blends in with the
    raised-cosine edges of :func:`rigctl.dsp.bands.band_weight`. Later bands
    win where bands overlap.

    Parameters
    ----------
    freq_hz : array_like, shape (n_f,)
        Lines (Hz), e.g. ``inverse.freq_hz``.
    gains : sequence of (float, float, float)
        Band edges (Hz) and the gain inside, e.g. ``[(0.3, 3.0, 0.5)]`` for
        a cautious gain around the body modes.
    default : float, optional
    edge_octaves : float, optional

    Returns
    -------
    numpy.ndarray, shape (n_f,)
        Multiply by per-drive gains for the ``(n_inputs, n_f)`` form that
        :func:`correction_filter` takes.
    """
    f = np.asarray(freq_hz, dtype=float)
    g = np.full(f.shape, float(default))
    for band in gains:
        try:
            lo, hi, value = (float(v) for v in band)
        except (TypeError, ValueError):
            raise InputError(f"a gain band is (f_low_hz, f_high_hz, gain), got {band!r}") from None
        w = band_weight(f, (lo, hi), edge_octaves=edge_octaves)
        g = (1.0 - w) * g + w * value
    return g


def correction_filter(inverse: InverseFrf, gain: Any = 1.0) -> np.ndarray:
    """``diag(g(f)) H^-1(f)``: responses' error to drive correction.

    Parameters
    ----------
    inverse : InverseFrf
        Shape (n_inputs, n_outputs, n_f).
    gain : float, sequence of float or array, optional
        Scalar, one per drive (n_inputs,), or (n_inputs, n_f) on the
        inverse's lines.

    Returns
    -------
    numpy.ndarray, shape (n_inputs, n_outputs, n_f), complex
    """
    return _gain_matrix(gain, inverse.n_inputs, inverse.freq_hz)[:, None, :] * inverse.H_inv


def _columns(data: Any, names: Sequence[str], what: str) -> tuple[np.ndarray, float | None]:
    """Samples of ``names`` from a TimeHistory (by name) or an array (in order)."""
    if isinstance(data, TimeHistory):
        missing = [n for n in names if n not in data]
        if missing:
            raise SignalError(f"{what} has no channel {missing[0]!r}; it has {list(data.names)}")
        return np.asarray(data.select(names).samples), data.sample_rate
    arr = np.asarray(data, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != len(names):
        raise SignalError(
            f"{what} must have shape (n_samples, {len(names)}) for channels {list(names)}, "
            f"got {arr.shape}"
        )
    return arr, None


def _rate(fs_hz: float | None, *rates: float | None) -> float:
    known = [r for r in rates if r is not None]
    fs = fs_hz if fs_hz is not None else (known[0] if known else None)
    if fs is None or not np.isfinite(fs) or fs <= 0:
        raise SignalError(f"fs_hz must be a positive sample rate (Hz), got {fs!r}")
    for r in known:
        if abs(r - fs) > 1e-9 * fs:
            raise SignalError(f"time histories sampled at {r:g} Hz and {fs:g} Hz: resample first")
    return float(fs)


def _as_drive(template: Any, samples: np.ndarray, names: Sequence[str], fs: float) -> Any:
    if isinstance(template, TimeHistory):
        chans = template.select(names).channels if all(n in template for n in names) else names
        return TimeHistory(fs, chans, samples, template.metadata, start_time=template.start_time)
    return samples


def drive_correction(
    error: Any, inverse: InverseFrf, fs_hz: float | None = None, *, gain: Any = 1.0
) -> np.ndarray:
    """``g H^-1 error`` over a whole record.

    Parameters
    ----------
    error : array_like, shape (n_samples, n_outputs), or TimeHistory
        Target minus response, in the responses' units; a time history is
        matched to ``inverse.output_names`` by name.
    inverse : InverseFrf
    fs_hz : float, optional
        Sample rate (Hz); from the time history when omitted.
    gain : see :func:`correction_filter`

    Returns
    -------
    numpy.ndarray, shape (n_samples, n_inputs)
        Drive correction (drive units, e.g. m).
    """
    e, rate = _columns(error, inverse.output_names, "error")
    fs = _rate(fs_hz, rate)
    C = correction_filter(inverse, gain)
    return apply_frequency_response(e, fs, C, freq_hz=inverse.freq_hz)


def initial_drive(target: Any, inverse: InverseFrf, fs_hz: float | None = None) -> Any:
    """``d_1 = H^-1 target``.

    Parameters
    ----------
    target : array_like, shape (n_samples, n_outputs), or TimeHistory
    inverse : InverseFrf
    fs_hz : float, optional

    Returns
    -------
    numpy.ndarray (n_samples, n_inputs) or TimeHistory
        A time history (channels ``inverse.input_names``, setpoints in m) when
        the target is one.
    """
    t, rate = _columns(target, inverse.output_names, "target")
    fs = _rate(fs_hz, rate)
    d = apply_frequency_response(t, fs, inverse.H_inv, freq_hz=inverse.freq_hz)
    if isinstance(target, TimeHistory):
        chans = [Channel(n, "m", "setpoint") for n in inverse.input_names]
        meta = {"source": "rigctl initial drive (H^-1 target)"}
        return TimeHistory(fs, chans, d, meta, start_time=target.start_time)
    return d


def update_drive(
    drive: Any,
    target: Any,
    response: Any,
    inverse: InverseFrf,
    *,
    gain: Any = 0.8,
    fs_hz: float | None = None,
) -> Any:
    """The classic update ``d_{k+1} = d_k + g H^-1 (target - response_k)``.

    Parameters
    ----------
    drive : array_like, shape (n_samples, n_inputs), or TimeHistory
        The drive ``d_k`` that produced ``response``.
    target, response : array_like, shape (n_samples, n_outputs), or TimeHistory
        Matched by name to ``inverse.output_names`` when time histories (a
        whole recording may be passed as the response).
    inverse : InverseFrf
    gain : see :func:`correction_filter`. Default 0.8.
    fs_hz : float, optional

    Returns
    -------
    Same type as ``drive``: the next drive.
    """
    d, rd = _columns(drive, inverse.input_names, "drive")
    t, rt = _columns(target, inverse.output_names, "target")
    r, rr = _columns(response, inverse.output_names, "response")
    fs = _rate(fs_hz, rd, rt, rr)
    if not d.shape[0] == t.shape[0] == r.shape[0]:
        raise SignalError(
            f"drive, target and response lengths differ ({d.shape[0]}, {t.shape[0]}, "
            f"{r.shape[0]} samples): align the response to the drive's sample 0"
        )
    new = d + drive_correction(t - r, inverse, fs, gain=gain)
    return _as_drive(drive, new, inverse.input_names, fs)
