"""Newton steps on the trailer's physical model, calibrated from the
iterations' own pairs: the ``newton`` update's first steps.

Why
    Every per-line update (classic, describing, Anderson) models the rig as
    time-invariant, but the default trailer's progressive springs are 2-3
    times stiffer at the target's deflection peaks than at rest: the rig's
    derivative changes within a record, a per-line model mispredicts the
    response to a drive change by 27-77%, and the body-band error shrinks by
    only ~0.5 per iteration. The identified FRF also smears the lightly
    damped body modes (8 s segments against a 0.17 Hz half-power width:
    30-58% off at 1.5-1.8 Hz). A physical model has neither problem.

Model
    :class:`rigctl.vehicle.onrig.RigVehicleModel` (the pitch-plane body, the
    unsprung masses on their tyres over the posts, the front axle on the
    stand) gives the deflections' response to a post displacement ``P(f)``
    and to a tension inside a suspension ``G(f)``. The posts follow the
    drives through the identified actuator response ``A(f)`` (drive to
    actuator position, from the identification), so ``H = P A``. A
    suspension's hardening spring adds the tension ``k_i c_i x_i^3``
    (``x_i`` its deflection), so the three LVDTs see

        r = H d + G n(x),   n_i = k_i c_i x_i^3.

Calibration
    The vehicle parameters are a starting point, never trusted: after every
    iteration six factors (the three suspension stiffnesses, ``I_r``,
    ``lambda``, the tyre stiffness, each within 1/1.5..1.5 of the
    configuration) and the three hardening coefficients ``c_i`` (m^-2,
    linear: solved inside, by variable projection) are fitted by least
    squares to the residual ``R - H D - G N`` of all pairs so far, on up to
    :data:`MAX_FIT_LINES` lines of 0.3-8 Hz (one FFT of each whole record:
    no segments, no leakage across the body modes). The first fit starts
    from the best point of a coarse grid over the stiffness scale and
    ``I_r`` (a resonant model's least-squares cost has local minima).
    On the default sim the first pair gives the vehicle within 1% and
    ``c`` = 99 / 105 / 97 m^-2 (the sim's is 100 for all three); started
    from vehicle data 15-20% off, the same.

Step
    For the drive that plays the target, ``H d = T - G n(T)``; from the
    current pair,

        d' = d + g H^-1 [w (T - r) - G (n(x*) - n(x))]

    with ``x*`` the middle and rear deflections of the target and the front
    deflection the step itself predicts (:data:`FRONT_PASSES` fixed-point
    passes), ``w`` the tyre lift-off weight, over the correction band up to
    :data:`MODEL_TOP_HZ`. The cubes put the target's 0.5-8 Hz content up
    to 24 Hz, so ``G`` is not cut at the calibration band's 8 Hz (a
    synthetic rig's one-step error was then 5.8% instead of 1.4%). The
    model cannot see what it does not contain (tyre lift-off, the
    valve-flow limit, the noise): even with the sim's exact equations
    (``tools/bench/iterate_oracle.py``) model steps stall at ~3.5% from the
    third on, where the data-driven Anderson update keeps going. So the ``newton``
    update takes :data:`DEFAULT_MODEL_STEPS` model steps, then the Anderson
    step (:mod:`rigctl.iteration.updates.anderson`).

Trust
    A calibration is a fit, and a fit to a rig the model does not describe
    (another spring law, friction, vehicle data far off) still returns
    numbers. :meth:`rigctl.iteration.updates.calibration.Calibration.problems`
    names what makes it untrustworthy (a factor at its bound, a
    non-physical spring, a fit residual above a limit); the update then
    takes no model step. A trusted step is judged by the model's own
    prediction of its drive as played (:meth:`NewtonModel.predict_change`),
    with the FRF's as the sanity bound
    (:mod:`rigctl.iteration.updates.model_step`).
    What the checks found on far-off vehicles: ``docs/notes/iterate-judged.md``
    (``tools/bench/iterate_judged.py``).

Measured (``tools/bench/iterate.py``, default sim, shipped target)
    worst RMS error 36.7, 17.7, 7.2, 3.6, 2.4% (2.09 / 2.39% middle / rear,
    converged at iteration 5), against 3.4% at iteration 5 for Anderson
    alone; with 1 or 3 model steps 3.2 and 2.5% at iteration 5. A
    prediction-misfit rule for the hand-over was tried and not kept: the
    model predicted each step's response change to within 6-10% up to the
    step that stalled, and to 26% on that one, which is known only after
    playing it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import scipy.optimize
from scipy.fft import next_fast_len

from rigctl.dsp.filtering import apply_frequency_response
from rigctl.dsp.frf import FrequencyResponse, compose
from rigctl.dsp.inverse import InverseFrf, invert_frf
from rigctl.errors import InputError
from rigctl.iteration.updates.calibration import (
    FACTOR_BOUND,
    FACTOR_NAMES,
    FIT_BAND_HZ,
    SOFTENING_LIMIT,
    Calibration,
    suspension_lvdts,
)
from rigctl.vehicle.onrig import RigVehicleModel

__all__ = [
    "DEFAULT_MODEL_STEPS",
    "FACTOR_BOUND",
    "FACTOR_NAMES",
    "MODEL_TOP_HZ",
    "SOFTENING_LIMIT",
    "Calibration",
    "NewtonModel",
    "suspension_lvdts",
]

#: Model steps the ``newton`` update takes before it hands over to Anderson.
DEFAULT_MODEL_STEPS = 2
#: Top of the model step's correction (Hz). Above it lies the wheel hop,
#: where the model's tyre data are the least certain and its inverse gain is
#: large, and the LVDT target has little content: with the whole 40 Hz band
#: the model steps asked for 240-300 m/s^2 of post acceleration (60 allowed,
#: 80% of the content above 16 Hz clipped), with 16 Hz for 60-66 m/s^2, and
#: reached the same error. Anderson, after the model steps, corrects the rest.
MODEL_TOP_HZ = 16.0
#: Lines of the fit band used by the calibration (evenly strided).
MAX_FIT_LINES = 8192
#: Spacing of the model's FRF grid for the inverse (Hz): the body modes'
#: half-power width is ~0.17 Hz.
GRID_HZ = 0.01
#: Fixed-point passes for the front deflection the step predicts.
FRONT_PASSES = 2
#: Relaxation of the prediction's fixed-point passes (1 is the plain pass).
PREDICT_RELAXATION = 0.5
#: Most passes of the prediction, and its tolerance (residual RMS over the
#: linear change's RMS): on the default sim it converges in 15-25 passes.
PREDICT_PASSES = 100
PREDICT_TOLERANCE = 1e-2
#: The grid the first calibration starts from: stiffness scale x I_r scale.
_START_STIFFNESS = np.geomspace(0.7, 1.43, 15)
_START_INERTIA = np.geomspace(0.75, 1.33, 7)


def _spectra(x: np.ndarray, n_fft: int, lines: np.ndarray) -> np.ndarray:
    """(channels, lines) spectra of ``x`` (n, channels), means removed."""
    return np.fft.rfft(x - x.mean(axis=0), n=n_fft, axis=0)[lines].T


def _interp(f_new: np.ndarray, f: np.ndarray, h: np.ndarray) -> np.ndarray:
    out = np.empty((*h.shape[:-1], f_new.size), dtype=complex)
    for idx in np.ndindex(*h.shape[:-1]):
        out[idx] = np.interp(f_new, f, h[idx].real) + 1j * np.interp(f_new, f, h[idx].imag)
    return out


class NewtonModel:
    """The calibrated physical model of the trailer on the rig and its step.

    Parameters
    ----------
    vehicle : RigVehicleModel
        The configured vehicle (the calibration's starting point).
    frf : FrequencyResponse
        The identification: its rows ``actuator_channels`` from the drives
        give ``A(f)``.
    drive_channels : sequence of str
        Middle and rear drive, in actuator order.
    actuator_channels : sequence of str
        The posts' measured positions, in actuator order.
    lvdts : (str, str, str)
        Front, middle and rear LVDT channels (:func:`suspension_lvdts`).
    target_channels : sequence of str
        The target's channels: the middle and rear LVDTs, in any order.
    fs_hz : float
    inverse_options : dict
        For :func:`rigctl.dsp.inverse.invert_frf` (``band_hz`` required).

    Raises
    ------
    InputError
        When the target is not the middle and rear LVDTs, or the FRF lacks
        the actuator rows.
    """

    def __init__(
        self,
        vehicle: RigVehicleModel,
        frf: FrequencyResponse,
        *,
        drive_channels: Sequence[str],
        actuator_channels: Sequence[str],
        lvdts: tuple[str, str, str],
        target_channels: Sequence[str],
        fs_hz: float,
        inverse_options: dict,
    ) -> None:
        if sorted(target_channels) != sorted(lvdts[1:]):
            raise InputError(
                f"the newton update matches the middle and rear LVDTs ({lvdts[1]}, {lvdts[2]}); "
                f"the target's channels are {', '.join(target_channels)}"
            )
        missing = [c for c in actuator_channels if c not in frf.output_names]
        if missing:
            raise InputError(
                f"the newton update needs the actuator positions in the FRF (drive to "
                f"{', '.join(missing)}); this FRF has {', '.join(frf.output_names)}"
            )
        self.base = vehicle
        self.vehicle = vehicle
        self.lvdts = lvdts
        self.drives = tuple(drive_channels)
        # Rows of the target in model order (middle, rear) -> target column.
        self._target_cols = [list(target_channels).index(n) for n in lvdts[1:]]
        self.fs = float(fs_hz)
        lo, hi = inverse_options["band_hz"]
        self.inverse_options = {**inverse_options, "band_hz": (lo, min(hi, MODEL_TOP_HZ))}
        self._actuator = frf.select(outputs=list(actuator_channels), inputs=list(drive_channels))
        top = float(self.inverse_options["band_hz"][1]) * 1.25
        self.grid_hz = np.arange(0.0, top + GRID_HZ, GRID_HZ)
        self._a_grid = self._actuator.interpolate(self.grid_hz, outside="edge").H
        self.factors = np.ones(len(FACTOR_NAMES))
        self.hardening = np.zeros(3)
        self._pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._lines: tuple[int, np.ndarray, np.ndarray] | None = None
        self._x: np.ndarray | None = None
        self._rebuild()

    # -- model --------------------------------------------------------------

    def _scaled(self, x: np.ndarray) -> RigVehicleModel:
        v = np.exp(x)
        b = self.base
        return replace(
            b,
            spring_n_m=b.spring_n_m * v[:3],
            inertia_ratio=b.inertia_ratio * v[3],
            damping_lambda_s=b.damping_lambda_s * v[4],
            tyre_n_m=b.tyre_n_m * v[5],
        )

    def _rebuild(self) -> None:
        f = self.grid_hz
        self.h_grid = compose(self.vehicle.post_response(f), self._a_grid)
        self.g_grid = self.vehicle.tension_response(f)
        h = FrequencyResponse(f, self.h_grid[1:], np.ones((2, f.size)), self.drives, self.lvdts[1:])
        self.inverse: InverseFrf = invert_frf(h, **self.inverse_options)

    def tension(self, x: np.ndarray) -> np.ndarray:
        """The hardening springs' extra tension (N) for deflections ``x`` (n, 3) in m."""
        return self.vehicle.spring_n_m * self.hardening * x**3

    # -- calibration --------------------------------------------------------

    def _fit_lines(self, n: int) -> tuple[int, np.ndarray, np.ndarray]:
        if self._lines is None or self._lines[0] != n:
            n_fft = next_fast_len(n + round(8 * self.fs), real=True)
            f = np.fft.rfftfreq(n_fft, 1.0 / self.fs)
            idx = np.flatnonzero((f >= FIT_BAND_HZ[0]) & (f <= FIT_BAND_HZ[1]))
            idx = idx[:: max(1, -(-idx.size // MAX_FIT_LINES))]
            self._lines = (n, idx, f[idx])
        return self._lines

    def add_pair(self, drive: np.ndarray, lvdt: np.ndarray) -> None:
        """Keep a pair's fit-band spectra: drive (n, 2) in m, LVDTs (n, 3) in m."""
        n = drive.shape[0]
        if self._pairs and self._lines is not None and self._lines[0] != n:
            raise InputError(f"pairs of different lengths ({self._lines[0]} and {n} samples)")
        _, idx, _ = self._fit_lines(n)
        n_fft = next_fast_len(n + round(8 * self.fs), real=True)
        self._pairs.append(
            (_spectra(drive, n_fft, idx), _spectra(lvdt, n_fft, idx), _spectra(lvdt**3, n_fft, idx))
        )

    def _residual(
        self, x: np.ndarray, f: np.ndarray, a: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, float, RigVehicleModel]:
        vm = self._scaled(x)
        h = compose(vm.post_response(f), a)
        g = vm.tension_response(f)
        ys, cols, ref = [], [], 0.0
        for d, r, q in self._pairs:
            ys.append((r - np.einsum("oif,if->of", h, d)).ravel())
            cols.append(
                np.stack([(g[:, i] * vm.spring_n_m[i] * q[i]).ravel() for i in range(3)], axis=1)
            )
            ref += float(np.sum(np.abs(r) ** 2))
        y, xm = np.concatenate(ys), np.concatenate(cols)
        yr, xr = np.concatenate([y.real, y.imag]), np.concatenate([xm.real, xm.imag])
        c, *_ = np.linalg.lstsq(xr, yr, rcond=None)
        return (yr - xr @ c) / np.sqrt(ref), c, ref, vm

    def calibrate(self) -> Calibration:
        """Fit the factors and the hardening to every pair added so far."""
        if not self._pairs or self._lines is None:
            raise InputError("no pair to calibrate the vehicle model from")
        _, _, f = self._lines
        a = self._actuator.interpolate(f, outside="edge").H

        def resid(x):
            return self._residual(x, f, a)[0]

        if self._x is None:
            # A resonant model's cost has local minima in the stiffness and
            # inertia: start from the best point of a coarse grid.
            starts = [
                np.array([ks, ks, ks, ki, 0.0, 0.0])
                for ks in np.log(_START_STIFFNESS)
                for ki in np.log(_START_INERTIA)
            ]
            x0 = min(starts, key=lambda x: float(np.sum(resid(x) ** 2)))
        else:
            x0 = self._x
        bound = np.log(FACTOR_BOUND)
        sol = scipy.optimize.least_squares(
            resid, x0, x_scale=0.1, max_nfev=200, bounds=(np.full(6, -bound), np.full(6, bound))
        )
        self._x = sol.x
        r, c, _, vm = self._residual(sol.x, f, a)
        self.vehicle, self.hardening = vm, c
        self.factors = np.exp(sol.x)
        self._rebuild()
        return Calibration(
            tuple(self.factors.tolist()),
            tuple(c.tolist()),
            float(100 * np.linalg.norm(r)),
            len(self._pairs),
        )

    # -- prediction ---------------------------------------------------------

    def predict_change(self, delta: np.ndarray, lvdt: np.ndarray) -> np.ndarray:
        """The model's response change to a drive change, from a played pair.

        The deflections ``x'`` solve ``x' = x + H delta + G (n(x') - n(x))``
        for the three suspensions. The plain fixed-point pass diverges where
        the loop gain ``G dn/dx`` exceeds one (the body modes on stiff
        progressive springs: on the default sim and the shipped target its
        third pass predicted 167 % where the rig played 8.7 %), so the passes
        are relaxed (:data:`PREDICT_RELAXATION`, halved whenever a pass
        grows the residual) until the residual is below
        :data:`PREDICT_TOLERANCE` of the linear change.

        Parameters
        ----------
        delta : numpy.ndarray, shape (n, 2)
            Drive change (m), middle and rear.
        lvdt : numpy.ndarray, shape (n, 3)
            The deflections of the pair it changes (m, from ride height).

        Returns
        -------
        numpy.ndarray, shape (n, 2)
            Change of the target's channels (m), in the target's order.

        Raises
        ------
        InputError
            When the passes do not converge (the model cannot say what the
            drive does: no model step is judged by it).
        """
        fs, f = self.fs, self.grid_hz
        linear = apply_frequency_response(delta, fs, self.h_grid, freq_hz=f)
        n_now = self.tension(lvdt)

        def passed(x: np.ndarray) -> np.ndarray:
            dn = self.tension(x) - n_now
            return (
                lvdt
                + linear
                + apply_frequency_response(dn - dn.mean(axis=0), fs, self.g_grid, freq_hz=f)
            )

        scale = max(float(np.sqrt(np.mean(linear**2))), 1e-12)
        x, a, last = lvdt + linear, PREDICT_RELAXATION, np.inf
        for _ in range(PREDICT_PASSES):
            step = passed(x) - x
            res = float(np.sqrt(np.mean(step**2))) / scale
            if res < PREDICT_TOLERANCE:
                break
            if res > last:
                a *= 0.5
            last = res
            x = x + a * step
        else:
            raise InputError(
                f"the model's prediction of the drive did not converge in {PREDICT_PASSES} "
                f"passes (residual {100 * last:.2g}% of the linear change)"
            )
        change = x - lvdt
        out = np.empty((delta.shape[0], 2))
        for row, col in enumerate(self._target_cols):
            out[:, col] = change[:, 1 + row]
        return out

    # -- step ---------------------------------------------------------------

    def step(
        self,
        drive: np.ndarray,
        lvdt: np.ndarray,
        target: np.ndarray,
        response: np.ndarray,
        *,
        gain: float,
        error_weight: np.ndarray | None = None,
    ) -> np.ndarray:
        """The next drive from a pair (module docstring).

        Parameters
        ----------
        drive : numpy.ndarray, shape (n, 2)
            The drive played (m).
        lvdt : numpy.ndarray, shape (n, 3)
            Front, middle and rear deflections it produced (m, from rest).
        target, response : numpy.ndarray, shape (n, 2)
            Target and response in the target's channel order (m).
        gain : float
        error_weight : numpy.ndarray, shape (n,), optional
            Per-sample weight of the error (tyre lift-off).

        Returns
        -------
        numpy.ndarray, shape (n, 2)
        """
        cols = self._target_cols
        t = target[:, cols] - target[:, cols].mean(axis=0)
        e = t - (response[:, cols] - response[:, cols].mean(axis=0))
        if error_weight is not None:
            e = e * error_weight[:, None]
        fs, f = self.fs, self.grid_hz
        n_now = self.tension(lvdt)
        front = lvdt[:, 0]
        delta = np.zeros_like(e)
        for _ in range(FRONT_PASSES):
            want = np.column_stack([front, t + lvdt[:, 1:].mean(axis=0)])
            dn = self.tension(want) - n_now
            change = apply_frequency_response(dn - dn.mean(axis=0), fs, self.g_grid, freq_hz=f)
            delta = apply_frequency_response(
                e - change[:, 1:], fs, self.inverse.H_inv, freq_hz=self.inverse.freq_hz
            )
            front = (
                lvdt[:, 0]
                + change[:, 0]
                + apply_frequency_response(delta, fs, self.h_grid[:1], freq_hz=f)[:, 0]
            )
        return drive + gain * delta
