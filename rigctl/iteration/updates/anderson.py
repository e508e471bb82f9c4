"""Anderson-accelerated describing update: the last two iterations mixed per
frequency line before the describing-function step.

Why
    The describing update (:mod:`rigctl.iteration.updates.describing`) corrects the
    body band (1.5-1.65 Hz on the default sim and the shipped target) by only
    ~40% per iteration: there the response change of a step is ~1.5 times
    the re-fitted model's prediction with a 30-40 degree lag, so the error
    contracts by a complex factor ``rho`` per iteration instead of vanishing.

What
    Anderson mixing (type II, depth one) per line. With the errors
    ``e_{k-1}, e_k`` of the last two drives and ``De = e_k - e_{k-1}``, the
    complex weight per line

        theta(f) = S[conj(De) . e_k] / (S[|De|^2] + rho ref),

    (``S`` the running mean over :data:`rigctl.iteration.updates.describing.SMOOTH_HZ`
    summed over the responses, ``ref`` its band median, ``rho`` =
    :data:`SHRINK`, ``|theta|`` capped at :data:`MAX_THETA`) gives the
    combination ``d' = d_k - theta (d_k - d_{k-1})``, ``r' = r_k - theta
    (r_k - r_{k-1})`` whose error is smallest along the last step: on a line
    where the error contracts as ``e_k = rho e_{k-1}`` the mixed error is
    zero, whatever ``rho`` is. The describing step is then taken from the
    mixed pair, with the model still fitted from the pair actually played.
    The weight is one scalar per line for both responses (the road drive is
    rank one per line), and uses only the stored pairs, so a resumed session
    reproduces it exactly.

After its model steps the default ``newton`` update takes this step
(:mod:`rigctl.iteration.updates.newton`).

Measured on the default sim and the shipped target (``tools/bench/iterate.py``)
    worst RMS error per iteration 36.7, 18.0, 9.3, 5.2, 3.4, 2.6% at the
    default gain 1.0 (3% reached at iteration 6; 2.01/2.64% middle/rear) and
    36.7, 18.7, 10.5, 5.4, 3.7, 2.8% at gain 0.8, against 4.5% (iteration 5)
    for the describing update alone: the best measured, not the 3%-in-5
    goal. A depth-2 mixing (the last three iterations) was no better (3.3%
    at iteration 5), nor a larger cap on the weight: not kept. What is left
    at iteration 5: ~1.3-1.6% below 0.3 Hz (damper pumping; at low
    frequency the posts can only shift load between the middle and rear
    axles, not sag both suspensions), ~2% in 1.4-1.8 Hz, and on the rear
    LVDT the second around t = 24.5 s where the rear tyre leaves its post
    (~25% of that channel's squared error).
"""

from __future__ import annotations

import numpy as np
from scipy.fft import next_fast_len

from rigctl.dsp.filtering import apply_frequency_response
from rigctl.dsp.frf import FrequencyResponse
from rigctl.errors import SignalError
from rigctl.iteration.updates.base import Candidate, PairHistory, frf_candidate
from rigctl.iteration.updates.describing import SMOOTH_HZ, _smooth, describing_update

__all__ = ["MAX_THETA", "SHRINK", "AndersonStep", "anderson_update", "mixing_weights"]

#: Shrinkage of the weight toward 0 (the plain step), relative to the band
#: median of the smoothed error-change power.
SHRINK = 1e-2
#: Largest magnitude of the mixing weight: a contraction by 0.67 per
#: iteration gives 2; lines whose error does not change (nothing to correct
#: there) would otherwise extrapolate without bound.
MAX_THETA = 2.0


