"""Estimating the model parameters from measurements (the paper's Appendix B).

- :func:`geometry_from_axle_loads`: mass, Cg position and ``alpha, beta,
  gamma`` from axle loads and positions, unsprung masses subtracted.
- :func:`parameters_from_modes`: two measured modes (frequency, damping
  ratio, mode shape at the vehicle ends ``X_1, X_3``) give ``p_i`` (the
  corrected EQ B1), ``I_r = -1/(p_1 p_2)`` (B2), ``K_1..K_3`` (B3), ``k_i``
  from the linear system of EQ A9 and ``lambda`` from the damping (A18).
- :func:`parameters_from_coincident_mode`: one frequency for two coincident
  modes (the paper's Table 1 -> Table 2): ``K_2 = 0`` (EQ 9) with equal
  tandem stiffness, ``K_3 = I_r K_1`` (EQ 10) and ``w^2 = K_1``.
- Fitting to measured drives and deflections (the Table 3 step) is in
  :mod:`rigctl.vehicle.fit`.

All functions raise :class:`rigctl.errors.ModelError` naming the bad input.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigctl.errors import ModelError
from rigctl.vehicle.params import AXLES, VehicleParameters

__all__ = [
    "STANDARD_GRAVITY",
    "AxleGeometry",
    "MeasuredMode",
    "ModalEstimate",
    "geometry_from_axle_loads",
    "parameters_from_coincident_mode",
    "parameters_from_modes",
]

#: Standard gravity (m/s^2), to convert axle loads in N to kg.
STANDARD_GRAVITY = 9.80665


def _three(name: str, values: Any) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ModelError(
            f"{name} must be three numbers (front, middle, rear), got {values!r}"
        ) from None
    if a.shape != (3,):
        raise ModelError(f"{name} must be three numbers (front, middle, rear), got {values!r}")
    if not np.isfinite(a).all():
        raise ModelError(f"{name} must be finite, got {a.tolist()}")
    return a


@dataclass(frozen=True)
class AxleGeometry:
    """Sprung mass and Cg position from axle loads.

    Attributes
    ----------
    mass_kg : float
        Sprung mass ``m`` (kg).
    wheelbase_m : float
        Front-to-rear axle distance ``L`` (m).
    cg_from_front_m : float
        Cg position behind the front axle (m).
    alpha, beta, gamma : float
        Axle positions relative to the Cg, / L (``alpha + gamma = 1``).
    sprung_axle_loads_kg : tuple of 3 float
        The axle loads after subtracting the unsprung masses (kg).
    """

    mass_kg: float
    wheelbase_m: float
    cg_from_front_m: float
    alpha: float
    beta: float
    gamma: float
    sprung_axle_loads_kg: tuple[float, float, float]


def geometry_from_axle_loads(
    axle_loads: Sequence[float],
    axle_positions_m: Sequence[float],
    *,
    unit: str = "kg",
    unsprung_mass_kg: Sequence[float] | None = None,
) -> AxleGeometry:
    """Mass, Cg and ``alpha, beta, gamma`` from weighing the vehicle axle by axle.

    Parameters
    ----------
    axle_loads : sequence of 3 float
        Front, middle, rear axle loads, in kg (``unit="kg"``) or N
        (``unit="N"``, divided by :data:`STANDARD_GRAVITY`).
    axle_positions_m : sequence of 3 float
        Axle positions (m) along the vehicle, any origin, increasing from the
        front to the rear axle.
    unit : {"kg", "N"}
        Unit of ``axle_loads``.
    unsprung_mass_kg : sequence of 3 float, optional
        Unsprung mass of each axle (kg), subtracted before the Cg is found
        (Appendix B: the model is of the sprung mass).

    Returns
    -------
    AxleGeometry
    """
    if unit not in ("kg", "N"):
        raise ModelError(f"axle load unit must be 'kg' or 'N', got {unit!r}")
    loads = _three("axle_loads", axle_loads)
    if unit == "N":
        loads = loads / STANDARD_GRAVITY
    x = _three("axle_positions_m", axle_positions_m)
    if not (x[0] < x[1] < x[2]):
        raise ModelError(
            f"axle_positions_m must increase from front to rear (the middle axle between "
            f"the others), got {x.tolist()}"
        )
    if (loads <= 0).any():
        axle = AXLES[int(np.argmax(loads <= 0))]
        raise ModelError(f"axle_loads: the {axle} axle load must be > 0, got {loads.tolist()}")
    if unsprung_mass_kg is not None:
        unsprung = _three("unsprung_mass_kg", unsprung_mass_kg)
        if (unsprung < 0).any():
            raise ModelError(f"unsprung_mass_kg must be >= 0, got {unsprung.tolist()}")
        sprung = loads - unsprung
        if (sprung <= 0).any():
            axle = AXLES[int(np.argmax(sprung <= 0))]
            raise ModelError(
                f"unsprung_mass_kg: the {axle} unsprung mass ({unsprung[AXLES.index(axle)]} kg) "
                f"is not below its axle load ({loads[AXLES.index(axle)]:.6g} kg)"
            )
    else:
        sprung = loads
    mass = float(sprung.sum())
    L = float(x[2] - x[0])
    cg = float((sprung * (x - x[0])).sum() / mass)
    alpha = cg / L
    return AxleGeometry(
        mass_kg=mass,
        wheelbase_m=L,
        cg_from_front_m=cg,
        alpha=alpha,
        beta=float(x[1] - x[0]) / L - alpha,
        gamma=1.0 - alpha,
        sprung_axle_loads_kg=(float(sprung[0]), float(sprung[1]), float(sprung[2])),
    )


@dataclass(frozen=True)
class MeasuredMode:
    """One mode from a modal test.

    Parameters
    ----------
    frequency_hz : float
        Natural frequency (Hz), > 0.
    damping_ratio : float
        Critical damping ratio (dimensionless), 0 <= zeta < 1.
    shape : tuple of 2 float, optional
        Mode shape as body motion at the front and rear axle ``(X_1, X_3)``
        (any scale and sign; real: normal modes of a proportionally damped
        system). Not needed for a coincident-mode estimate.
    """

    frequency_hz: float
    damping_ratio: float
    shape: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        f, z = float(self.frequency_hz), float(self.damping_ratio)
        if not (np.isfinite(f) and f > 0):
            raise ModelError(f"mode frequency_hz must be finite and > 0 Hz, got {f}")
        if not (np.isfinite(z) and 0 <= z < 1):
            raise ModelError(f"mode damping_ratio must be in [0, 1), got {z}")
        if self.shape is not None:
            s = np.asarray(self.shape, dtype=float)
            if s.shape != (2,) or not np.isfinite(s).all():
                raise ModelError(
                    f"mode shape must be two finite numbers (X_1 at the front axle, X_3 at the "
                    f"rear axle), got {self.shape!r}"
                )
            if not np.abs(s).max() > 0:
                raise ModelError("mode shape is all zero")
            object.__setattr__(self, "shape", (float(s[0]), float(s[1])))
        object.__setattr__(self, "frequency_hz", f)
        object.__setattr__(self, "damping_ratio", z)


@dataclass(frozen=True)
class ModalEstimate:
    """Result of a modal-test estimate.

    Attributes
    ----------
    parameters : VehicleParameters
    method : str
        ``"two-mode"`` (EQs B1-B3, A9, A18) or ``"coincident"`` (EQs 9-10).
    p : tuple of 2 float or None
        ``p_i`` of the two measured modes (None for coincident modes).
    stiffness_sums : tuple of 3 float
        ``K_1, K_2, K_3`` per unit mass (s^-2).
    lambda_per_mode_s : tuple of float
        ``2 zeta_i / w_i`` of each mode (s); ``damping_lambda_s`` is their
        least-squares combination.
    warnings : list of str
        Conditioning remarks (a near pure-pitch mode makes ``p`` sensitive).
    error_gain : float or None
        Two-mode estimates: the largest factor by which a relative error in
        one mode-shape value or in ``alpha`` is amplified in ``I_r`` and
        ``k_i`` (1-10 is benign; the paper's tanker is in the thousands).
    """

    parameters: VehicleParameters
    method: str
    p: tuple[float, float] | None
    stiffness_sums: tuple[float, float, float]
    lambda_per_mode_s: tuple[float, ...]
    warnings: list[str] = field(default_factory=list)
    error_gain: float | None = None


def _stiffness_from_sums(alpha: float, beta: float, gamma: float, sums: np.ndarray) -> np.ndarray:
    """Solve EQ A9 ``[1, 1, 1; s; s^2] k = [K_1, K_2, K_3]``, s = (-alpha, beta, gamma)."""
    s = np.array([-alpha, beta, gamma])
    A = np.vstack([np.ones(3), s, s * s])
    return np.linalg.solve(A, sums)


def _lambda_from_damping(omega: np.ndarray, zeta: np.ndarray) -> tuple[float, np.ndarray]:
    # zeta_i = lambda w_i / 2 (A18); least squares over the modes
    per_mode = 2.0 * zeta / omega
    return float(2.0 * (zeta * omega).sum() / (omega**2).sum()), per_mode


def _two_mode_solution(
    a: float, b: float, g: float, shapes: np.ndarray, w: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """EQs B1, B2, B3 and A9: ``(I_r, k, [K_1, K_2, K_3], p)`` from the end-point
    shapes (2, 2) (row = mode, ``[X_1, X_3]``) and angular frequencies (rad/s)."""
    # mode i has y_j = 0 for j != i (corrected B1): p_j = (X_1 - X_3)/(gamma X_1 + alpha X_3)
    p = np.empty(2)
    for i, (x1, x3) in enumerate(shapes):
        p[1 - i] = (x1 - x3) / (g * x1 + a * x3)
    if abs(p[0] - p[1]) <= 1e-12 * max(abs(p).max(), 1.0):
        raise ModelError(
            f"the two mode shapes are the same (p_1 = p_2 = {p[0]:.6g}); measure two "
            f"distinct modes or use the coincident-mode estimate"
        )
    if p[0] * p[1] >= 0:
        raise ModelError(
            f"mode shapes give p_1 p_2 = {p[0] * p[1]:.6g} >= 0, so I_r = -1/(p_1 p_2) would "
            f"not be positive: the measured shapes are inconsistent with the model (check the "
            f"signs of X_1 and X_3)"
        )
    ir = -1.0 / (p[0] * p[1])
    d = p[1] - p[0]
    sums = np.array(
        [
            (p[1] * w[1] ** 2 - p[0] * w[0] ** 2) / d,
            (w[1] ** 2 - w[0] ** 2) / d,
            ir * (p[1] * w[0] ** 2 - p[0] * w[1] ** 2) / d,
        ]
    )
    return float(ir), _stiffness_from_sums(a, b, g, sums), sums, p


def _error_gain(
    a: float, b: float, g: float, shapes: np.ndarray, *, w: np.ndarray, estimate: np.ndarray
) -> float:
    """Largest relative change of ``(k_1, k_2, k_3, I_r)`` per relative change
    of one input (a shape value, or alpha with the axle positions kept)."""
    step = 1e-6
    gains = []
    trials = []
    for idx in np.ndindex(shapes.shape):
        s = shapes.copy()
        s[idx] *= 1.0 + step
        trials.append((a, b, g, s))
    trials.append((a * (1 + step), b - a * step, g - a * step, shapes))
    for ta, tb, tg, ts in trials:
        try:
            ir, k, _, _ = _two_mode_solution(ta, tb, tg, ts, w)
        except ModelError:
            return float("inf")
        gains.append(np.abs(np.append(k, ir) / estimate - 1.0).max() / step)
    return float(max(gains))


def _check_stiffness(k: np.ndarray, context: str) -> None:
    if (k <= 0).any():
        axle = AXLES[int(np.argmax(k <= 0))]
        raise ModelError(
            f"{context} give a non-positive {axle} stiffness k/m = "
            f"{k[AXLES.index(axle)]:.6g} s^-2 (all: {np.round(k, 6).tolist()}); the "
            f"measurements are inconsistent with the pitch-plane model"
        )


def parameters_from_modes(
    geometry: AxleGeometry,
    modes: Sequence[MeasuredMode],
    *,
    name: str = "vehicle",
) -> ModalEstimate:
    """Model parameters from two measured modes (Appendix B).

    Parameters
    ----------
    geometry : AxleGeometry
        From :func:`geometry_from_axle_loads`.
    modes : sequence of 2 MeasuredMode
        Each with ``shape = (X_1, X_3)``; any order.
    name : str
        Name of the resulting parameter set.

    Returns
    -------
    ModalEstimate

    Notes
    -----
    With ``x = gamma X_1 + alpha X_3`` and ``L theta = X_3 - X_1`` (EQs A3,
    A5 at rest, ``alpha + gamma = 1``), ``y_j = (gamma p_j - 1) X_1 +
    (alpha p_j + 1) X_3`` (the corrected B1) vanishes in mode ``i != j``,
    so ``p_j = (X_1 - X_3) / (gamma X_1 + alpha X_3)`` of mode ``i``.
    """
    if len(modes) != 2:
        raise ModelError(
            f"a two-mode estimate needs exactly 2 modes, got {len(modes)}; for one frequency "
            f"use parameters_from_coincident_mode"
        )
    a, b, g = geometry.alpha, geometry.beta, geometry.gamma
    warnings: list[str] = []
    shapes = []
    for i, mode in enumerate(modes):
        if mode.shape is None:
            raise ModelError(f"mode {i + 1} ({mode.frequency_hz} Hz) has no shape (X_1, X_3)")
        x1, x3 = mode.shape
        bounce = g * x1 + a * x3
        scale = max(abs(x1), abs(x3))
        if abs(bounce) <= 1e-12 * scale:
            raise ModelError(
                f"mode {i + 1} ({mode.frequency_hz} Hz) is pure pitch (gamma X_1 + alpha X_3 = 0): "
                f"p of the other mode is infinite and Appendix B does not apply"
            )
        if abs(bounce) < 1e-2 * scale:
            warnings.append(
                f"mode {i + 1} ({mode.frequency_hz} Hz) is nearly pure pitch: p_{2 - i} and "
                f"I_r are sensitive to errors in its shape"
            )
        shapes.append((x1, x3))
    w = 2.0 * np.pi * np.array([m.frequency_hz for m in modes])
    zeta = np.array([m.damping_ratio for m in modes])
    ir, k, sums, p = _two_mode_solution(a, b, g, np.array(shapes), w)
    _check_stiffness(k, "the measured modes")
    gain = _error_gain(a, b, g, np.array(shapes), w=w, estimate=np.append(k, ir))
    if gain > 100:
        warnings.append(
            f"ill-conditioned: a relative error in one mode-shape value or in alpha is "
            f"amplified up to {gain:.3g} times in I_r and k_i (the Cg is near the critical "
            f"position where K_2 = 0); refine the estimate with fit_lab_response"
        )
    lam, per_mode = _lambda_from_damping(w, zeta)
    params = VehicleParameters(
        alpha=a,
        beta=b,
        gamma=g,
        inertia_ratio=ir,
        stiffness_per_mass=tuple(k.tolist()),
        damping_lambda_s=lam,
        mass_kg=geometry.mass_kg,
        wheelbase_m=geometry.wheelbase_m,
        name=name,
    )
    return ModalEstimate(
        params,
        "two-mode",
        (float(p[0]), float(p[1])),
        tuple(sums.tolist()),
        tuple(per_mode.tolist()),
        warnings,
        error_gain=gain,
    )


def parameters_from_coincident_mode(
    geometry: AxleGeometry,
    mode: MeasuredMode,
    *,
    name: str = "vehicle",
) -> ModalEstimate:
    """Model parameters when the two modes coincide at one frequency.

    ``w_1 = w_2`` with ``p_1 != p_2`` forces ``K_2 = 0`` (EQ 9:
    ``beta k_2 + gamma k_3 = alpha k_1``); with equal tandem stiffness
    ``k_2 = k_3`` this gives ``k_1 = (beta + gamma)/alpha k_2``. EQ 10,
    ``K_3 = I_r K_1``, gives ``I_r``, and EQ 7 then reads ``w^2 = K_1``.
    ``lambda = 2 zeta / w``. The mode shape, if given, is not used: for
    coincident modes it is an arbitrary combination of the two.

    Parameters
    ----------
    geometry : AxleGeometry
    mode : MeasuredMode
        The single measured frequency and damping ratio.
    name : str

    Returns
    -------
    ModalEstimate
    """
    a, b, g = geometry.alpha, geometry.beta, geometry.gamma
    w = 2.0 * np.pi * mode.frequency_hz
    ratio = (b + g) / a  # k_1 / k_2 from EQ 9
    k2 = w**2 / (ratio + 2.0)
    k = np.array([ratio * k2, k2, k2])
    _check_stiffness(k, "the coincident-mode frequency and geometry")
    K1 = k.sum()
    K3 = a * a * k[0] + b * b * k[1] + g * g * k[2]
    ir = K3 / K1
    lam, per_mode = _lambda_from_damping(np.array([w]), np.array([mode.damping_ratio]))
    params = VehicleParameters(
        alpha=a,
        beta=b,
        gamma=g,
        inertia_ratio=float(ir),
        stiffness_per_mass=tuple(k.tolist()),
        damping_lambda_s=lam,
        mass_kg=geometry.mass_kg,
        wheelbase_m=geometry.wheelbase_m,
        name=name,
    )
    return ModalEstimate(
        params,
        "coincident",
        None,
        (float(K1), 0.0, float(K3)),
        tuple(per_mode.tolist()),
        ["coincident modes: k_2 = k_3 assumed (equal tandem stiffness)"],
    )
