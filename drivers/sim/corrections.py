"""The simulated rig's nonlinear corrections as its inner loop needs them:
the constants of the spring law and stops, dampers, friction, tyres, valve
load-flow and post limits (:func:`loop_constants`), and the checks that the
settings keep the explicit corrections stable and the statics physical
(:func:`check_corrections`).

The corrections are explicit (evaluated at the start of a step, held over
it), so a stiff or abrupt one must stay well inside the step's stability
bound on the lightest mass it acts on: friction is a damper of slope
``F/v_f`` (``slope*h/m <= 0.5``); a bump stop and a tyre's lift-off are
stiffnesses (``k*h^2/m <= 1/4``, i.e. ``w*h <= 0.5``, a quarter of the bound
of the mid-step spring evaluation, see :mod:`drivers.sim.plant`).
"""

from __future__ import annotations

import math

import numpy as np

from drivers.sim.settings import SimSettings
from drivers.sim.springs import AIR_TANGENT_RATIO, air_static_force_n
from drivers.sim.suspension import GRAVITY_M_S2, TrailerParameters
from rigctl.errors import ConfigError

__all__ = ["EXPLICIT_STIFFNESS_LIMIT", "check_corrections", "loop_constants", "stop_tension"]

#: Largest ``k*h^2/m`` of an explicitly treated stiffness (stops, lift-off).
EXPLICIT_STIFFNESS_LIMIT = 0.25
_LAWS = {"linear": 0, "cubic": 1, "air": 2}


def loop_constants(
    settings: SimSettings,
    tp: TrailerParameters,
    *,
    platen_kg: tuple[float, float],
    step_s: float,
    velocity_limit_m_s: np.ndarray,
    end_stop_m: np.ndarray,
) -> tuple:
    """The floats of the inner loop, in the order
    :meth:`drivers.sim.plant.SimulatedRig._advance` unpacks them.

    Raises
    ------
    ConfigError
        When the actuators cannot carry the static wheel and platen loads.
    """
    sus = settings.suspension
    nonlinear = settings.nonlinear
    k, c = tp.spring_n_m, tp.damper_n_s_m
    r = sus.rebound_ratio
    reb, com = 2.0 * r / (1.0 + r) - 1.0, 2.0 / (1.0 + r) - 1.0
    f02, f03 = tp.static_tyre_n.tolist()
    mp2, mp3 = platen_kg
    # the piston carries the tyre and the platen (its weight and its inertia)
    p02, p03 = f02 + mp2 * GRAVITY_M_S2, f03 + mp3 * GRAVITY_M_S2
    cap0 = settings.actuator.force_capacity_n
    if cap0 <= max(p02, p03):
        raise ConfigError(
            f"driver.settings.actuator.force_capacity_n={cap0} N cannot carry the static "
            f"wheel loads {round(p02)} N and {round(p03)} N (platens included)"
        )
    law = _LAWS[sus.spring_law] if nonlinear else 0
    if law == 1:
        law_k = (k * sus.progression / sus.reference_m**2).tolist()
    elif law == 2:
        law_k = air_static_force_n(k, sus).tolist()  # P0 = k*h/n per axle
    else:
        law_k = [0.0, 0.0, 0.0]
    # the air law's tangent below AIR_TANGENT_RATIO: deviation = a + b*d
    xt, n_air, h_air = AIR_TANGENT_RATIO, sus.polytropic_index, sus.air_height_m
    slope = k * xt ** -(n_air + 1.0)
    tan_a = (np.asarray(law_k) * (1.0 - xt**-n_air) + slope * h_air * (1.0 - xt)).tolist()
    tan_b = (slope - k).tolist()
    lo = -sus.bump_clearance_m if sus.bump_clearance_m is not None else -math.inf
    hi = sus.rebound_clearance_m if sus.rebound_clearance_m is not None else math.inf
    stop = (lo, hi, sus.stop_stiffness_n_m, sus.stop_onset_m)
    return (
        nonlinear,
        law,
        nonlinear and sus.has_stops,
        0.5 * step_s,
        1.0 / step_s,
        *law_k,
        *k.tolist(),
        1.0 / h_air,
        -n_air,
        xt,
        *tan_a,
        *tan_b,
        stop,
        *(c * reb).tolist(),
        *(c * com).tolist(),
        sus.friction_n if nonlinear else 0.0,
        1.0 / sus.friction_velocity_m_s,
        f02,
        f03,
        *tp.tyre_n_m.tolist(),
        *tp.tyre_n_s_m.tolist(),
        cap0,
        1.0 / (cap0 - p02),
        1.0 / (cap0 - p03),
        1.0 / (cap0 + p02),
        1.0 / (cap0 + p03),
        mp2,
        mp3,
        mp2 * GRAVITY_M_S2,
        mp3 * GRAVITY_M_S2,
        *velocity_limit_m_s.tolist(),
        *end_stop_m.tolist(),
    )


