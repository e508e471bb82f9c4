"""The ``newton`` update's model step as a :class:`~rigctl.iteration.updates.base.DriveUpdate`:
calibrate the vehicle model on every pair, step on it while the calibration
earns it, and judge the step by the model's own prediction.

Why its own prediction
    The model step exists because the identified FRF, linear, mispredicts
    the rig where it is nonlinear (progressive springs). Judged by the FRF,
    the model steps the rig played well were refused (the ``docs/api.md``
    session stalled at 18.1 % where the model step, played, gives 8.4 %).
    So the step is judged by the calibrated model's prediction of its drive
    as played (:func:`rigctl.iteration.guard.model_predicted_response`), and
    the FRF's prediction is the sanity bound: when the two predicted
    response changes differ by more than ``model_disagreement_limit_pct``
    the model is not believed (:func:`rigctl.iteration.guard.disagreement_pct`).

The model, its calibration and its step: :mod:`rigctl.iteration.updates.newton`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from rigctl.dsp.filtering import apply_frequency_response
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.metrics import band_rms_error_pct
from rigctl.errors import InputError
from rigctl.iteration.guard import disagreement_pct, model_predicted_response
from rigctl.iteration.updates.base import Candidate, PairHistory
from rigctl.iteration.updates.newton import MODEL_TOP_HZ, NewtonModel, suspension_lvdts
from rigctl.vehicle.onrig import RigVehicleModel

__all__ = ["ModelStep", "start_model_step"]

logger = logging.getLogger(__name__)


def start_model_step(
    frf: FrequencyResponse,
    judge_frf: FrequencyResponse,
    target_names: Sequence[str],
    fs_hz: float,
    *,
    drive_channels: list[str],
    vehicle: RigVehicleModel | None,
    lvdt_channels: Sequence[str],
    actuator_channels: Sequence[str],
    inverse_options: dict,
    residual_limit_pct: float,
    disagreement_limit_pct: float,
) -> tuple[ModelStep | None, str | None]:
    """The model step for this rig, or None and why it cannot be taken.

    ``frf`` is the whole identification (the actuator rows calibrate the
    posts), ``judge_frf`` the target rows x drives the step is checked against.
    """
    if vehicle is None:
        return None, (
            "the newton update needs a model of the vehicle on the rig (unsprung masses "
            "and tyres); none was given"
        )
    if len(actuator_channels) != len(drive_channels):
        return None, "the newton update needs the posts' position channels; none were given"
    try:
        model = NewtonModel(
            vehicle,
            frf,
            drive_channels=drive_channels,
            actuator_channels=actuator_channels,
            lvdts=suspension_lvdts(lvdt_channels),
            target_channels=target_names,
            fs_hz=fs_hz,
            inverse_options=inverse_options,
        )
    except InputError as exc:
        return None, str(exc)
    step = ModelStep(model, judge_frf, target_names, residual_limit_pct, disagreement_limit_pct)
    return step, None


class ModelStep:
    """Newton steps on the calibrated vehicle model (:class:`NewtonModel`).

    Parameters
    ----------
    model : NewtonModel
    frf : FrequencyResponse
        The identified target rows x drives: the sanity bound.
    target_names : sequence of str
        The target's channels (the FRF's outputs, in order).
    residual_limit_pct, disagreement_limit_pct : float
        The calibration's fit residual limit and the model/FRF disagreement
        limit (%), from the settings.
    """

    name = "model"

    def __init__(
        self,
        model: NewtonModel,
        frf: FrequencyResponse,
        target_names: Sequence[str],
        residual_limit_pct: float,
        disagreement_limit_pct: float,
    ) -> None:
        self.model = model
        self.target_names = tuple(target_names)
        self.residual_limit_pct = residual_limit_pct
        self.disagreement_limit_pct = disagreement_limit_pct
        self.frf = frf
        # Per calibrated pair: its deflections when the calibration is
        # trusted, else why not (a step is taken from that pair or not).
        self._pairs: dict[int, np.ndarray | str] = {}

    @property
    def lvdts(self) -> tuple[str, str, str]:
        return self.model.lvdts

    @property
    def drives(self) -> tuple[str, ...]:
        return self.model.drives

    def calibrate(self, k: int, drive: np.ndarray, lvdt: np.ndarray, target: np.ndarray) -> str:
        """Calibrate on this pair and every earlier one (deflections ``lvdt``,
        m, zeroed at rest, in :attr:`lvdts` order); keep the pair for a step
        only when the calibration earns it. Returns the calibration's notice."""
        m = self.model
        m.add_pair(drive, lvdt)
        cal = m.calibrate()
        # The spring law is judged where the test takes it: the largest
        # deflection measured, or asked for by the target.
        peak = np.abs(lvdt).max(axis=0)
        for i, name in enumerate(m.lvdts):
            if name in self.target_names:
                j = self.target_names.index(name)
                peak[i] = max(peak[i], float(np.abs(target[:, j]).max()))
        problems = cal.problems(peak, residual_limit_pct=self.residual_limit_pct)
        self._pairs = {
            k: ("its calibration is not trusted: " + "; ".join(problems)) if problems else lvdt
        }
        return cal.message(k)

    def propose(self, history: PairHistory, gain: float) -> Candidate | str | None:
        """The model step from the current pair, judged by the model's own
        prediction; None when this pair was not calibrated, why when its
        calibration is not trusted."""
        h = history
        lv = self._pairs.pop(h.iteration, None)
        if lv is None or isinstance(lv, str):
            return lv
        raw = self.model.step(h.drive, lv, h.target, h.response, gain=gain, error_weight=h.weight)
        drive, played = h.as_played(raw)
        why, pred = self._judge(h, lv, played)
        return Candidate(drive, played, pred, why)

    def _judge(
        self, h: PairHistory, lv: np.ndarray, played: np.ndarray
    ) -> tuple[str | None, np.ndarray]:
        """The predicted error (%) of the drive as played, and why it is not
        believed (or None): the model's predicted response change and the
        FRF's differ beyond the limit, or the prediction did not converge."""
        fs, band_hz = h.fs_hz, h.error_band_hz
        delta = played - h.drive
        try:
            model_change = self.model.predict_change(delta, lv)
        except InputError as exc:
            return str(exc), np.full(len(self.target_names), np.inf)
        frf_change = apply_frequency_response(delta, fs, self.frf.H, freq_hz=self.frf.freq_hz)
        r_model = model_predicted_response(h.response, model_change, frf_change, fs, MODEL_TOP_HZ)
        pred = band_rms_error_pct(h.target, r_model, fs, band_hz)
        band = (band_hz[0], min(band_hz[1], MODEL_TOP_HZ))
        dis = disagreement_pct(model_change, frf_change, fs, band)
        logger.info(
            "model step: predicted %s%%; its change vs the FRF's: %s%% of the model's",
            "/".join(f"{v:.2f}" for v in pred),
            "/".join(f"{v:.0f}" for v in dis),
        )
        if dis.max() > self.disagreement_limit_pct:
            j = int(np.argmax(dis))
            return (
                f"its predicted change of {self.target_names[j]} and the FRF's differ by "
                f"{dis[j]:.0f}% of the model's in {band[0]:g}-{band[1]:g} Hz, above the "
                f"limit {self.disagreement_limit_pct:g}%"
            ), pred
        return None, pred
