"""Spring laws of the simulated suspensions and their bump stops.

A suspension's spring is described by its tension ``T(d)`` (N, pulls body
and axle together) as a function of the deflection ``d`` from the static
ride height (m, extension positive), relative to the static force, so that
``T(0) = 0`` and ``T'(0) = k``: every law has the vehicle's linear stiffness
``k`` at rest, and the linear model of :mod:`drivers.sim.linear` is its
small-deflection limit. The plant adds ``T(d) - k*d`` to the linear spring
(:func:`spring_tension_deviation`).

Laws (``suspension.spring_law``):

``linear``
    ``T = k*d``.
``cubic``
    A progressive steel or composite spring, symmetric in bump and rebound:
    ``T = k*d*(1 + progression*(d/reference_m)^2)``.
``air``
    An air spring: a gas column of effective height ``h = V/A``
    (``air_height_m``, the gas volume over the effective area, including an
    auxiliary reservoir) compressed polytropically (``p*V^n`` constant,
    ``polytropic_index`` n: 1 isothermal, 1.4 adiabatic; ~1.3 at ride
    frequencies, where the gas exchanges some heat with the walls). With the
    absolute static pressure ``p0`` the force is ``A*(p - p_atm)`` and
    ``p = p0*(1 + d/h)^-n``, so relative to static
    ``T = P0*(1 - (1 + d/h)^-n)`` with ``P0 = p0*A = k*h/n`` (from
    ``T'(0) = k``). It hardens in bump and softens in rebound, unlike the
    cubic. ``P0`` must exceed the static suspension force (the gauge
    pressure is positive); the plant checks it. Beyond 3/4 of the gas column
    compressed the law continues along its tangent (no singularity; a real
    spring sits on its bump stop long before).

Bump stops combine with any law: a rubber stop in compression
(``bump_clearance_m`` from the static ride height) and a rebound stop (the
rebound strap or the damper's end stop, ``rebound_clearance_m``), each
pushing back with ``stop_stiffness_n_m`` after a soft onset: over the first
``stop_onset_m`` of penetration ``p`` the stiffness rises linearly from zero
(force ``ks*p^2/(2*onset)``), then stays at ``ks`` (force
``ks*(p - onset/2)``); the force and its slope are continuous, as a rubber
stop's are. ``stop_onset_m = 0`` is a hard stop.

The same laws appear twice: vectorised here (the reference the tests use)
and with plain floats in the plant's inner loop.
"""

from __future__ import annotations

import numpy as np

from drivers.sim.settings import SuspensionSettings

__all__ = [
    "AIR_TANGENT_RATIO",
    "air_static_force_n",
    "spring_tension",
    "spring_tension_deviation",
    "stop_force",
]

#: The air law follows its tangent where ``1 + d/h`` falls below this (3/4 of
#: the gas column compressed): the polytropic law is singular at ``d = -h``.
AIR_TANGENT_RATIO = 0.25


def stop_force(penetration_m: np.ndarray, settings: SuspensionSettings) -> np.ndarray:
    """Force of a bump or rebound stop (N, pushing out of the stop, >= 0).

    Parameters
    ----------
    penetration_m : array_like
        How far the suspension is past the stop's clearance (m); <= 0: no contact.
    settings : SuspensionSettings
        ``stop_stiffness_n_m`` and ``stop_onset_m``.
    """
    p = np.maximum(np.asarray(penetration_m, dtype=float), 0.0)
    ks, onset = settings.stop_stiffness_n_m, settings.stop_onset_m
    if onset == 0.0:
        return ks * p
    return np.where(p < onset, ks * p * p / (2.0 * onset), ks * (p - 0.5 * onset))


def air_static_force_n(spring_n_m: np.ndarray, settings: SuspensionSettings) -> np.ndarray:
    """``P0 = p0*A = k*h/n`` (N): the absolute static pressure times the
    effective area of the air law with stiffness ``spring_n_m`` (N/m) at rest."""
    k = np.asarray(spring_n_m, dtype=float)
    return k * settings.air_height_m / settings.polytropic_index


def spring_tension(
    deflection_m: np.ndarray, spring_n_m: np.ndarray, settings: SuspensionSettings
) -> np.ndarray:
    """Spring tension relative to static (N) of the law and the stops.

    Parameters
    ----------
    deflection_m : array_like
        Deflection from the static ride height (m, extension positive),
        broadcasting against ``spring_n_m``.
    spring_n_m : array_like
        Linear stiffness at rest (N/m).
    settings : SuspensionSettings
        ``spring_law`` and its parameters, the stops.

    Returns
    -------
    numpy.ndarray
        ``T(d)`` (N): zero at rest, slope ``k`` there (stops not in contact).
    """
    d = np.asarray(deflection_m, dtype=float)
    k = np.asarray(spring_n_m, dtype=float)
    law = settings.spring_law
    if law == "linear":
        out = k * d
    elif law == "cubic":
        out = k * d * (1.0 + settings.progression * (d / settings.reference_m) ** 2)
    else:
        h, n = settings.air_height_m, settings.polytropic_index
        p0a = air_static_force_n(k, settings)
        x = 1.0 + d / h
        xt = AIR_TANGENT_RATIO
        on_law = p0a * (1.0 - np.maximum(x, xt) ** -n)
        # tangent continuation: slope dT/dd = k * x^-(n+1)
        tangent = p0a * (1.0 - xt**-n) + k * xt ** -(n + 1.0) * (d + h * (1.0 - xt))
        out = np.where(x >= xt, on_law, tangent)
    if settings.bump_clearance_m is not None:
        out = out - stop_force(-settings.bump_clearance_m - d, settings)
    if settings.rebound_clearance_m is not None:
        out = out + stop_force(d - settings.rebound_clearance_m, settings)
    return out


def spring_tension_deviation(
    deflection_m: np.ndarray, spring_n_m: np.ndarray, settings: SuspensionSettings
) -> np.ndarray:
    """``T(d) - k*d`` (N): what the spring law and stops add to the linear spring."""
    d = np.asarray(deflection_m, dtype=float)
    return spring_tension(d, spring_n_m, settings) - np.asarray(spring_n_m, dtype=float) * d
