"""The trailer on the rig: the paper's pitch-plane sprung mass, two unsprung
masses on tyres (middle and rear axles, on the posts) and a front axle
clamped to a fixed stand, with the static equilibrium and the suspension
nonlinearity.

Coordinates follow ``model-notes.md``: ``q = [x, L*theta]`` (bounce of the
Cg up, pitch times wheelbase, rear up), axle points ``z_i = x + s_i*L*theta``
with ``s = (-alpha, beta, gamma)``, suspension deflection
``d_i = z_i - w_i`` (extension positive) where ``w_i`` is the axle position
(``w_1 = 0``: the stand). Per axle the spring is ``k_i = m*(k_i/m)`` and the
damper ``c_i = lambda*k_i`` (the paper's stiffness-proportional damping).

All dynamic quantities are deviations from the static equilibrium, which is
therefore the rest state by construction; the static forces are added back
where a sensor sees them (the load cells) or a nonlinearity needs them
(tyre lift-off, the actuators' load-flow relation).

The nonlinear suspension force, as a *tension* (pulls body down, axle up)
added to the linear ``k*d + c*dd``, is

``k*progression*d^3/reference^2 + (c_side - c)*dd + friction*tanh(dd/v_f)``

with ``c_side = 2*r/(1+r)*c`` in rebound (``dd > 0``) and ``2/(1+r)*c`` in
compression, so the mean of the two equals the linear damper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.sim.settings import SuspensionSettings
from rigctl.config import VehicleConfig
from rigctl.errors import ConfigError

__all__ = [
    "GRAVITY_M_S2",
    "TrailerParameters",
    "suspension_tension_deviation",
    "trailer_parameters",
]

#: Standard gravity (m/s^2).
GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class TrailerParameters:
    """Physical parameters of the trailer on the rig (SI units).

    Attributes
    ----------
    mass_kg : float
        Sprung mass m (kg).
    inertia_ratio : float
        ``I_r = I/(m L^2)``; the pitch equation in ``L*theta`` has mass ``m*I_r``.
    lever : numpy.ndarray, shape (3,)
        ``s = (-alpha, beta, gamma)``: axle position behind the Cg over L.
    spring_n_m, damper_n_s_m : numpy.ndarray, shape (3,)
        Suspension stiffness (N/m) and viscous damping (N s/m), front/middle/rear.
    unsprung_kg, tyre_n_m, tyre_n_s_m : numpy.ndarray, shape (2,)
        Middle and rear unsprung mass (kg), tyre stiffness (N/m) and damping (N s/m).
    front_unsprung_kg : float
        Front axle mass (kg), carried by the stand.
    static_suspension_n : numpy.ndarray, shape (3,)
        Static suspension force, compression positive (N).
    static_tyre_n : numpy.ndarray, shape (2,)
        Static tyre force on the middle and rear posts (N): what the load cells read at rest.
    static_stand_n : float
        Static force on the front stand (N).
    """

    mass_kg: float
    inertia_ratio: float
    lever: np.ndarray
    spring_n_m: np.ndarray
    damper_n_s_m: np.ndarray
    unsprung_kg: np.ndarray
    tyre_n_m: np.ndarray
    tyre_n_s_m: np.ndarray
    front_unsprung_kg: float
    static_suspension_n: np.ndarray
    static_tyre_n: np.ndarray
    static_stand_n: float


def trailer_parameters(vehicle: VehicleConfig) -> TrailerParameters:
    """Physical parameters and static equilibrium of ``vehicle`` on the rig.

    The static problem is statically indeterminate (three supports under a
    rigid body), so the axle loads follow from the stiffnesses: the body
    settles on the three suspensions, the middle and rear ones in series with
    their tyres, the front one on the rigid stand.

    Raises
    ------
    ConfigError
        When the vehicle lacks unsprung masses or tyres, or they are zero
        (the simulated rig needs them on the posts).
    """
    if vehicle.unsprung_mass_kg is None or vehicle.tyre_stiffness_n_m is None:
        raise ConfigError(
            f"vehicle {vehicle.name!r}: the simulated rig needs unsprung_mass_kg and "
            f"tyre_stiffness_n_m for the middle and rear axles (got "
            f"{vehicle.unsprung_mass_kg} and {vehicle.tyre_stiffness_n_m})"
        )
    mu = np.asarray(vehicle.unsprung_mass_kg, dtype=float)
    kt = np.asarray(vehicle.tyre_stiffness_n_m, dtype=float)
    ct = np.asarray(vehicle.tyre_damping_n_s_m or (0.0, 0.0, 0.0), dtype=float)
    for what, arr in (("unsprung_mass_kg", mu), ("tyre_stiffness_n_m", kt)):
        if not np.all(arr[1:] > 0):
            raise ConfigError(
                f"vehicle {vehicle.name!r}: {what} of the middle and rear axles must be > 0 "
                f"for the simulated rig, got {list(arr)}"
            )
    m = vehicle.mass_kg
    lever = np.array([-vehicle.alpha, vehicle.beta, vehicle.gamma])
    k = m * np.asarray(vehicle.stiffness_per_mass, dtype=float)
    c = vehicle.damping_lambda_s * k

    # Absolute static solve from unstretched springs: unknowns x, L*theta, w2, w3
    # (up positive); stand and posts at zero. Rows: body bounce, body pitch,
    # middle axle, rear axle force balances.
    g = GRAVITY_M_S2
    stiff = np.zeros((4, 4))
    for i in range(3):
        row = np.array([1.0, lever[i], 0.0, 0.0])
        if i > 0:
            row[1 + i] = -1.0
        # suspension tension k*d pulls the body down and the axle up
        stiff[0] -= k[i] * row
        stiff[1] -= k[i] * lever[i] * row
        if i > 0:
            stiff[1 + i] += k[i] * row
    stiff[2, 2] -= kt[1]
    stiff[3, 3] -= kt[2]
    load = np.array([m * g, 0.0, mu[1] * g, mu[2] * g])
    x, p, w2, w3 = np.linalg.solve(stiff, load)
    w = np.array([0.0, w2, w3])
    deflection = x + lever * p - w
    static_suspension = -k * deflection
    if np.any(static_suspension <= 0):
        raise ConfigError(
            f"vehicle {vehicle.name!r}: the static equilibrium puts an axle in tension "
            f"(suspension forces {static_suspension.round(1).tolist()} N); check alpha, beta, "
            f"gamma and the stiffnesses"
        )
    return TrailerParameters(
        mass_kg=m,
        inertia_ratio=vehicle.inertia_ratio,
        lever=lever,
        spring_n_m=k,
        damper_n_s_m=c,
        unsprung_kg=mu[1:].copy(),
        tyre_n_m=kt[1:].copy(),
        tyre_n_s_m=ct[1:].copy(),
        front_unsprung_kg=float(mu[0]),
        static_suspension_n=static_suspension,
        static_tyre_n=-kt[1:] * w[1:],
        static_stand_n=float(static_suspension[0] + mu[0] * g),
    )


def suspension_tension_deviation(
    deflection_m: np.ndarray,
    velocity_m_s: np.ndarray,
    spring_n_m: np.ndarray,
    damper_n_s_m: np.ndarray,
    settings: SuspensionSettings,
) -> np.ndarray:
    """Nonlinear part of the suspension tension (N), beyond ``k*d + c*dd``.

    The reference (vectorised) form of what the plant's inner loop computes
    with plain floats; the tests compare the two.

    Parameters
    ----------
    deflection_m, velocity_m_s : array_like
        Deflection from static (m, extension positive) and its rate (m/s),
        broadcasting against ``spring_n_m`` and ``damper_n_s_m``.
    spring_n_m, damper_n_s_m : array_like
        Linear stiffness (N/m) and damping (N s/m).
    settings : SuspensionSettings
        Progression, damping asymmetry and friction.
    """
    d = np.asarray(deflection_m, dtype=float)
    v = np.asarray(velocity_m_s, dtype=float)
    k = np.asarray(spring_n_m, dtype=float)
    c = np.asarray(damper_n_s_m, dtype=float)
    r = settings.rebound_ratio
    c_side = np.where(v > 0, 2.0 * r / (1.0 + r), 2.0 / (1.0 + r)) * c
    out = k * settings.progression * d**3 / settings.reference_m**2 + (c_side - c) * v
    if settings.friction_n > 0:
        out = out + settings.friction_n * np.tanh(v / settings.friction_velocity_m_s)
    return out
