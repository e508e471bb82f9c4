"""The simulated rig's linear part: the continuous state-space model of the
trailer on two position-controlled posts, its exact discretisation, and the
matrices that turn a recorded state into sensor readings.

State (deviations from static equilibrium, see :mod:`drivers.sim.suspension`
and :mod:`drivers.sim.actuator`):
``[x, L*theta, w2, w3, x', (L*theta)', w2', w3', a2, a3, vq2, vq3, vq2', vq3']``
(body bounce and pitch times wheelbase, axle positions, post positions
relative to home, valve flow velocities). Inputs:
``[r2, r3, n1, n2, n3, t2, t3, dv2, dv3, pa2, pa3]``: the delayed post
commands relative to home, and the nonlinear corrections the plant adds
(suspension tension beyond ``k*d + c*dd``, tyre force removed by lift-off,
post velocity beyond the linear valve flow), and the posts' mean
acceleration over the step just ended, ``pa_j``, which moves nothing: it is
there for the sensors. The equations, per unit of each quantity:

``m x'' = -sum T_i``, ``m I_r (L theta)'' = -sum s_i T_i``,
``m_j w_j'' = T_j + F_tj``, ``a_j' = vq_j + dv_j``,
``vq_j'' = w_v^2 (K_v (r_j - a_j) - vq_j) - 2 zeta w_v vq_j'``

with ``T_i = k_i d_i + c_i d_i' + n_i`` and
``F_tj = kt_j (a_j - w_j) + ct_j (a_j' - w_j') + t_j``.

The post's acceleration as its sensors see it is the mean over the step,
``pa_j = (a_j'(t) - a_j'(t - h))/h``: the command is a staircase, so the
instantaneous acceleration carries a sawtooth at the step rate (each step
of the command kicks the valve) that a sample at the step's start would
alias; an accelerometer behind its anti-alias filter sees the mean. It
includes the velocity corrections (load-flow, limits, end stops). A load
cell sits between the actuator rod and the platen, so it carries the tyre
force and accelerates the platen (mass ``mp_j``): it reads
``F_tj + mp_j pa_j`` (compression positive, acceleration up positive; the
platen's weight is tared, as a lab zeroes the cells before the vehicle is
driven on). The valve's load-flow relation sees the platen's inertia with
the flow's rate ``vq_j'`` instead (a state, so no loop through the
correction).

The discretisation holds the inputs over a step (zero-order hold) and is
exact for that: ``[s_next; u] = expm([[A, B], [0, 0]] h) [s; u]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from drivers.sim.sensors import Quantity
from drivers.sim.settings import ActuatorSettings
from drivers.sim.suspension import TrailerParameters

__all__ = [
    "INPUT_NAMES",
    "N_QUANTITIES",
    "POST_STATE",
    "STATE_NAMES",
    "LinearRig",
    "linear_rig",
]

STATE_NAMES = (
    "x",
    "pitch_l",
    "w2",
    "w3",
    "x_dot",
    "pitch_l_dot",
    "w2_dot",
    "w3_dot",
    "a2",
    "a3",
    "vq2",
    "vq3",
    "vq2_dot",
    "vq3_dot",
)
INPUT_NAMES = ("r2", "r3", "n1", "n2", "n3", "t2", "t3", "dv2", "dv3", "pa2", "pa3")
#: Index of the middle post's position in the state (the rear one follows).
POST_STATE = STATE_NAMES.index("a2")
#: Quantities the nonlinear corrections need after each step: deflections,
#: their rates, linear dynamic tyre forces, post positions, valve flows and
#: their rates (the platen's acceleration that the valve works against).
N_QUANTITIES = 14
_NS, _NU = len(STATE_NAMES), len(INPUT_NAMES)


@dataclass(frozen=True)
class LinearRig:
    """Matrices of the linear part.

    Attributes
    ----------
    a, b : numpy.ndarray
        Continuous model ``s' = a s + b u``, shapes (14, 14) and (14, 11)
        (the columns of ``pa2, pa3`` are zero).
    step : numpy.ndarray, shape (28, 25)
        Maps the work row ``[u, s]`` to ``[s_next, q_next]`` over one step,
        ``q`` being the :data:`N_QUANTITIES` quantities.
    readings : numpy.ndarray, shape (n_channels, 25)
        True readings of a recorded row ``[u, s]``: ``readings @ row + static``.
    static : numpy.ndarray, shape (n_channels,)
        Reading at rest (static wheel loads, home positions); NaN for a
        channel the sim does not measure.
    """

    a: np.ndarray
    b: np.ndarray
    step: np.ndarray
    readings: np.ndarray
    static: np.ndarray


def _derivative(
    tp: TrailerParameters, act: ActuatorSettings, kv: float, s: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Linear state derivative for states ``s`` (14, n) and inputs ``u`` (9, n)."""
    x, p, w2, w3, xd, pd, w2d, w3d, a2, a3, q2, q3, q2d, q3d = s
    r2, r3, n1, n2, n3, t2, t3, dv2, dv3, _pa2, _pa3 = u
    lev, k, c = tp.lever, tp.spring_n_m, tp.damper_n_s_m
    d = (x + lev[0] * p, x + lev[1] * p - w2, x + lev[2] * p - w3)
    dd = (xd + lev[0] * pd, xd + lev[1] * pd - w2d, xd + lev[2] * pd - w3d)
    tension = [k[i] * d[i] + c[i] * dd[i] + n for i, n in enumerate((n1, n2, n3))]
    ad2, ad3 = q2 + dv2, q3 + dv3
    ft2 = tp.tyre_n_m[0] * (a2 - w2) + tp.tyre_n_s_m[0] * (ad2 - w2d) + t2
    ft3 = tp.tyre_n_m[1] * (a3 - w3) + tp.tyre_n_s_m[1] * (ad3 - w3d) + t3
    m = tp.mass_kg
    xdd = -(tension[0] + tension[1] + tension[2]) / m
    pdd = -sum(lev[i] * tension[i] for i in range(3)) / (m * tp.inertia_ratio)
    w2dd = (tension[1] + ft2) / tp.unsprung_kg[0]
    w3dd = (tension[2] + ft3) / tp.unsprung_kg[1]
    wv = 2.0 * math.pi * act.valve_hz
    q2dd = wv * wv * (kv * (r2 - a2) - q2) - 2.0 * act.valve_damping * wv * q2d
    q3dd = wv * wv * (kv * (r3 - a3) - q3) - 2.0 * act.valve_damping * wv * q3d
    return np.array([xd, pd, w2d, w3d, xdd, pdd, w2dd, w3dd, ad2, ad3, q2d, q3d, q2dd, q3dd])


