"""The classic step on an FRF that learns the test level: Broyden's secant
update from the changes between the drives played.

Why
    A rig identified with low-level noise has another frequency response at
    the road's level: Coulomb friction locks the suspension at small
    amplitudes, progressive springs stiffen at the target's peaks. Every
    played pair carries the test-level behaviour, but a road drive is a poor
    identification signal: the two posts' drives are the same road delayed
    by the wheelbase, so per line their cross-power matrix has rank one and a
    plain re-estimate ``G_rd G_dd^-1`` is undetermined.

What
    From the change between two played pairs, ``dd = d_k - d_j`` and
    ``dr = r_k - r_j``, the least change of the FRF ``H`` that explains it,
    regularised toward the current ``H`` (in the correction band, tapered
    at its edges as the inverse is)::

        H <- H + (G_rd - H G_dd) (G_dd + mu I)^-1,
        mu = EPS_RELATIVE trace(G_dd) + DELTA_ABSOLUTE median_band(trace(G_dd)),

    with ``G`` the cross-spectra of ``dd`` and ``dr``: a change along the
    direction the step excited, none in the direction it did not, none at
    lines where it has no power. The updates accumulate over the session;
    the step is ``d + g H^-1 e`` from the base pair with the updated ``H``.
    It is judged by the updated ``H``'s linear prediction and, because a
    Newton step's own prediction is close to exact by construction, by the
    identified FRF's as well: played only when neither predicts it worse
    than the pair it steps from.

After the model steps, the default ``newton`` update tries this step first
(chosen on the matrix of rig variants, ``docs/notes/iterate-matrix.md``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from rigctl.dsp.bands import band_weight
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.inverse import InverseFrf, invert_frf
from rigctl.dsp.metrics import band_rms_error_pct
from rigctl.dsp.spectra import cross_spectra
from rigctl.dsp.update import update_drive
from rigctl.iteration.updates.base import (
    Candidate,
    PairHistory,
    frf_candidate,
    weighted_response,
)

__all__ = ["DELTA_ABSOLUTE", "EPS_RELATIVE", "SecantStep", "secant_frf_update"]

#: Regularisation of the update per line, relative to the step's own power
#: there: the update moves ``H`` at most ``1 / (1 + EPS_RELATIVE)`` of the
#: way toward what the step shows.
EPS_RELATIVE = 0.1
#: Absolute regularisation, relative to the band median of the step's power:
#: lines the step hardly excited keep their ``H``.
DELTA_ABSOLUTE = 1e-2


def secant_frf_update(
    frf: FrequencyResponse,
    drive_change: np.ndarray,
    response_change: np.ndarray,
    fs_hz: float,
    band_hz: tuple[float, float],
) -> FrequencyResponse:
    """``frf`` corrected by one (drive change, response change) pair.

    Parameters
    ----------
    frf : FrequencyResponse
        The current FRF, responses x drives.
    drive_change : numpy.ndarray, shape (n, n_inputs)
        The change between two played drives (m).
    response_change : numpy.ndarray, shape (n, n_outputs)
        The change of their responses (channel units).
    fs_hz : float
        Sample rate (Hz).
    band_hz : (float, float)
        Only lines in this band change (Hz).

    Returns
    -------
    FrequencyResponse
        Same lines and names; estimator ``"secant"``.
    """
    n_in, n = drive_change.shape[1], drive_change.shape[0]
    # Segments of the FRF's own resolution: the update lands on its lines.
    seg = min(2 * (frf.n_frequencies - 1), n)
    win = np.hanning(seg + 1)[:-1]
    starts = np.arange(0, n - seg + 1, max(1, seg // 2))
    f, G = cross_spectra(np.hstack([drive_change, response_change]), fs_hz, starts, win)
    Gdd, Grd = G[:, :n_in, :n_in], G[:, n_in:, :n_in]
    tr = np.real(np.einsum("fii->f", Gdd))
    # The band's raised-cosine edges taper the change: no step in H at its ends.
    w = band_weight(f, band_hz)
    inband = w > 0
    ref = float(np.median(tr[inband])) if inband.any() else float(tr.max())
    mu = EPS_RELATIVE * tr + DELTA_ABSOLUTE * ref
    on_grid = f.size == frf.n_frequencies and np.allclose(f, frf.freq_hz)
    base = frf if on_grid else frf.interpolate(f, outside="edge")
    H0 = base.H.transpose(2, 0, 1)  # (f, out, in)
    reg = Gdd + mu[:, None, None] * np.eye(n_in)[None]
    # X reg = (Grd - H0 Gdd)  <=>  reg^T X^T = (...)^T
    X = np.linalg.solve(reg.transpose(0, 2, 1), (Grd - H0 @ Gdd).transpose(0, 2, 1))
    H = H0 + w[:, None, None] * X.transpose(0, 2, 1)
    settings = {**frf.settings, "secant_updates": int(frf.settings.get("secant_updates", 0)) + 1}
    out = dataclasses.replace(base, H=H.transpose(1, 2, 0), estimator="secant", settings=settings)
    return out if on_grid else out.interpolate(frf.freq_hz, outside="edge")


class SecantStep:
    """The classic step on the secant-updated FRF, judged by that FRF and
    by the identified one (refused when either predicts it worse).

    Not taken before two pairs have been played. The FRF learns from every
    new pair this step is shown (the change from the last pair it saw), so
    a pair played by another step counts too.

    Parameters
    ----------
    frf : FrequencyResponse
        The identified FRF, outputs in the target's order: the start.
    inverse_options : dict
        For :func:`rigctl.dsp.inverse.invert_frf` (``band_hz`` required).
    """

    name = "secant"

    def __init__(self, frf: FrequencyResponse, inverse_options: dict[str, Any]) -> None:
        self.frf, self.inverse_options = frf, inverse_options
        self.identified = frf
        self._seen: tuple[int, np.ndarray, np.ndarray] | None = None
        self._inverse: InverseFrf | None = None

    def _learn(self, h: PairHistory) -> None:
        if self._seen is not None and self._seen[0] == h.iteration:
            return
        last = (self._seen[1], self._seen[2]) if self._seen is not None else h.previous
        self._seen = (h.iteration, h.drive, h.response)
        if last is None:
            return
        dd, dr = h.drive - last[0], h.response - last[1]
        if not np.any(dd):
            return  # the same drive again (a repeat): nothing to learn
        band = tuple(self.inverse_options["band_hz"])
        self.frf = secant_frf_update(self.frf, dd, dr, h.fs_hz, band)
        self._inverse = invert_frf(self.frf, **self.inverse_options)

    def propose(self, history: PairHistory, gain: float) -> Candidate | None:
        h = history
        self._learn(h)
        if self._inverse is None:
            return None
        r = weighted_response(h.target, h.base_response, h.weight)
        raw = update_drive(h.base_drive, h.target, r, self._inverse, gain=gain, fs_hz=h.fs_hz)
        cand = frf_candidate(self.frf, h, raw)
        # A Newton step's own prediction is its FRF's fit of the error: small
        # whatever that FRF has learnt. The identified FRF is the second
        # opinion: a drive it predicts worse than the base pair is not played
        # (on the matrix, the secant steps it refused were the ones that blew up).
        base = band_rms_error_pct(h.target, h.base_response, h.fs_hz, h.error_band_hz).max()
        second = frf_candidate(self.identified, h, raw).predicted_pct.max()
        if second > base:
            why = (
                f"the identified FRF predicts {second:.2f}% for its drive as played, "
                f"above the {base:.2f}% it steps from"
            )
            return dataclasses.replace(cand, refused=why)
        return cand
