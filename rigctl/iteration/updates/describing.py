"""The describing-function update: the identified model re-fitted at the test
level from the iteration's own drive and response, along the drive.

Why
    The rig is identified at a low level (0.7 mm RMS on the default rig), but
    the shipped target drives the progressive air springs 36-64% stiffer at
    its peaks: the body modes (1.67 and 2.02 Hz, 4.4% damping) move by more
    than their half-power bandwidth, and the low-level FRF is wrong by a
    factor of 0.4-1.6 and up to 40 degrees around them (measured on the
    classic update's error ratios). A drive update with that model corrects
    the body band by only ~40% per iteration.

What
    A road drive cannot re-identify the full 2 x 2 FRF (the middle and rear
    drives are one road delayed: rank one per line), but it does tell, per
    frequency line and per response, how much the response actually was for
    the part of it the model predicts: with the prediction ``p = H0 d`` and
    the measured response ``r`` of the current drive ``d`` (record-long DFTs
    on a fine grid), one complex factor per response and line,

        a_i(f) = (S[conj(p_i) r_i] + rho ref_i) / (S[|p_i|^2] + rho ref_i),

    with ``S`` a running mean over :data:`SMOOTH_HZ` (the mode bandwidth),
    ``ref_i`` the band median of ``S[|p_i|^2]`` and ``rho`` =
    :data:`SHRINK` (lines the drive hardly excites keep ``a = 1``), capped at
    :data:`MAX_FACTOR`. The model at the operating point is ``diag(a) H0``:
    the describing function of the specimen for this drive (for a Gaussian
    drive the best linear approximation, the average tangent, which a
    Newton-like step needs), well-posed for rank-one drives because it has
    one unknown per response and line, not four. The fit is always made
    against the identified ``H0`` from the current pair (not compounded over
    iterations), so it carries no state and a resumed session reproduces it
    exactly.

Measured on the default sim and the shipped target (``tools/bench/iterate.py``)
    worst RMS error per iteration 36.7, 18.0, 10.1, 6.1, 4.5% at gain 1.0
    (with the end fades and the lift-off weight of
    :mod:`rigctl.iteration.update`), against 36.7, 25.5, 13.1, 6.9, 4.3%
    for the Broyden secant (the ``adaptive`` update, since removed) and
    13.3% at iteration 5 for the
    classic update: ahead of the secant until iteration 4, level with it at
    5, and not the 3% goal. What is left is mostly around 1.5-1.65 Hz, where the response
    change of a step is ~1.5 times this model's prediction with a 30-40
    degree lag (the tangent of a hardening spring is not its describing
    function), and ~1.5% below 0.3 Hz that two posts cannot correct through
    the LVDTs. A tangent correction from the latest step (coherence-weighted
    ratio of the observed to the predicted response change) was tried on
    top and reached 4.6-5.0% at iteration 5: not kept.
"""

from __future__ import annotations

import numpy as np
from scipy.fft import next_fast_len
from scipy.ndimage import uniform_filter1d

from rigctl.dsp.filtering import apply_frequency_response
from rigctl.dsp.frf import FrequencyResponse, apply_lines
from rigctl.dsp.inverse import invert_frf
from rigctl.errors import SignalError
from rigctl.iteration.updates.base import Candidate, PairHistory, frf_candidate

__all__ = [
    "INVERSE_BLOCK",
    "MAX_FACTOR",
    "SHRINK",
    "SMOOTH_HZ",
    "DescribingStep",
    "describing_factors",
    "describing_update",
]

#: Width (Hz) of the running mean over lines: about the body modes'
#: half-power bandwidth (2 * 0.044 * 1.67 Hz), so a mode's shift is resolved.
SMOOTH_HZ = 0.14
#: Shrinkage toward the identified model, relative to the band median power.
SHRINK = 1e-2
#: Largest magnitude of a factor (and 1 / the smallest), a guard against
#: lines where the prediction is nearly zero.
MAX_FACTOR = 4.0
#: Lines per block of the inverse (memory, not results).
INVERSE_BLOCK = 1 << 18


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return x
    if np.iscomplexobj(x):
        return uniform_filter1d(x.real, width, axis=0, mode="nearest") + 1j * uniform_filter1d(
            x.imag, width, axis=0, mode="nearest"
        )
    return uniform_filter1d(x, width, axis=0, mode="nearest")


def _fit(
    model: FrequencyResponse,
    drive: np.ndarray,
    response: np.ndarray,
    fs_hz: float,
    band_hz: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray, FrequencyResponse]:
    """Fine grid, factors (n_f, n_outputs) and the model on the fine grid."""
    n = drive.shape[0]
    if response.shape[0] != n:
        raise SignalError(f"drive and response lengths differ ({n}, {response.shape[0]})")
    n_fft = next_fast_len(2 * n, real=True)
    f = np.fft.rfftfreq(n_fft, 1.0 / fs_hz)
    # Only H and the coherence are needed on the fine grid (the ordinary and
    # partial coherences of an identification would double the memory).
    fine = FrequencyResponse(
        model.freq_hz,
        model.H,
        model.coherence,
        model.input_names,
        model.output_names,
        model.estimator,
        model.settings,
        model.n_averages,
    ).interpolate(f, outside="edge")  # (out, in, f)
    # The prediction H0 d per response, then the record's spectra are let go:
    # on a 1 h record each of these arrays is some 100 MB.
    P = apply_lines(fine.H, np.fft.rfft(drive, n=n_fft, axis=0))
    R = np.fft.rfft(response, n=n_fft, axis=0)
    width = max(1, round(SMOOTH_HZ * n_fft / fs_hz))
    num = _smooth(np.conj(P) * R, width)
    del R
    den = _smooth(np.abs(P) ** 2, width)
    del P
    inband = (f >= band_hz[0]) & (f <= band_hz[1])
    ref = np.median(den[inband], axis=0) if inband.any() else den.max(axis=0)
    a = (num + SHRINK * ref) / (den + SHRINK * ref)
    del num, den
    mag = np.abs(a)
    a = np.where(mag > MAX_FACTOR, a * (MAX_FACTOR / np.maximum(mag, 1e-300)), a)
    mag = np.abs(a)
    a = np.where(mag < 1 / MAX_FACTOR, a / np.maximum(mag * MAX_FACTOR, 1e-300), a)
    return f, np.where(inband[:, None], a, 1.0), fine


