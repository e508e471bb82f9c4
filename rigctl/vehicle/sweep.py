"""Natural frequencies and ``p_i`` against the Cg position (the paper's
figures 2 and 3).

The sprung mass, the axle positions, the stiffness per unit mass, the
inertia ratio and the damping are kept; only the Cg moves, so ``alpha``
varies, ``beta = (alpha_0 + beta_0) - alpha`` and ``gamma = 1 - alpha``.
At the critical ``alpha`` where ``K_2 = sum k_i s_i = 0`` the modes separate
into pure bounce and pure pitch (``p_i`` zero or infinite) and their
frequencies are closest; on either side the lower mode changes character.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rigctl.errors import ModelError
from rigctl.vehicle.model import PitchPlaneModel
from rigctl.vehicle.params import VehicleParameters

__all__ = ["CgSweep", "critical_alpha", "sweep_cg"]


@dataclass(frozen=True)
class CgSweep:
    """Result of :func:`sweep_cg`.

    Attributes
    ----------
    alpha : ndarray, shape (n,)
        Cg positions as ``alpha`` (front axle ahead of the Cg, / L).
    cg_from_front_m : ndarray, shape (n,)
        The same in metres behind the front axle.
    frequencies_hz : ndarray, shape (n, 2)
        Natural frequencies (Hz), ascending per row.
    p : ndarray, shape (n, 2)
        ``p_i`` of the lower and the higher mode (NaN where undefined:
        coincident modes, or a pure bounce mode with infinite ``p``).
    critical_alpha : float
        ``alpha`` at which ``K_2 = 0``.
    """

    alpha: np.ndarray
    cg_from_front_m: np.ndarray
    frequencies_hz: np.ndarray
    p: np.ndarray
    critical_alpha: float

    def rows(self) -> list[dict[str, Any]]:
        """One dict per Cg position (JSON-ready; NaN becomes null in emit_json)."""
        return [
            {
                "alpha": float(a),
                "cg_from_front_m": float(c),
                "frequencies_hz": f.tolist(),
                "p": p.tolist(),
            }
            for a, c, f, p in zip(
                self.alpha, self.cg_from_front_m, self.frequencies_hz, self.p, strict=True
            )
        ]


def critical_alpha(params: VehicleParameters) -> float:
    """``alpha`` at which ``K_2 = -alpha k_1 + (d - alpha) k_2 + (1 - alpha) k_3 = 0``
    with ``d = alpha_0 + beta_0`` (the middle axle position / L)."""
    k = np.asarray(params.stiffness_per_mass)
    d = params.alpha + params.beta
    return float((d * k[1] + k[2]) / k.sum())


def sweep_cg(params: VehicleParameters, alpha: Any) -> CgSweep:
    """Modes of the vehicle with its Cg moved.

    Parameters
    ----------
    params : VehicleParameters
        The vehicle; its axle positions, ``I_r``, ``k_i/m`` and ``lambda``
        are kept.
    alpha : array_like, shape (n,)
        Cg positions to evaluate, each in (0, 1).

    Returns
    -------
    CgSweep
    """
    a = np.atleast_1d(np.asarray(alpha, dtype=float))
    if a.ndim != 1 or a.size == 0:
        raise ModelError(f"alpha must be a non-empty 1-D vector, got shape {a.shape}")
    if not (np.isfinite(a).all() and (a > 0).all() and (a < 1).all()):
        bad = a[~(np.isfinite(a) & (a > 0) & (a < 1))][0]
        raise ModelError(f"alpha values must lie in (0, 1), got {bad}")
    d = params.alpha + params.beta
    freqs = np.empty((a.size, 2))
    p = np.full((a.size, 2), np.nan)
    for n, alpha_n in enumerate(a):  # a few hundred 2x2 eigenproblems at most
        moved = params.with_values(
            alpha=float(alpha_n), beta=float(d - alpha_n), gamma=float(1.0 - alpha_n)
        )
        modes = PitchPlaneModel(moved).modes()
        freqs[n] = modes.frequencies_hz
        if modes.p is not None:
            p[n] = modes.p
    return CgSweep(
        alpha=a,
        cg_from_front_m=a * params.wheelbase_m,
        frequencies_hz=freqs,
        p=p,
        critical_alpha=critical_alpha(params),
    )
