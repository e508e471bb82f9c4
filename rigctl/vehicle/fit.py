"""Fitting the model to measured shaker drives and suspension deflections.

The paper's Table 3 step ("It is possible to use this fit between the model
response and the actual vehicle response to optimise the values of the
model parameters"): keep the geometry from the axle loads, and adjust
``I_r``, ``k_i/m`` and ``lambda`` so that the model, driven by the measured
shaker displacements with the front axle fixed, reproduces the measured
middle and rear (optionally front) deflections.

The residual is in the time domain: the model response is computed by
:func:`rigctl.vehicle.simulate.simulate` (two second-order recursions, fast
for long records) and compared sample by sample, each channel normalised by
its RMS, after an optional settling time. Least squares in the time domain is
equivalent to a frequency-domain fit weighted by the drive spectrum, and
needs no FRF estimate (so no leakage or coherence choices). Parameters are
optimised as logarithms, which keeps them positive and evenly scaled.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize

from rigctl.errors import ModelError
from rigctl.signals import TimeHistory
from rigctl.vehicle.model import PitchPlaneModel
from rigctl.vehicle.params import VehicleParameters
from rigctl.vehicle.simulate import simulate

__all__ = ["FitResult", "fit_lab_response", "fit_lab_time_histories"]


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit_lab_response`.

    Attributes
    ----------
    parameters : VehicleParameters
        The optimised parameters (geometry and mass as in ``initial``).
    initial : VehicleParameters
        The starting point.
    relative_rms_error : tuple of float
        Per fitted deflection channel, ``rms(model - measured)/rms(measured)``
        at the optimum.
    initial_relative_rms_error : tuple of float
        The same at the starting point.
    n_evaluations : int
        Model simulations used.
    success : bool
        The optimiser's convergence flag.
    message : str
        The optimiser's message.
    """

    parameters: VehicleParameters
    initial: VehicleParameters
    relative_rms_error: tuple[float, ...]
    initial_relative_rms_error: tuple[float, ...]
    n_evaluations: int
    success: bool
    message: str


def _pack(p: VehicleParameters, equal_tandem: bool, fit_damping: bool) -> np.ndarray:
    k = p.stiffness_per_mass
    values = [p.inertia_ratio, k[0], k[1]] + ([] if equal_tandem else [k[2]])
    if fit_damping:
        values.append(p.damping_lambda_s)
    return np.log(np.asarray(values, dtype=float))


def _unpack(
    x: np.ndarray, base: VehicleParameters, equal_tandem: bool, fit_damping: bool
) -> VehicleParameters:
    v = np.exp(x)
    k3 = v[2] if equal_tandem else v[3]
    lam = v[-1] if fit_damping else base.damping_lambda_s
    return base.with_values(
        inertia_ratio=float(v[0]),
        stiffness_per_mass=(float(v[1]), float(v[2]), float(k3)),
        damping_lambda_s=float(lam),
    )


