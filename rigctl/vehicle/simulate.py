"""Time-domain simulation of the pitch-plane model.

The same equations as :mod:`rigctl.vehicle.response`,
``M q'' + lambda K q' + K q = W (u + lambda u')``, integrated for sampled
wheel inputs ``u = [X_F, Y_F, Z_F]``. Because the damping is proportional to
the stiffness (EQ A8), the mass-normalised modes of ``K phi = w^2 M phi``
decouple the system exactly into two single-degree-of-freedom filters::

    eta_i'' + lambda w_i^2 eta_i' + w_i^2 eta_i = (1 + lambda d/dt) phi_i^T W u

Each is discretised with a first-order hold (the input is taken as
piecewise linear between samples, which keeps the phase of sampled
sinusoids) and run with :func:`scipy.signal.lfilter`, so a record of
millions of samples costs two second-order recursions in C. The modal basis
from the symmetric eigensolver is orthogonal even for coincident modes, so
the Table 2 vehicle simulates as well as any other.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.signal

from rigctl.errors import ModelError
from rigctl.signals import Channel, TimeHistory
from rigctl.vehicle.model import PitchPlaneModel

__all__ = ["SimulationResult", "simulate", "simulate_time_history"]

#: Output channels of :func:`simulate_time_history`.
OUTPUT_CHANNELS = (
    Channel("bounce", "m", "other", "Cg bounce x"),
    Channel("pitch", "m", "other", "pitch times wheelbase L*theta"),
    Channel("front_lvdt", "m", "lvdt", "front suspension deflection X_1 (model)"),
    Channel("middle_lvdt", "m", "lvdt", "middle suspension deflection X_2 (model)"),
    Channel("rear_lvdt", "m", "lvdt", "rear suspension deflection X_3 (model)"),
)


@dataclass(frozen=True)
class SimulationResult:
    """Response of the model to sampled wheel inputs.

    Attributes
    ----------
    sample_rate_hz : float
        Sample rate of inputs and outputs (Hz).
    body : ndarray, shape (n, 2)
        ``[x, L*theta]`` (m).
    deflections : ndarray, shape (n, 3)
        Suspension deflections ``X_1, X_2, X_3`` (m), extension positive.
    """

    sample_rate_hz: float
    body: np.ndarray
    deflections: np.ndarray

    @property
    def time_s(self) -> np.ndarray:
        """Sample times (s) from 0."""
        return np.arange(self.body.shape[0]) / self.sample_rate_hz


def _modal_filters(model: PitchPlaneModel, dt: float) -> tuple[np.ndarray, list]:
    """Mass-normalised mode shapes (2, 2) and the FOH-discretised filter
    ``(b, a)`` of each mode."""
    w2, phi = scipy.linalg.eigh(model.K, model.M)
    lam = model.params.damping_lambda_s
    filters = []
    for wi2 in np.clip(w2, 0.0, None):
        num = [lam, 1.0]
        den = [1.0, lam * wi2, wi2]
        b, a, _ = scipy.signal.cont2discrete((num, den), dt, method="foh")
        filters.append((np.ravel(b), np.ravel(a)))
    return phi, filters


def simulate(
    model: PitchPlaneModel,
    wheel_inputs: Any,
    sample_rate_hz: float,
) -> SimulationResult:
    """Simulate the model from rest for sampled wheel inputs.

    Parameters
    ----------
    model : PitchPlaneModel
    wheel_inputs : array_like, shape (n, 3)
        Wheel displacements ``X_F, Y_F, Z_F`` (m) at the front, middle and
        rear axle. For the laboratory, the front column is zero (the front
        axle on the fixed stand).
    sample_rate_hz : float
        Sample rate (Hz), > 0.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ModelError
        For a bad shape, non-finite inputs or a bad sample rate.
    """
    try:
        fs = float(sample_rate_hz)
    except (TypeError, ValueError):
        raise ModelError(f"sample_rate_hz must be a number, got {sample_rate_hz!r}") from None
    if not np.isfinite(fs) or fs <= 0:
        raise ModelError(f"sample_rate_hz must be finite and > 0 Hz, got {sample_rate_hz!r}")
    u = np.asarray(wheel_inputs, dtype=float)
    if u.ndim != 2 or u.shape[1] != 3:
        raise ModelError(
            f"wheel_inputs must have shape (n_samples, 3) for X_F, Y_F, Z_F, got {u.shape}"
        )
    if u.shape[0] == 0:
        raise ModelError("wheel_inputs has no samples")
    if not np.isfinite(u).all():
        row = int(np.argwhere(~np.isfinite(u))[0, 0])
        raise ModelError(f"wheel_inputs has a non-finite sample at t = {row / fs:.6g} s")
    phi, filters = _modal_filters(model, 1.0 / fs)
    modal_force = u @ (phi.T @ model.W).T  # (n, 2): phi_i^T W u
    eta = np.column_stack(
        [scipy.signal.lfilter(b, a, modal_force[:, i]) for i, (b, a) in enumerate(filters)]
    )
    body = eta @ phi.T
    deflections = body @ model.S.T - u
    return SimulationResult(fs, body, deflections)


def simulate_time_history(
    model: PitchPlaneModel,
    inputs: TimeHistory,
    wheels: Sequence[str | None] = (None, "middle_drive", "rear_drive"),
) -> TimeHistory:
    """Simulate from a time history of wheel inputs.

    Parameters
    ----------
    model : PitchPlaneModel
    inputs : TimeHistory
        Holds the wheel displacement channels (m).
    wheels : sequence of 3 channel names or None
        The channels of ``X_F``, ``Y_F``, ``Z_F``; None means zero (the
        default: a laboratory drive file, front axle fixed).

    Returns
    -------
    TimeHistory
        Channels ``bounce``, ``pitch`` (L*theta), ``front_lvdt``,
        ``middle_lvdt``, ``rear_lvdt`` (m), same rate and start time.
    """
    if len(wheels) != 3:
        raise ModelError(f"wheels must name 3 channels (front, middle, rear), got {list(wheels)}")
    n = inputs.n_samples
    cols = []
    for name in wheels:
        if name is None:
            cols.append(np.zeros(n))
        elif name not in inputs:
            raise ModelError(
                f"input has no channel {name!r}; channels are {', '.join(inputs.names)}"
            )
        else:
            cols.append(inputs[name])
    result = simulate(model, np.column_stack(cols), inputs.sample_rate)
    return TimeHistory(
        inputs.sample_rate,
        OUTPUT_CHANNELS,
        np.column_stack([result.body, result.deflections]),
        metadata={"source": f"rigctl.vehicle.simulate ({model.params.name})"},
        start_time=inputs.start_time,
    )
