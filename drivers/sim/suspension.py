"""The trailer on the rig: the paper's pitch-plane sprung mass, two unsprung
masses on tyres (middle and rear axles, on the posts) and a front axle
clamped to a fixed stand, with the static equilibrium and the suspension
nonlinearity.

Coordinates follow ``docs/model.md``: ``q = [x, L*theta]`` (bounce of the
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

``(T(d) - k*d) + (c_side - c)*dd + friction*tanh(dd/v_f)``

with ``T`` the spring law and its stops (:mod:`drivers.sim.springs`),
``c_side = 2*r/(1+r)*c`` in rebound (``dd > 0``) and ``2/(1+r)*c`` in
compression, so the mean of the two equals the linear damper.

The vehicle here is the sim's truth (:func:`truth_vehicle`): the rig's
configured vehicle, or what ``driver.settings.vehicle`` makes of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.sim.settings import SuspensionSettings, VehicleTruthSettings
from drivers.sim.springs import spring_tension_deviation
from rigctl.config import VehicleConfig
from rigctl.errors import ConfigError

__all__ = [
    "GRAVITY_M_S2",
    "TrailerParameters",
    "suspension_tension_deviation",
    "trailer_parameters",
    "truth_vehicle",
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


def truth_vehicle(configured: VehicleConfig, truth: VehicleTruthSettings) -> VehicleConfig:
    """The vehicle the simulated rig carries: ``truth.override`` or the
    configured vehicle, with the truth's scale factors applied (see
    :class:`drivers.sim.settings.VehicleTruthSettings`).

    Raises
    ------
    ConfigError
        When the scaled vehicle is not a valid vehicle.
    """
    base = truth.override if truth.override is not None else configured
    if truth.is_identity:
        return base
    ks = np.asarray(truth.stiffness_scales)
    data = base.model_dump()
    data.update(
        name=f"{base.name} (sim truth)",
        mass_kg=base.mass_kg * truth.mass_scale,
        inertia_ratio=base.inertia_ratio * truth.inertia_ratio_scale,
        # k_i = m * (k_i/m): the stiffness scale on k_i, the mass scale on m
        stiffness_per_mass=tuple(
            (np.asarray(base.stiffness_per_mass) * ks / truth.mass_scale).tolist()
        ),
        damping_lambda_s=base.damping_lambda_s * truth.damping_lambda_scale,
    )
    if base.unsprung_mass_kg is not None:
        data["unsprung_mass_kg"] = tuple(
            x * truth.unsprung_mass_scale for x in base.unsprung_mass_kg
        )
    if base.tyre_stiffness_n_m is not None:
        data["tyre_stiffness_n_m"] = tuple(
            x * truth.tyre_stiffness_scale for x in base.tyre_stiffness_n_m
        )
    try:
        return VehicleConfig.model_validate(data)
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        raise ConfigError(
            f"driver.settings.vehicle (sim): the scaled vehicle is invalid: {exc}"
        ) from None


def trailer_parameters(vehicle: VehicleConfig, damping_scale: float = 1.0) -> TrailerParameters:
    """Physical parameters and static equilibrium of ``vehicle`` on the rig.

    ``damping_scale`` multiplies the suspension dampers ``c_i = lambda*k_i``
    (the dampers' condition; 0: disconnected); it does not touch the statics.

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
    c = damping_scale * vehicle.damping_lambda_s * k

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
    with plain floats; the tests compare the two. (The plant evaluates the
    spring at the deflection predicted for the middle of its step, see
    :mod:`drivers.sim.plant`.)

    Parameters
    ----------
    deflection_m, velocity_m_s : array_like
        Deflection from static (m, extension positive) and its rate (m/s),
        broadcasting against ``spring_n_m`` and ``damper_n_s_m``.
    spring_n_m, damper_n_s_m : array_like
        Linear stiffness (N/m) and damping (N s/m), the damping scale included.
    settings : SuspensionSettings
        Spring law and stops, damping asymmetry and friction.
    """
    d = np.asarray(deflection_m, dtype=float)
    v = np.asarray(velocity_m_s, dtype=float)
    c = np.asarray(damper_n_s_m, dtype=float)
    r = settings.rebound_ratio
    c_side = np.where(v > 0, 2.0 * r / (1.0 + r), 2.0 / (1.0 + r)) * c
    out = spring_tension_deviation(d, spring_n_m, settings) + (c_side - c) * v
    if settings.friction_n > 0:
        out = out + settings.friction_n * np.tanh(v / settings.friction_velocity_m_s)
    return out
