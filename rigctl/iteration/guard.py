"""Before a drive is played: what the FRF predicts it does, and whether a
model-based step agrees with that prediction.

Why
    The divergence guard of :mod:`rigctl.iteration.update` reacts only after
    a bad drive has been played on the rig: a model step on a vehicle model
    far from the rig, or a drive the actuator limits clip hard, can double
    the error before anything notices. The identified FRF, asked
    beforehand, sees most of that, and every update can be asked the same
    question before its drive is played.

What
    :func:`predicted_response` is the FRF's linear prediction of a drive's
    response from a played pair, ``r' = r_k + H (d' - d_k)`` (``H`` the
    identification, the drive as it will be played: faded and clipped);
    :func:`predicted_error_pct` is its RMS error in the error band, the
    judged figure. Every update's drive is judged by its own prediction:
    the FRF-based updates by the FRF's, a model (``newton``) step by the
    calibrated model's (:func:`model_predicted_response`: the model's
    response change where it corrects, the FRF's above). An update whose
    drive its own prediction says is worse than the pair it steps from is
    not played (:class:`~rigctl.iteration.update.DriveIterator` falls back
    to the next safer update, then to smaller steps).
    :func:`disagreement_pct` is the model step's sanity bound: it compares
    the model's predicted response change with the FRF's, and beyond a
    limit the two cannot both be right and the model, fitted to fewer data,
    is not trusted.

Why the model judges its own step
    The model step exists because the FRF mispredicts the rig where it is
    nonlinear (progressive springs): judged by the FRF, the model steps
    that the rig played better were refused (figures:
    ``docs/notes/iterate-judged.md``).

The FRF is identified at a low level and the rig is nonlinear, so its
prediction is not exact (figures: ``docs/notes/iterate-judged.md``); the
guard asks only whether a step is predicted better than where it starts.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rigctl.dsp.filtering import apply_frequency_response
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.metrics import band_pass, band_rms_error_pct, band_split

__all__ = [
    "disagreement_pct",
    "model_predicted_response",
    "predicted_error_pct",
    "predicted_response",
]


def predicted_response(
    frf: FrequencyResponse,
    base_drive: np.ndarray,
    base_response: np.ndarray,
    drive: np.ndarray,
    fs_hz: float,
) -> np.ndarray:
    """``r_k + H (d' - d_k)``: the FRF's prediction of ``drive``'s response.

    Parameters
    ----------
    frf : FrequencyResponse
        Responses x drives, outputs in the response's column order.
    base_drive : numpy.ndarray, shape (n, n_inputs)
        The drive played (m).
    base_response : numpy.ndarray, shape (n, n_outputs)
        Its response.
    drive : numpy.ndarray, shape (n, n_inputs)
        The drive to predict (m), as it would be played.
    fs_hz : float
        Sample rate (Hz).

    Returns
    -------
    numpy.ndarray, shape (n, n_outputs)
    """
    change = apply_frequency_response(
        np.asarray(drive) - np.asarray(base_drive), fs_hz, frf.H, freq_hz=frf.freq_hz
    )
    return np.asarray(base_response) + change


def predicted_error_pct(
    frf: FrequencyResponse,
    target: np.ndarray,
    base_drive: np.ndarray,
    base_response: np.ndarray,
    drive: np.ndarray,
    *,
    fs_hz: float,
    error_band_hz: Sequence[float],
) -> np.ndarray:
    """The RMS error (%) in the error band the FRF predicts for ``drive``.

    The same figure as the judged one
    (:func:`rigctl.dsp.metrics.band_rms_error_pct`), of the response
    :func:`predicted_response` predicts.

    Returns
    -------
    numpy.ndarray, shape (n_outputs,)
    """
    r = predicted_response(frf, base_drive, base_response, drive, fs_hz)
    return band_rms_error_pct(target, r, fs_hz, error_band_hz)


def model_predicted_response(
    base_response: np.ndarray,
    model_change: np.ndarray,
    frf_change: np.ndarray,
    fs_hz: float,
    model_top_hz: float,
) -> np.ndarray:
    """A model step's own prediction of its drive's response.

    ``r_k + lowpass(model change) + highpass(FRF change)``, split at
    ``model_top_hz`` (zero-phase, :func:`rigctl.dsp.metrics.band_pass`):
    the model predicts what it corrects, up to the top of its correction;
    above, where it has no data (its grid ends there), the FRF's linear
    prediction stands for what the drive as played (its clipping) changes.

    Parameters
    ----------
    base_response : numpy.ndarray, shape (n, n_outputs)
        The response of the pair the step is taken from.
    model_change, frf_change : numpy.ndarray, shape (n, n_outputs)
        The model's and the FRF's predicted response change to the drive
        change as played (channel units).
    fs_hz : float
        Sample rate (Hz).
    model_top_hz : float
        Top of the model's correction (Hz).

    Returns
    -------
    numpy.ndarray, shape (n, n_outputs)
    """
    m = np.asarray(model_change, dtype=float)
    f = np.asarray(frf_change, dtype=float)
    low = (0.0, float(model_top_hz))
    return (
        np.asarray(base_response, dtype=float)
        + band_pass(m, fs_hz, low)
        + (f - band_pass(f, fs_hz, low))
    )


def disagreement_pct(
    model_change: np.ndarray, frf_change: np.ndarray, fs_hz: float, band_hz: Sequence[float]
) -> np.ndarray:
    """How far two predictions of one response change differ, in a band.

    ``100 * rms(model - frf) / rms(model)`` per channel, both band-passed
    (:func:`rigctl.dsp.metrics.band_split`).

    Parameters
    ----------
    model_change, frf_change : numpy.ndarray, shape (n, n_channels)
        The model's and the FRF's predicted response change (channel units).
    fs_hz : float
    band_hz : (float, float)
        Where to compare (Hz): where the model step corrects.

    Returns
    -------
    numpy.ndarray, shape (n_channels,)
        In % of the model's change (inf where the model predicts none).
    """
    _, diff, _ = band_split(np.asarray(model_change) - np.asarray(frf_change), fs_hz, band_hz)
    _, ref, _ = band_split(model_change, fs_hz, band_hz)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 100.0 * np.sqrt(diff / ref)
    return np.where(ref > 0, out, np.inf)
