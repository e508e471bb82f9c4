"""The improved update: a model update from the iteration's own data that
respects what a road drive can and cannot tell.

Secant (Broyden) model update
    A nonlinear specimen identified at a low level has another frequency
    response at the test level (the simulated rig's progressive springs are
    up to 60% stiffer at the target's peaks). Each iteration's own drive
    ``d_k`` and response ``r_k`` carry the test-level behaviour, but a road
    drive is a poor identification signal: the middle and rear drives are
    the same road delayed by the wheelbase, so per frequency line their
    cross-power matrix ``G_dd`` has rank one and the plain MIMO estimate
    ``G_rd G_dd^-1`` is undetermined (it amplifies noise in the unexcited
    direction). The update used here takes the *changes* between two
    iterations, ``dd = d_k - d_{k-1}`` and ``dr = r_k - r_{k-1}`` (the
    derivative along the step just taken, what the next Newton-like step
    needs), and makes the least change of the model that explains them,
    regularised toward the current model ``H``::

        H <- H + (G_rd - H G_dd) (G_dd + mu I)^-1,
        mu = eps * trace(G_dd) + delta * median_band(trace(G_dd)),  eps = 0.1,

    with ``G`` the cross-spectra of ``dd`` and ``dr``: Broyden's secant
    update along the step's direction at every line where the step has
    power, and no change in the direction the step never excited or at
    lines where it has none.
"""

from __future__ import annotations

import numpy as np

from rigctl.dsp.bands import band_weight
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.spectra import cross_spectra

__all__ = ["secant_model_update"]

#: Relative (per line) and absolute (band median) regularisation of the update.
EPS_RELATIVE = 0.1
DELTA_ABSOLUTE = 1e-2


def secant_model_update(
    model: FrequencyResponse,
    drive: np.ndarray,
    response: np.ndarray,
    fs_hz: float,
    band_hz: tuple[float, float],
) -> FrequencyResponse:
    """The model updated with one (drive change, response change) pair.

    Parameters
    ----------
    model : FrequencyResponse
        Current model, responses x drives, with ``settings["segment_length"]``.
    drive : numpy.ndarray, shape (n, n_inputs)
        Drive change (m) between two plays.
    response : numpy.ndarray, shape (n, n_outputs)
        The response change it produced, aligned to the drive.
    fs_hz : float
        Sample rate (Hz).
    band_hz : (float, float)
        Only lines in this band are updated.

    Returns
    -------
    FrequencyResponse
        Same grid and names; estimator ``"secant"``.
    """
    n_in = drive.shape[1]
    n = drive.shape[0]
    seg = int(model.settings.get("segment_length", 0)) or 2 * (model.n_frequencies - 1)
    seg = min(seg, n)
    win = np.hanning(seg + 1)[:-1]
    starts = np.arange(0, n - seg + 1, max(1, seg // 2))
    f, G = cross_spectra(np.hstack([drive, response]), fs_hz, starts, win)
    Gxx, Gyx = G[:, :n_in, :n_in], G[:, n_in:, :n_in]
    tr = np.real(np.einsum("fii->f", Gxx))
    inband = band_weight(f, band_hz) > 0
    ref = float(np.median(tr[inband])) if inband.any() else float(tr.max())
    mu = EPS_RELATIVE * tr + DELTA_ABSOLUTE * ref
    H0 = (
        model.interpolate(f, outside="edge").H.transpose(2, 0, 1)
        if f.size != model.n_frequencies or not np.allclose(f, model.freq_hz)
        else model.H.transpose(2, 0, 1)
    )
    reg = Gxx + mu[:, None, None] * np.eye(n_in)[None]
    H = H0 + np.linalg.solve(reg.transpose(0, 2, 1), (Gyx - H0 @ Gxx).transpose(0, 2, 1)).transpose(
        0, 2, 1
    )
    H = np.where(inband[:, None, None], H, H0)
    upd = FrequencyResponse(f, H.transpose(1, 2, 0), model.interpolate(
        f, outside="edge").coherence if f.size != model.n_frequencies else model.coherence,
        model.input_names, model.output_names, "secant",
        {**model.settings, "secant_updates": int(model.settings.get("secant_updates", 0)) + 1},
        model.n_averages)  # fmt: skip
    if f.size != model.n_frequencies or not np.allclose(f, model.freq_hz):
        upd = upd.interpolate(model.freq_hz, outside="edge")
    return upd