def describing_factors(
    model: FrequencyResponse,
    drive: np.ndarray,
    response: np.ndarray,
    fs_hz: float,
    band_hz: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """Per-response, per-line factors ``a`` with ``r ~ diag(a) H0 d``.

    Parameters
    ----------
    model : FrequencyResponse
        The identified ``H0``, responses x drives.
    drive : numpy.ndarray, shape (n, n_inputs)
        The drive played (m).
    response : numpy.ndarray, shape (n, n_outputs)
        Its response, aligned to the drive, means removed.
    fs_hz : float
        Sample rate (Hz).
    band_hz : (float, float)
        Outside it the factors are 1.

    Returns
    -------
    freq_hz : numpy.ndarray, shape (n_f,)
        The fine grid (Hz), ``rfftfreq`` of twice the record (zero padded).
    factors : numpy.ndarray, shape (n_outputs, n_f), complex

    Raises
    ------
    SignalError
        When the drive and the response differ in length.
    """
    f, a, _ = _fit(model, drive, response, fs_hz, band_hz)
    return f, a.T


def describing_update(
    model: FrequencyResponse,
    drive: np.ndarray,
    target: np.ndarray,
    response: np.ndarray,
    fs_hz: float,
    *,
    gain: float,
    inverse_options: dict,
    base: tuple[np.ndarray, np.ndarray] | None = None,
    error_weight: np.ndarray | None = None,
) -> np.ndarray:
    """The next drive ``d + g (diag(a) H0)^-1 w (target - response)``.

    Parameters
    ----------
    model : FrequencyResponse
        The identified ``H0``, responses x drives (outputs in target order).
    drive : numpy.ndarray, shape (n, n_inputs)
    target, response : numpy.ndarray, shape (n, n_outputs)
        Compared about their means (as the acceptance metrics).
    fs_hz : float
    gain : float
    inverse_options : dict
        For :func:`rigctl.dsp.inverse.invert_frf` (``band_hz`` required).
    base : (numpy.ndarray, numpy.ndarray), optional
        A drive (n, n_inputs) and its response (n, n_outputs, mean removed)
        to step from instead of ``drive`` and ``response`` (the model is still
        fitted from ``drive`` and ``response``): the Anderson-mixed pair of
        :mod:`rigctl.iteration.updates.anderson`.
    error_weight : numpy.ndarray, shape (n,), optional
        Weight ``w`` in [0, 1] on the error per sample (the lift-off samples
        of :func:`rigctl.iteration.liftoff.liftoff_weight` get 0); default 1.

    Returns
    -------
    numpy.ndarray, shape (n, n_inputs)
    """
    band = tuple(inverse_options["band_hz"])
    r = response - response.mean(axis=0)
    f, a, fine = _fit(model, drive, r, fs_hz, band)
    H = fine.H
    H *= a.T[:, None, :]  # in place: the fine grid's copy is ours
    coh = fine.coherence
    del fine, a
    # The inverse is per line: by blocks of lines, so that its SVD work arrays
    # stay small on long records (a 1 h record has 3.6 million lines).
    H_inv = np.empty((H.shape[1], H.shape[0], f.size), dtype=complex)
    for lo in range(0, f.size, INVERSE_BLOCK):
        sl = slice(lo, lo + INVERSE_BLOCK)
        block = FrequencyResponse(
            f[sl],
            H[:, :, sl],
            coh[:, sl],
            model.input_names,
            model.output_names,
            "describing",
            dict(model.settings),
            model.n_averages,
        )
        H_inv[:, :, sl] = invert_frf(block, **inverse_options).H_inv
    del H, coh
    H_inv *= gain
    d0, r0 = (drive, r) if base is None else base
    e = (target - target.mean(axis=0)) - r0
    if error_weight is not None:
        e = e * error_weight[:, None]
    return d0 + apply_frequency_response(e, fs_hz, H_inv, freq_hz=f)


class DescribingStep:
    """:func:`describing_update` from the base pair alone (stateless), judged
    by the FRF (:func:`rigctl.iteration.updates.base.frf_candidate`).

    Parameters
    ----------
    frf : FrequencyResponse
        The identified ``H0``, outputs in the target's order.
    inverse_options : dict
        For :func:`rigctl.dsp.inverse.invert_frf` (``band_hz`` required).
    """

    name = "describing"

    def __init__(self, frf: FrequencyResponse, inverse_options: dict) -> None:
        self.frf, self.inverse_options = frf, inverse_options

    def propose(self, history: PairHistory, gain: float) -> Candidate:
        h = history
        raw = describing_update(
            self.frf,
            h.base_drive,
            h.target,
            h.base_response,
            h.fs_hz,
            gain=gain,
            inverse_options=self.inverse_options,
            error_weight=h.weight,
        )
        return frf_candidate(self.frf, h, raw)
