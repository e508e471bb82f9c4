"""The servohydraulic post in displacement control.

A proportional position loop drives a servo-valve modelled as a second-order
lag (natural frequency ``valve_hz``, damping ``valve_damping``); the valve
opening, scaled as the no-load piston velocity ``v_q`` (m/s), sets the
piston velocity. With loop gain ``K_v`` (1/s):

``v_q'' = w_v^2*(K_v*(r(t - delay) - a) - v_q) - 2*zeta*w_v*v_q'``,
``a' = v_q * load_factor``  (clipped at the velocity limit and the end stops)

so the closed loop is ``T(s) = K_v / (s*(s^2/w_v^2 + 2*zeta*s/w_v + 1) + K_v)``
times the transport delay. :func:`loop_gain_for_bandwidth` chooses ``K_v``
for the requested -3 dB frequency.

The post is loaded by the wheel force through the valve's load-flow
relation: the flow, hence the velocity, scales with the square root of the
pressure drop across the metering edge,
``sqrt((F_cap - sign(v)*F)/(F_cap0 - sign(v)*F0))``, normalised to one at the
static load ``F0`` and full supply pressure, so that the loop is tuned at the
static load (as a lab tunes it) and a pressure drop (``F_cap < F_cap0``)
slows or stalls it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from drivers.sim.settings import ActuatorSettings
from rigctl.errors import ConfigError

__all__ = ["closed_loop_response", "load_flow_factor", "loop_gain_for_bandwidth"]


def _open_valve(settings: ActuatorSettings, s: np.ndarray) -> np.ndarray:
    wv = 2.0 * math.pi * settings.valve_hz
    return s * s / wv**2 + 2.0 * settings.valve_damping * s / wv + 1.0


def closed_loop_response(
    settings: ActuatorSettings,
    freq_hz: np.ndarray,
    *,
    loop_gain: float | None = None,
    include_delay: bool = True,
) -> np.ndarray:
    """Complex response of actuator position to command at ``freq_hz`` (Hz),
    unloaded (the load-flow factor at one).

    Parameters
    ----------
    settings : ActuatorSettings
        Valve, bandwidth and delay.
    freq_hz : array_like
        Frequencies (Hz).
    loop_gain : float, optional
        ``K_v`` (1/s); default from :func:`loop_gain_for_bandwidth`.
    include_delay : bool
        Multiply by the transport delay ``exp(-j*w*delay_s)``.
    """
    kv = loop_gain_for_bandwidth(settings) if loop_gain is None else loop_gain
    s = 2j * math.pi * np.asarray(freq_hz, dtype=float)
    t = kv / (s * _open_valve(settings, s) + kv)
    if include_delay:
        t = t * np.exp(-s * settings.delay_s)
    return t


def loop_gain_for_bandwidth(settings: ActuatorSettings) -> float:
    """Position-loop gain ``K_v`` (1/s) that puts ``|T|`` at -3 dB at
    ``settings.bandwidth_hz`` (the delay does not change the magnitude).

    Raises
    ------
    ConfigError
        When no gain reaches the bandwidth without the loop resonating
        (more than 1 dB of peaking).
    """
    target = 1.0 / math.sqrt(2.0)
    s_bw = 2j * math.pi * settings.bandwidth_hz
    den = s_bw * _open_valve(settings, np.asarray(s_bw))

    def excess(kv: float) -> float:
        return abs(kv / (den + kv)) - target

    hi = 2.0 * math.pi * settings.valve_hz * 4.0
    if excess(hi) < 0:
        raise ConfigError(
            f"sim actuator: no position-loop gain reaches {settings.bandwidth_hz} Hz with a "
            f"{settings.valve_hz} Hz valve; raise valve_hz or lower bandwidth_hz"
        )
    kv = float(brentq(excess, 1e-6, hi, xtol=1e-10))
    f = np.linspace(0.0, 2.0 * settings.valve_hz, 2001)[1:]
    peak = np.abs(closed_loop_response(settings, f, loop_gain=kv, include_delay=False)).max()
    if peak > 10 ** (1.0 / 20.0):
        raise ConfigError(
            f"sim actuator: a {settings.bandwidth_hz} Hz loop on a {settings.valve_hz} Hz valve "
            f"(damping {settings.valve_damping}) resonates ({20 * math.log10(peak):.1f} dB peak); "
            f"raise valve_hz or valve_damping"
        )
    return kv


def load_flow_factor(
    velocity_m_s: np.ndarray,
    force_n: np.ndarray,
    capacity_n: float,
    static_force_n: float,
    nominal_capacity_n: float,
) -> np.ndarray:
    """Velocity scale of the load-flow relation (dimensionless, >= 0).

    Reference (vectorised) form of what the plant's inner loop computes.

    Parameters
    ----------
    velocity_m_s : array_like
        Commanded (no-load) piston velocity (m/s); its sign picks the metering edge.
    force_n : array_like
        Force the post carries (the wheel force, compression positive) (N).
    capacity_n : float
        Present force capacity: supply pressure times area (N).
    static_force_n, nominal_capacity_n : float
        Where the factor is one: the static load at full pressure (N).
    """
    v = np.asarray(velocity_m_s, dtype=float)
    f = np.asarray(force_n, dtype=float)
    up = v > 0
    num = np.where(up, capacity_n - f, capacity_n + f)
    den = np.where(up, nominal_capacity_n - static_force_n, nominal_capacity_n + static_force_n)
    return np.sqrt(np.maximum(num, 0.0) / den)
