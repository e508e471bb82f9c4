"""The pitch-plane model of the paper: matrices, natural modes and the
paper's modal quantities.

Coordinates ``q = [x, L*theta]`` (bounce of the Cg and pitch times the
wheelbase), per unit sprung mass, as in ``docs/model.md``::

    M = [[1, 0], [0, I_r]]
    K = [[sum k_i, sum k_i s_i], [sum k_i s_i, sum k_i s_i^2]],  s = (-alpha, beta, gamma)
    C = lambda K
    M q'' + C q' + K q = W (u + lambda u'),  W = [[k_1, k_2, k_3], [k_1 s_1, k_2 s_2, k_3 s_3]]

with ``u = [X_F, Y_F, Z_F]`` the wheel inputs (EQs 1-5, A6-A11). The
suspension deflections are ``X = S q - u`` with ``S = [[1, s_i]]``.

The natural modes come from the symmetric generalised eigenproblem
``K phi = w^2 M phi`` (always finite, also for coincident modes); damping
ratios are ``lambda w_i / 2`` (EQ 7). The paper's normal coordinates
``y_i = L theta + p_i x`` (EQ 8) and ``K_1..K_3`` (EQ A9) are reported where
they are defined; for coincident modes (the Table 2 vehicle) ``p_i`` are
indeterminate and the report says so instead of returning noise.

Frequency responses of a model are in :mod:`rigctl.vehicle.response`, which
takes a :class:`PitchPlaneModel` (this module does not depend on it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rigctl.vehicle.params import VehicleParameters

__all__ = ["COINCIDENT_RELATIVE_SEPARATION", "ModalProperties", "PitchPlaneModel"]

#: Two modes whose frequencies differ by less than this fraction of their mean
#: are treated as coincident. Below it the ``p_i`` of EQ A15 are set by the
#: rounding of the fourth significant digit of the stiffnesses (Table 2:
#: separation 2e-4), so reporting them would be reporting noise.
COINCIDENT_RELATIVE_SEPARATION = 1e-3


@dataclass(frozen=True)
class ModalProperties:
    """Natural modes of the pitch-plane model, ascending in frequency.

    Attributes
    ----------
    frequencies_hz : ndarray, shape (2,)
        Undamped natural frequencies (Hz).
    damping_ratios : ndarray, shape (2,)
        Critical damping ratios ``zeta_i = lambda w_i / 2`` (EQ 7).
    mode_shapes : ndarray, shape (2, 2)
        Column ``i`` is mode ``i`` in ``[x, L*theta]`` (m per unit modal
        amplitude), scaled so that its largest component is +1.
    axle_mode_shapes : ndarray, shape (3, 2)
        The same modes as body motion at the front, middle and rear axles.
    stiffness_sums : ndarray, shape (3,)
        The paper's ``K_1, K_2, K_3`` per unit mass (s^-2), EQ A9.
    p : ndarray, shape (2,) or None
        ``p_i`` of EQ 8 for mode ``i`` (``w_i^2 = K_3/I_r + p_i K_2``), or
        None where undefined.
    p_undefined_reason : str or None
        Why ``p`` is None (coincident modes, pure bounce), else None.
    coincident : bool
        True when the modes are closer than
        :data:`COINCIDENT_RELATIVE_SEPARATION`.
    """

    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    mode_shapes: np.ndarray
    axle_mode_shapes: np.ndarray
    stiffness_sums: np.ndarray
    p: np.ndarray | None
    p_undefined_reason: str | None
    coincident: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (lists; ``p`` null with a reason where undefined)."""
        return {
            "frequencies_hz": self.frequencies_hz.tolist(),
            "damping_ratios": self.damping_ratios.tolist(),
            "mode_shapes": [
                {
                    "x": float(self.mode_shapes[0, i]),
                    "l_theta": float(self.mode_shapes[1, i]),
                    "front": float(self.axle_mode_shapes[0, i]),
                    "middle": float(self.axle_mode_shapes[1, i]),
                    "rear": float(self.axle_mode_shapes[2, i]),
                }
                for i in range(2)
            ],
            "K": self.stiffness_sums.tolist(),
            "p": None if self.p is None else self.p.tolist(),
            "p_undefined_reason": self.p_undefined_reason,
            "coincident": self.coincident,
        }


