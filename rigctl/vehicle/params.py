"""Parameters of the pitch-plane vehicle model (the paper's Tables 1-3).

The model of de Pont, Thakur & Costache is written per unit sprung mass:
geometry ``alpha, beta, gamma`` (fractions of the wheelbase ``L``, see
``docs/model.md``), the inertia ratio ``I_r = I/(m L^2)``, the stiffness per
unit mass ``k_i/m`` of the front, middle and rear suspension and the
stiffness-proportional damping constant ``lambda = c_i/k_i`` (EQ A8).

:class:`VehicleParameters` is an immutable, validated value object; it
converts to and from :class:`rigctl.config.VehicleConfig` (the TOML form).
Every invalid value raises :class:`rigctl.errors.ModelError` naming the
parameter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from rigctl.errors import ModelError

__all__ = ["AXLES", "GEOMETRY_TOLERANCE", "VehicleParameters"]

#: Axle names in the order used by every array of the model.
AXLES = ("front", "middle", "rear")

#: Allowed |alpha + gamma - 1| (the same tolerance as :class:`VehicleConfig`).
GEOMETRY_TOLERANCE = 1e-6


def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ModelError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ModelError(f"{name} must be finite, got {value!r}")
    return v


@dataclass(frozen=True)
class VehicleParameters:
    """Validated pitch-plane model parameters.

    Parameters
    ----------
    alpha, beta, gamma : float
        Front axle ``alpha*L`` ahead of the Cg, middle axle ``beta*L`` and rear
        axle ``gamma*L`` behind it (dimensionless); ``alpha + gamma = 1`` and
        ``-alpha < beta < gamma``.
    inertia_ratio : float
        ``I_r = I/(m L^2)`` (dimensionless), > 0.
    stiffness_per_mass : tuple of 3 float
        ``k_i/m`` for the front, middle and rear suspension (N/(kg m), i.e.
        s^-2), each > 0.
    damping_lambda_s : float
        ``lambda = c_i/k_i`` (s), >= 0.
    mass_kg : float
        Sprung mass ``m`` (kg), > 0. Only needed to express forces in N.
    wheelbase_m : float
        Front-to-rear axle distance ``L`` (m), > 0. Needed for the
        wheelbase delays at a road speed.
    name : str
        Free label, carried into files and reports.

    Raises
    ------
    ModelError
        Naming the parameter, the value and what is allowed.
    """

    alpha: float
    beta: float
    gamma: float
    inertia_ratio: float
    stiffness_per_mass: tuple[float, float, float]
    damping_lambda_s: float
    mass_kg: float = 19535.0
    wheelbase_m: float = 5.06
    name: str = field(default="vehicle", compare=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen dataclass: normalise values once
        for attr in (
            "alpha",
            "beta",
            "gamma",
            "inertia_ratio",
            "damping_lambda_s",
            "mass_kg",
            "wheelbase_m",
        ):
            set_(self, attr, _finite(attr, getattr(self, attr)))
        try:
            k = tuple(self.stiffness_per_mass)
        except TypeError:
            raise ModelError(
                f"stiffness_per_mass must be three values (front, middle, rear), "
                f"got {self.stiffness_per_mass!r}"
            ) from None
        if len(k) != 3:
            raise ModelError(
                f"stiffness_per_mass must be three values (front, middle, rear), got {len(k)}"
            )
        k = tuple(
            _finite(f"stiffness_per_mass ({axle})", v) for axle, v in zip(AXLES, k, strict=True)
        )
        set_(self, "stiffness_per_mass", k)
        for axle, v in zip(AXLES, k, strict=True):
            if v <= 0:
                raise ModelError(
                    f"{axle} stiffness per unit mass k/m must be > 0 N/(kg m), got {v}"
                )
        if self.inertia_ratio <= 0:
            raise ModelError(f"inertia_ratio I_r must be > 0, got {self.inertia_ratio}")
        if self.damping_lambda_s < 0:
            raise ModelError(f"damping_lambda_s (c/k) must be >= 0 s, got {self.damping_lambda_s}")
        if self.mass_kg <= 0:
            raise ModelError(f"mass_kg must be > 0 kg, got {self.mass_kg}")
        if self.wheelbase_m <= 0:
            raise ModelError(f"wheelbase_m L must be > 0 m, got {self.wheelbase_m}")
        if not 0 < self.alpha < 1:
            raise ModelError(f"alpha must lie in (0, 1), got {self.alpha}")
        if not 0 < self.gamma < 1:
            raise ModelError(f"gamma must lie in (0, 1), got {self.gamma}")
        if abs(self.alpha + self.gamma - 1.0) > GEOMETRY_TOLERANCE:
            raise ModelError(
                f"alpha + gamma must equal 1 (the front and rear axles span the wheelbase), "
                f"got alpha={self.alpha} + gamma={self.gamma} = {self.alpha + self.gamma:.9g}"
            )
        if not -self.alpha < self.beta < self.gamma:
            raise ModelError(
                f"beta must lie between -alpha and gamma (the middle axle is between the "
                f"front and rear axles), got beta={self.beta}"
            )

    # -- derived quantities ----------------------------------------------------------

    @property
    def axle_offsets(self) -> tuple[float, float, float]:
        """``s_i`` = (-alpha, beta, gamma): axle positions behind the Cg, / L."""
        return (-self.alpha, self.beta, self.gamma)

    @property
    def axle_positions_m(self) -> tuple[float, float, float]:
        """Axle positions (m) measured rearwards from the front axle."""
        L = self.wheelbase_m
        return (0.0, (self.alpha + self.beta) * L, L)

    @property
    def stiffness_n_m(self) -> tuple[float, float, float]:
        """Suspension stiffness ``k_i`` (N/m) = ``(k_i/m) * m``."""
        k1, k2, k3 = self.stiffness_per_mass
        return (k1 * self.mass_kg, k2 * self.mass_kg, k3 * self.mass_kg)

    def with_values(self, **changes: Any) -> VehicleParameters:
        """A copy with some parameters changed (validated again)."""
        return replace(self, **changes)

    # -- conversion ------------------------------------------------------------------

    @classmethod
    def from_config(cls, config: Any) -> VehicleParameters:
        """Build from a :class:`rigctl.config.VehicleConfig`."""
        return cls(
            alpha=config.alpha,
            beta=config.beta,
            gamma=config.gamma,
            inertia_ratio=config.inertia_ratio,
            stiffness_per_mass=tuple(config.stiffness_per_mass),
            damping_lambda_s=config.damping_lambda_s,
            mass_kg=config.mass_kg,
            wheelbase_m=config.wheelbase_m,
            name=config.name,
        )

    def to_config_dict(self) -> dict[str, Any]:
        """The fields of :class:`rigctl.config.VehicleConfig` this object defines."""
        return {
            "name": self.name,
            "mass_kg": self.mass_kg,
            "wheelbase_m": self.wheelbase_m,
            "alpha": self.alpha,
            "beta": self.beta,
            "gamma": self.gamma,
            "inertia_ratio": self.inertia_ratio,
            "stiffness_per_mass": list(self.stiffness_per_mass),
            "damping_lambda_s": self.damping_lambda_s,
        }