def fit_lab_response(
    drives: Any,
    deflections: Any,
    sample_rate_hz: float,
    initial: VehicleParameters,
    *,
    deflection_axles: Sequence[str] = ("middle", "rear"),
    equal_tandem: bool = False,
    fit_damping: bool = True,
    settle_s: float = 0.0,
) -> FitResult:
    """Fit ``I_r``, ``k_i/m`` and ``lambda`` to a laboratory measurement.

    Parameters
    ----------
    drives : array_like, shape (n, 2)
        Measured middle and rear shaker displacements ``Y_F, Z_F`` (m); the
        front axle is on the fixed stand.
    deflections : array_like, shape (n, len(deflection_axles))
        Measured suspension deflections (m), extension positive, zero mean
        about the static position.
    sample_rate_hz : float
        Sample rate of both (Hz).
    initial : VehicleParameters
        Starting point; its geometry and mass are kept. ``damping_lambda_s``
        must be > 0 when ``fit_damping``.
    deflection_axles : sequence of {"front", "middle", "rear"}
        Which deflections the columns of ``deflections`` are.
    equal_tandem : bool
        Constrain ``k_2 = k_3`` (as in the paper's Tables 2 and 3).
    fit_damping : bool
        Fit ``lambda`` too (else keep the initial value).
    settle_s : float
        Leading time (s) left out of the residual, for records that do not
        start from rest.

    Returns
    -------
    FitResult

    Raises
    ------
    ModelError
        For mismatched shapes, too short records or a bad starting point.
    """
    y = np.asarray(drives, dtype=float)
    d = np.asarray(deflections, dtype=float)
    axles = list(deflection_axles)
    index = {"front": 0, "middle": 1, "rear": 2}
    unknown = [a for a in axles if a not in index]
    if unknown or not axles or len(set(axles)) != len(axles):
        raise ModelError(
            f"deflection_axles must be distinct names from front, middle, rear, got {axles}"
        )
    if y.ndim != 2 or y.shape[1] != 2:
        raise ModelError(f"drives must have shape (n_samples, 2) for Y_F, Z_F, got {y.shape}")
    if d.ndim == 1 and len(axles) == 1:
        d = d[:, None]
    if d.ndim != 2 or d.shape != (y.shape[0], len(axles)):
        raise ModelError(
            f"deflections must have shape ({y.shape[0]}, {len(axles)}) to match the drives "
            f"and deflection_axles {axles}, got {d.shape}"
        )
    if not (np.isfinite(y).all() and np.isfinite(d).all()):
        raise ModelError("drives and deflections must be finite")
    if not (np.isfinite(settle_s) and settle_s >= 0):
        raise ModelError(f"settle_s must be finite and >= 0 s, got {settle_s}")
    if fit_damping and initial.damping_lambda_s <= 0:
        raise ModelError(
            "initial damping_lambda_s must be > 0 s to fit the damping (it is optimised as a "
            "logarithm); give a starting guess such as 0.01 s"
        )
    first = round(settle_s * float(sample_rate_hz))
    if y.shape[0] - first < 10:
        raise ModelError(
            f"only {y.shape[0] - first} samples after settle_s = {settle_s} s; the record is "
            f"too short to fit"
        )
    measured = d[first:]
    scale = np.sqrt(np.mean(measured**2, axis=0))
    if not (scale > 0).all():
        raise ModelError(f"a measured deflection channel of {axles} is identically zero")
    wheel = np.column_stack([np.zeros(y.shape[0]), y])
    cols = [index[a] for a in axles]
    n_eval = 0

    def residual(x: np.ndarray) -> np.ndarray:
        nonlocal n_eval
        n_eval += 1
        try:
            model = PitchPlaneModel(_unpack(x, initial, equal_tandem, fit_damping))
        except ModelError:  # the optimiser wandered out of the valid region
            return np.full(measured.size, 1e3)
        sim = simulate(model, wheel, sample_rate_hz).deflections[first:, cols]
        return ((sim - measured) / scale).ravel()

    x0 = _pack(initial, equal_tandem, fit_damping)
    r0 = residual(x0).reshape(measured.shape)
    sol = scipy.optimize.least_squares(residual, x0, method="lm", x_scale=1.0)
    best = _unpack(sol.x, initial, equal_tandem, fit_damping)
    r = sol.fun.reshape(measured.shape)
    return FitResult(
        parameters=best,
        initial=initial,
        relative_rms_error=tuple(np.sqrt(np.mean(r**2, axis=0)).tolist()),
        initial_relative_rms_error=tuple(np.sqrt(np.mean(r0**2, axis=0)).tolist()),
        n_evaluations=n_eval,
        success=bool(sol.success),
        message=str(sol.message),
    )


def fit_lab_time_histories(
    drive: TimeHistory,
    response: TimeHistory,
    initial: VehicleParameters,
    *,
    drive_channels: Sequence[str] = ("middle_drive", "rear_drive"),
    response_channels: Sequence[str] = ("middle_lvdt", "rear_lvdt"),
    **options: Any,
) -> FitResult:
    """:func:`fit_lab_response` from time histories (a drive file and a
    recording of the same run, aligned at sample 0).

    ``response_channels`` are mapped to axles by their prefix (``front_``,
    ``middle_``, ``rear_``); other options are passed on.
    """
    if drive.sample_rate != response.sample_rate:
        raise ModelError(
            f"drive and response sample rates differ: {drive.sample_rate} Hz vs "
            f"{response.sample_rate} Hz"
        )
    for th, names, what in (
        (drive, drive_channels, "drive"),
        (response, response_channels, "response"),
    ):
        missing = [n for n in names if n not in th]
        if missing:
            raise ModelError(
                f"{what} has no channel {missing[0]!r}; channels are {', '.join(th.names)}"
            )
    axles = []
    for name in response_channels:
        axle = name.split("_", 1)[0]
        if axle not in ("front", "middle", "rear"):
            raise ModelError(
                f"response channel {name!r} does not start with front_, middle_ or rear_"
            )
        axles.append(axle)
    n = min(drive.n_samples, response.n_samples)
    y = np.column_stack([drive[c][:n] for c in drive_channels])
    d = np.column_stack([response[c][:n] for c in response_channels])
    return fit_lab_response(y, d, drive.sample_rate, initial, deflection_axles=axles, **options)