class PitchPlaneModel:
    """The paper's two-degree-of-freedom pitch-plane model.

    Parameters
    ----------
    params : VehicleParameters
        Validated parameters (see :meth:`from_config` for a
        :class:`rigctl.config.VehicleConfig`).
    """

    def __init__(self, params: VehicleParameters) -> None:
        if not isinstance(params, VehicleParameters):
            raise TypeError(
                f"PitchPlaneModel needs VehicleParameters, got {type(params).__name__}; "
                f"use PitchPlaneModel.from_config for a VehicleConfig"
            )
        self.params = params
        k = np.asarray(params.stiffness_per_mass, dtype=float)
        s = np.asarray(params.axle_offsets, dtype=float)
        #: Mass matrix per unit mass, q = [x, L theta].
        self.M = np.array([[1.0, 0.0], [0.0, params.inertia_ratio]])
        #: Stiffness matrix per unit mass (s^-2).
        self.K = np.array([[k.sum(), (k * s).sum()], [(k * s).sum(), (k * s * s).sum()]])
        #: Damping matrix per unit mass (s^-1), stiffness-proportional (EQ A8).
        self.C = params.damping_lambda_s * self.K
        #: Wheel-input matrix (s^-2): forces per unit wheel displacement.
        self.W = np.vstack([k, k * s])
        #: Axle-motion matrix: body motion at the axles = S q.
        self.S = np.column_stack([np.ones(3), s])

    @classmethod
    def from_config(cls, config: Any) -> PitchPlaneModel:
        """Build from a :class:`rigctl.config.VehicleConfig`."""
        return cls(VehicleParameters.from_config(config))

    @classmethod
    def from_parameters(cls, **kwargs: Any) -> PitchPlaneModel:
        """Build from keyword parameters of :class:`VehicleParameters`."""
        return cls(VehicleParameters(**kwargs))

    def __repr__(self) -> str:
        p = self.params
        return (
            f"PitchPlaneModel(I_r={p.inertia_ratio}, k/m={list(p.stiffness_per_mass)}, "
            f"lambda={p.damping_lambda_s} s, alpha/beta/gamma={p.alpha}/{p.beta}/{p.gamma})"
        )

    # -- the paper's modal quantities -------------------------------------------------

    @property
    def stiffness_sums(self) -> np.ndarray:
        """``[K_1, K_2, K_3]`` per unit mass (s^-2), EQ A9."""
        return np.array([self.K[0, 0], self.K[0, 1], self.K[1, 1]])

    def modes(self) -> ModalProperties:
        """Natural frequencies, damping ratios and mode shapes (ascending).

        Solved from the generalised eigenproblem ``K phi = w^2 M phi``, so the
        result is finite for every valid parameter set, including coincident
        modes (any pair of M-orthogonal shapes is then returned). ``p_i`` is
        ``x_i / (I_r L theta_i)`` of mode ``i``: for a mode only ``y_i`` is
        non-zero, so ``L theta + p_j x = 0`` for the other ``j`` and, with
        ``I_r = -1/(p_1 p_2)`` (B2), ``L theta_i / x_i = 1/(I_r p_i)``.
        """
        import scipy.linalg  # here: building a model (and a drive) must not wait for scipy

        w2, phi = scipy.linalg.eigh(self.K, self.M)
        w2 = np.clip(w2, 0.0, None)
        w = np.sqrt(w2)
        f = w / (2.0 * np.pi)
        shapes = phi / _signed_peak(phi)
        axle = self.S @ shapes
        axle = axle / _signed_peak(axle)
        lam = self.params.damping_lambda_s
        zeta = lam * w / 2.0
        separation = abs(f[1] - f[0]) / max(0.5 * (f[0] + f[1]), np.finfo(float).tiny)
        coincident = bool(separation < COINCIDENT_RELATIVE_SEPARATION)
        p: np.ndarray | None = None
        reason: str | None = None
        K2 = self.stiffness_sums[1]
        if coincident:
            reason = (
                f"undefined (coincident modes): {f[0]:.4f} Hz and {f[1]:.4f} Hz differ by "
                f"{100 * separation:.3g}% (< {100 * COINCIDENT_RELATIVE_SEPARATION:.3g}%); "
                f"K_2 = {K2:.4g} s^-2 ~ 0, so p_i are indeterminate except for "
                f"I_r = -1/(p_1 p_2)"
            )
        elif np.any(np.abs(shapes[1]) < 1e-9):
            reason = (
                f"undefined (uncoupled modes): K_2 = {K2:.4g} s^-2, one mode is pure bounce "
                f"(p -> infinity) and the other pure pitch (p = 0)"
            )
        else:
            p = shapes[0] / (self.params.inertia_ratio * shapes[1])
        return ModalProperties(
            frequencies_hz=f,
            damping_ratios=zeta,
            mode_shapes=shapes,
            axle_mode_shapes=axle,
            stiffness_sums=self.stiffness_sums,
            p=p,
            p_undefined_reason=reason,
            coincident=coincident,
        )


def _signed_peak(a: np.ndarray) -> np.ndarray:
    """Per column, the component of largest magnitude (with its sign)."""
    idx = np.argmax(np.abs(a), axis=0)
    return a[idx, np.arange(a.shape[1])]