def _quantity_matrices(tp: TrailerParameters) -> tuple[np.ndarray, np.ndarray]:
    """``q = cq @ s + dq @ u`` (the inputs enter through the post velocity)."""
    cq = np.zeros((N_QUANTITIES, _NS))
    dq = np.zeros((N_QUANTITIES, _NU))
    lev = tp.lever
    cq[0, [0, 1]] = 1.0, lev[0]
    cq[1, [0, 1, 2]] = 1.0, lev[1], -1.0
    cq[2, [0, 1, 3]] = 1.0, lev[2], -1.0
    cq[3, [4, 5]] = 1.0, lev[0]
    cq[4, [4, 5, 6]] = 1.0, lev[1], -1.0
    cq[5, [4, 5, 7]] = 1.0, lev[2], -1.0
    for j in range(2):
        kt, ct = tp.tyre_n_m[j], tp.tyre_n_s_m[j]
        cq[6 + j, [8 + j, 2 + j, 10 + j, 6 + j]] = kt, -kt, ct, -ct
        dq[6 + j, 7 + j] = ct
        cq[8 + j, 8 + j] = 1.0
        cq[10 + j, 10 + j] = 1.0
        cq[12 + j, 12 + j] = 1.0
    return cq, dq


def linear_rig(
    tp: TrailerParameters,
    act: ActuatorSettings,
    *,
    loop_gain: float,
    step_s: float,
    quantities: list[Quantity],
    home_m: np.ndarray,
    platen_kg: tuple[float, float] = (0.0, 0.0),
) -> LinearRig:
    """Build the linear part for an integration step of ``step_s`` (s).

    Parameters
    ----------
    tp : TrailerParameters
        The trailer and its static equilibrium.
    act : ActuatorSettings
        Valve dynamics.
    loop_gain : float
        Position-loop gain ``K_v`` (1/s).
    step_s : float
        Integration step (s).
    quantities : list of Quantity
        What each channel measures.
    home_m : numpy.ndarray, shape (2,)
        Post home positions (m).
    platen_kg : tuple of 2 float
        Platen mass of each post (kg), above its load cell.
    """
    a = _derivative(tp, act, loop_gain, np.eye(_NS), np.zeros((_NU, _NS)))
    b = _derivative(tp, act, loop_gain, np.zeros((_NS, _NU)), np.eye(_NU))
    aug = np.zeros((_NS + _NU, _NS + _NU))
    aug[:_NS, :_NS] = a
    aug[:_NS, _NS:] = b
    phi = expm(aug * step_s)
    ad, bd = phi[:_NS, :_NS], phi[:_NS, _NS:]
    cq, dq = _quantity_matrices(tp)
    step = np.zeros((_NS + N_QUANTITIES, _NU + _NS))
    step[:_NS, :_NU] = bd
    step[:_NS, _NU:] = ad
    step[_NS:, :_NU] = cq @ bd + dq
    step[_NS:, _NU:] = cq @ ad

    n = len(quantities)
    readings = np.zeros((n, _NU + _NS))
    static = np.full(n, np.nan)
    q_of_row = np.hstack([dq, cq])  # quantities of a row [u, s]
    post_accel = np.zeros((2, _NU + _NS))  # the mean acceleration pa_j of a row [u, s]
    for j in range(2):
        post_accel[j, INPUT_NAMES.index("pa2") + j] = 1.0
    for i, qty in enumerate(quantities):
        j = qty.index
        if qty.kind == "lvdt":
            readings[i] = q_of_row[j]
            static[i] = 0.0
        elif qty.kind == "actuator":
            readings[i, _NU + POST_STATE + j] = 1.0
            static[i] = home_m[j]
        elif qty.kind in ("load", "tyre_force"):
            readings[i] = q_of_row[6 + j]
            readings[i, 5 + j] += 1.0  # the lift-off correction t_j
            if qty.kind == "load":  # the cell also accelerates the platen
                readings[i] += platen_kg[j] * post_accel[j]
            static[i] = tp.static_tyre_n[j]
        elif qty.kind == "post_accel":
            readings[i] = post_accel[j]
            static[i] = 0.0
        elif qty.kind == "accel":
            row = 6 + j  # w_j'' is the derivative of the state w_j'
            readings[i, :_NU] = b[row]
            readings[i, _NU:] = a[row]
            static[i] = 0.0
    return LinearRig(a, b, np.ascontiguousarray(step), readings, static)
