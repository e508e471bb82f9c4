"""The classic step ``d + g H^-1 (target - response)``, ``H`` the identified
FRF, fixed: the last, safest step of every update's chain, and the one the
divergence guard shrinks (:mod:`rigctl.dsp.update`)."""

from __future__ import annotations

from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.inverse import InverseFrf
from rigctl.dsp.update import update_drive
from rigctl.iteration.updates.base import (
    Candidate,
    PairHistory,
    frf_candidate,
    weighted_response,
)

__all__ = ["ClassicStep"]


class ClassicStep:
    """:func:`rigctl.dsp.update.update_drive` from the base pair, judged by the FRF.

    Parameters
    ----------
    frf : FrequencyResponse
        Responses x drives, outputs in the target's order.
    inverse : InverseFrf
        Its regularised inverse.
    """

    name = "classic"

    def __init__(self, frf: FrequencyResponse, inverse: InverseFrf) -> None:
        self.frf, self.inverse = frf, inverse

    def propose(self, history: PairHistory, gain: float) -> Candidate:
        h = history
        r = weighted_response(h.target, h.base_response, h.weight)
        raw = update_drive(h.base_drive, h.target, r, self.inverse, gain=gain, fs_hz=h.fs_hz)
        return frf_candidate(self.frf, h, raw)