def mixing_weights(
    e_prev: np.ndarray, e_now: np.ndarray, fs_hz: float, band_hz: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """Per-line Anderson weights ``theta`` (zero outside the band).

    Parameters
    ----------
    e_prev, e_now : numpy.ndarray, shape (n, n_outputs)
        Errors (target - response, means removed, channel units) of the
        previous and the current drive.
    fs_hz : float
        Sample rate (Hz).
    band_hz : (float, float)
        Correction band (Hz).

    Returns
    -------
    freq_hz : numpy.ndarray, shape (n_f,)
    theta : numpy.ndarray, shape (n_f,), complex

    Raises
    ------
    SignalError
        When the two errors differ in shape.
    """
    if e_prev.shape != e_now.shape:
        raise SignalError(f"the two errors differ in shape ({e_prev.shape}, {e_now.shape})")
    n = e_now.shape[0]
    n_fft = next_fast_len(2 * n, real=True)
    f = np.fft.rfftfreq(n_fft, 1.0 / fs_hz)
    num = np.zeros(f.size, dtype=complex)
    den = np.zeros(f.size)
    for i in range(e_now.shape[1]):  # one response at a time: a fine grid each
        E = np.fft.rfft(e_now[:, i], n=n_fft)
        dE = E - np.fft.rfft(e_prev[:, i], n=n_fft)
        num += np.conj(dE) * E
        den += np.abs(dE) ** 2
    del E, dE
    width = max(1, round(SMOOTH_HZ * n_fft / fs_hz))
    num = _smooth(num, width)
    den = _smooth(den, width)
    inband = (f >= band_hz[0]) & (f <= band_hz[1])
    ref = np.median(den[inband]) if inband.any() else den.max()
    theta = num / (den + SHRINK * ref)
    mag = np.abs(theta)
    theta = np.where(mag > MAX_THETA, theta * (MAX_THETA / np.maximum(mag, 1e-300)), theta)
    return f, np.where(inband, theta, 0.0)


def _mix(
    now: np.ndarray, prev: np.ndarray, theta: np.ndarray, f: np.ndarray, fs_hz: float
) -> np.ndarray:
    # The same weight on every channel: filtered one channel at a time, so no
    # (m, m, n_f) diagonal response is made (460 MB for two channels of 1 h).
    out = np.empty_like(now, dtype=float)
    w = theta[None, None, :]
    for i in range(now.shape[1]):
        step = now[:, i : i + 1] - prev[:, i : i + 1]
        out[:, i] = now[:, i] - apply_frequency_response(step, fs_hz, w, freq_hz=f)[:, 0]
    return out


def anderson_update(
    model: FrequencyResponse,
    drive: np.ndarray,
    target: np.ndarray,
    response: np.ndarray,
    fs_hz: float,
    *,
    previous: tuple[np.ndarray, np.ndarray],
    gain: float,
    inverse_options: dict,
    error_weight: np.ndarray | None = None,
) -> np.ndarray:
    """The describing step from the Anderson-mixed pair of the last two plays.

    Parameters
    ----------
    model : FrequencyResponse
        The identified ``H0``, responses x drives (outputs in target order).
    drive : numpy.ndarray, shape (n, n_inputs)
        The drive just played (m).
    target, response : numpy.ndarray, shape (n, n_outputs)
        The target and that drive's response (channel units).
    fs_hz : float
        Sample rate (Hz).
    previous : (numpy.ndarray, numpy.ndarray)
        The previous drive (n, n_inputs) and its response (n, n_outputs).
    gain : float
    inverse_options : dict
        For :func:`rigctl.dsp.inverse.invert_frf` (``band_hz`` required).
    error_weight : numpy.ndarray, shape (n,), optional
        Weight per sample on the mixed pair's error (see
        :func:`rigctl.iteration.updates.describing.describing_update`).

    Returns
    -------
    numpy.ndarray, shape (n, n_inputs)

    Raises
    ------
    SignalError
        When the previous pair differs in shape from the current one.
    """
    d_prev, r_prev = previous
    if d_prev.shape != drive.shape:
        raise SignalError(f"the previous drive differs in shape ({d_prev.shape}, {drive.shape})")
    t = target - target.mean(axis=0)
    r_now = response - response.mean(axis=0)
    r_prev = r_prev - r_prev.mean(axis=0)
    f, theta = mixing_weights(t - r_prev, t - r_now, fs_hz, tuple(inverse_options["band_hz"]))
    d_mix = _mix(drive, d_prev, theta, f, fs_hz)
    r_mix = _mix(r_now, r_prev, theta, f, fs_hz)
    del f, theta  # one fine grid each (58 and 115 MB on 1 h) while the re-fit makes its own
    return describing_update(
        model,
        drive,
        target,
        r_now,
        fs_hz,
        gain=gain,
        inverse_options=inverse_options,
        base=(d_mix, r_mix),
        error_weight=error_weight,
    )


class AndersonStep:
    """:func:`anderson_update` from the current and the previous pair, judged
    by the FRF; not taken without a previous pair or after a divergence
    (the mix would pair a drive with the worse one).

    Parameters
    ----------
    frf : FrequencyResponse
        The identified ``H0``, outputs in the target's order.
    inverse_options : dict
        For :func:`rigctl.dsp.inverse.invert_frf` (``band_hz`` required).
    """

    name = "anderson"

    def __init__(self, frf: FrequencyResponse, inverse_options: dict) -> None:
        self.frf, self.inverse_options = frf, inverse_options

    def propose(self, history: PairHistory, gain: float) -> Candidate | None:
        h = history
        if h.previous is None or h.diverged:
            return None
        raw = anderson_update(
            self.frf,
            h.drive,
            h.target,
            h.response,
            h.fs_hz,
            previous=h.previous,
            gain=gain,
            inverse_options=self.inverse_options,
            error_weight=h.weight,
        )
        return frf_candidate(self.frf, h, raw)
