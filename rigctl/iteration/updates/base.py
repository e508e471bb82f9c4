"""The one interface every drive update implements, and the shared FRF judgement.

An update is asked for one thing: from the pairs played so far
(:class:`PairHistory`) and a gain, a candidate next drive and *its own*
prediction of the error it will give as played (:class:`Candidate`).
:class:`rigctl.iteration.update.DriveIterator` walks the chain of steps the
``iteration.update`` setting names (:data:`rigctl.iteration.updates.REGISTRY`)
and plays the first candidate whose own prediction is not worse than the
pair it steps from (``docs/iteration.md``, step 4).

An FRF-based step is judged by the identified FRF's linear prediction
(:func:`frf_candidate`); a model step by its calibrated model's
(:class:`rigctl.iteration.updates.model_step.ModelStep`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rigctl.dsp.frf import FrequencyResponse
from rigctl.iteration.guard import predicted_error_pct

__all__ = ["Candidate", "DriveUpdate", "PairHistory", "frf_candidate", "weighted_response"]


@dataclass(frozen=True)
class PairHistory:
    """The pairs a step is proposed from (arrays in the FRF's channel order).

    Attributes
    ----------
    iteration : int
        The iteration just played.
    target : numpy.ndarray, shape (n, n_outputs)
        The target (channel units).
    drive, response : numpy.ndarray, shapes (n, n_inputs), (n, n_outputs)
        The pair just played (m; channel units, zeroed at rest).
    base_drive, base_response : numpy.ndarray
        The pair the step is taken from: the current one, or the best one
        after a divergence.
    previous : (numpy.ndarray, numpy.ndarray) or None
        The pair played before the current one (every played pair counts,
        a diverged one too).
    diverged : bool
        The current pair is worse than the best one.
    weight : numpy.ndarray, shape (n,), or None
        The base pair's error weight (tyre lift-off; None: all samples count).
    fs_hz : float
        Sample rate (Hz).
    error_band_hz : (float, float)
        The band of the judged error (Hz).
    as_played : callable
        ``raw drive -> (drive, drive as played)``: faded to rest at its
        ends, then within the actuator limits.
    """

    iteration: int
    target: np.ndarray
    drive: np.ndarray
    response: np.ndarray
    base_drive: np.ndarray
    base_response: np.ndarray
    previous: tuple[np.ndarray, np.ndarray] | None
    diverged: bool
    weight: np.ndarray | None
    fs_hz: float
    error_band_hz: tuple[float, float]
    as_played: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Candidate:
    """A proposed next drive and what its own update predicts of it.

    Attributes
    ----------
    drive : numpy.ndarray, shape (n, n_inputs)
        The drive proposed (faded; m).
    played : numpy.ndarray, shape (n, n_inputs)
        The same as it will be played (within the limits; m).
    predicted_pct : numpy.ndarray, shape (n_outputs,)
        The update's own prediction of the judged RMS error (%) per channel.
    refused : str or None
        Why the update itself does not stand behind it (e.g. its model and
        the FRF disagree), or None.
    """

    drive: np.ndarray
    played: np.ndarray
    predicted_pct: np.ndarray
    refused: str | None = None


class DriveUpdate(Protocol):
    """One step of a drive update: ``propose(pairs, gain) -> candidate``.

    Attributes
    ----------
    name : str
        The step's label in notices and ``next_step`` (``"model"``,
        ``"anderson"``, ``"describing"``, ``"classic"``).
    """

    name: str

    def propose(self, history: PairHistory, gain: float) -> Candidate | str | None:
        """The candidate next drive; None when this step does not apply to
        these pairs (e.g. no previous pair to mix with), or why it is not
        taken (a notice names it)."""
        ...


def weighted_response(
    target: np.ndarray, response: np.ndarray, weight: np.ndarray | None
) -> np.ndarray:
    """The response whose error against the target is ``w (t - r)`` (both
    about their means), for the steps that take a response."""
    if weight is None:
        return response
    e = (target - target.mean(axis=0)) - (response - response.mean(axis=0))
    return target - weight[:, None] * e


def frf_candidate(frf: FrequencyResponse, history: PairHistory, raw: np.ndarray) -> Candidate:
    """A candidate judged by the FRF's linear prediction from the base pair
    (:func:`rigctl.iteration.guard.predicted_error_pct`)."""
    drive, played = history.as_played(raw)
    pred = predicted_error_pct(
        frf,
        history.target,
        history.base_drive,
        history.base_response,
        played,
        fs_hz=history.fs_hz,
        error_band_hz=history.error_band_hz,
    )
    return Candidate(drive, played, pred)