def stop_tension(d: float, stop: tuple[float, float, float, float]) -> float:
    """Tension (N) a bump (``d <= lo``) or rebound (``d >= hi``) stop adds at
    deflection ``d`` (m): :func:`drivers.sim.springs.stop_force` with floats,
    for the inner loop (called only in contact)."""
    lo, hi, ks, onset = stop
    p = lo - d if d <= lo else d - hi
    f = (ks * p * p / (2.0 * onset) if p < onset else ks * (p - 0.5 * onset)) if onset else ks * p
    return -f if d <= lo else f


def check_corrections(settings: SimSettings, tp: TrailerParameters, step_s: float) -> None:
    """Refuse settings whose explicit corrections the step cannot carry, or
    an air spring that cannot carry the static loads.

    Raises
    ------
    ConfigError
        Naming the setting, the value and what would be accepted.
    """
    if not settings.nonlinear:
        return
    _check_friction(settings, tp, step_s)
    _check_stiffness(settings, tp, step_s)
    _check_air_law(settings, tp)


def _check_friction(settings: SimSettings, tp: TrailerParameters, step_s: float) -> None:
    sus = settings.suspension
    if sus.friction_n <= 0:
        return
    lightest = float(tp.unsprung_kg.min())
    slope = sus.friction_n / sus.friction_velocity_m_s
    if slope * step_s / lightest > 0.5:
        needed = sus.friction_n * step_s / (0.5 * lightest)
        raise ConfigError(
            f"driver.settings.suspension: friction_n={sus.friction_n} N over "
            f"friction_velocity_m_s={sus.friction_velocity_m_s} m/s is too abrupt for "
            f"a {step_s * 1e3:.3g} ms step; raise friction_velocity_m_s to at least "
            f"{needed:.3g} m/s or internal_rate_hz"
        )


def _check_stiffness(settings: SimSettings, tp: TrailerParameters, step_s: float) -> None:
    sus = settings.suspension
    h2 = step_s**2
    lightest = float(tp.unsprung_kg.min())
    if sus.has_stops and sus.stop_stiffness_n_m * h2 / lightest > EXPLICIT_STIFFNESS_LIMIT:
        top = EXPLICIT_STIFFNESS_LIMIT * lightest / h2
        raise ConfigError(
            f"driver.settings.suspension: stop_stiffness_n_m={sus.stop_stiffness_n_m:g} "
            f"N/m is too stiff for a {step_s * 1e3:.3g} ms step on a {lightest:g} kg axle; "
            f"at most {top:.3g} N/m, or raise internal_rate_hz"
        )
    for j, axle in enumerate(("middle", "rear")):
        kt, mu = tp.tyre_n_m[j], tp.unsprung_kg[j]
        if kt * h2 / mu > EXPLICIT_STIFFNESS_LIMIT:
            rate = math.sqrt(kt / mu / EXPLICIT_STIFFNESS_LIMIT)
            raise ConfigError(
                f"sim: the {axle} tyre ({kt:g} N/m on {mu:g} kg) is too stiff for a "
                f"{step_s * 1e3:.3g} ms step (lift-off is explicit); set "
                f"driver.settings.internal_rate_hz to at least {math.ceil(rate)} Hz"
            )


def _check_air_law(settings: SimSettings, tp: TrailerParameters) -> None:
    """``P0 = k*h/n`` (absolute static pressure times area) must exceed the
    static suspension force: the gauge pressure is positive."""
    sus = settings.suspension
    if sus.spring_law != "air":
        return
    if np.any(air_static_force_n(tp.spring_n_m, sus) <= tp.static_suspension_n):
        need = float(np.max(sus.polytropic_index * tp.static_suspension_n / tp.spring_n_m))
        raise ConfigError(
            f"driver.settings.suspension: an air spring of air_height_m={sus.air_height_m} m "
            f"(polytropic_index {sus.polytropic_index}) at the vehicle's stiffness would need "
            f"a gauge pressure below zero to carry the static loads "
            f"{tp.static_suspension_n.round(0).tolist()} N; air_height_m must exceed {need:.3g} m"
        )
