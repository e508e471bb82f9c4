"""The vehicle on the rig: the pitch-plane parameters of the paper's model
and the simulated rig's unsprung masses and tyres."""

from __future__ import annotations

from typing import Any, ClassVar

from pydantic import Field, field_validator, model_validator

from rigctl.config.bounds import ConfigModel, check_triple

__all__ = ["VehicleConfig"]


class VehicleConfig(ConfigModel):
    """Pitch-plane parameters of the vehicle (the paper's Tables 1-3).

    Geometry follows ``docs/model.md``: the front axle is ``alpha*L`` ahead
    of the centre of gravity, the middle axle ``beta*L`` and the rear axle
    ``gamma*L`` behind it, ``alpha + gamma = 1``. Stiffness is per unit
    sprung mass, damping is stiffness-proportional (``c_i = lambda*k_i``).
    """

    name: str = "tanker-optimised"
    description: str = ""
    mass_kg: float = Field(19535.0, gt=0, le=200e3, description="sprung mass m (kg)")
    wheelbase_m: float = Field(5.06, gt=0, le=30.0, description="front-to-rear axle distance L (m)")
    alpha: float = Field(0.58, gt=0, lt=1, description="front axle ahead of the Cg, / L")
    beta: float = Field(0.173, description="middle axle behind the Cg, / L")
    gamma: float = Field(0.42, gt=0, lt=1, description="rear axle behind the Cg, / L")
    inertia_ratio: float = Field(0.140, gt=0, le=10.0, description="I_r = I / (m L^2)")
    stiffness_per_mass: tuple[float, float, float] = Field(
        (44.32, 43.37, 43.37), description="k_i / m for front, middle, rear (N/(kg m))"
    )
    damping_lambda_s: float = Field(0.010, ge=0, le=1.0, description="c_i / k_i (s)")
    # Only the simulated rig uses these: the paper's model has no unsprung mass.
    unsprung_mass_kg: tuple[float, float, float] | None = Field(
        (700.0, 800.0, 800.0), description="unsprung mass per axle (kg), front/middle/rear"
    )
    tyre_stiffness_n_m: tuple[float, float, float] | None = Field(
        (3.6e6, 3.6e6, 3.6e6), description="tyre vertical stiffness per axle (N/m)"
    )
    tyre_damping_n_s_m: tuple[float, float, float] | None = Field(
        (3.0e3, 3.0e3, 3.0e3), description="tyre vertical damping per axle (N s/m)"
    )

    @field_validator("stiffness_per_mass")
    @classmethod
    def _positive_stiffness(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        # k/m = omega^2: 1e4 N/(kg m) is a 16 Hz body mode, far above any suspension.
        check_triple("stiffness per unit mass", "N/(kg m)", v, 0.0, 1e4, lo_open=True)
        return v

    #: What each per-axle value is, its unit and its upper bound.
    _AXLE_MAX: ClassVar[dict[str, tuple[str, str, float]]] = {
        "unsprung_mass_kg": ("unsprung mass", "kg", 1e4),
        # a real tyre is about 1e6 N/m; 1e10 still admits a near-rigid tyre (a
        # model check of the body modes alone) while keeping the maths finite
        "tyre_stiffness_n_m": ("tyre stiffness", "N/m", 1e10),
        "tyre_damping_n_s_m": ("tyre damping", "N s/m", 1e6),
    }

    @field_validator("unsprung_mass_kg", "tyre_stiffness_n_m", "tyre_damping_n_s_m")
    @classmethod
    def _non_negative(cls, v: tuple[float, float, float] | None, info: Any) -> Any:
        if v is not None:
            what, unit, hi = cls._AXLE_MAX[info.field_name]
            check_triple(what, unit, v, 0.0, hi, lo_open=False)
        return v

    @model_validator(mode="after")
    def _geometry(self) -> VehicleConfig:
        if abs(self.alpha + self.gamma - 1.0) > 1e-6:
            raise ValueError(
                f"alpha + gamma must equal 1 (front and rear axle positions span the wheelbase), "
                f"got alpha={self.alpha} + gamma={self.gamma} = {self.alpha + self.gamma:.6g}"
            )
        if not -self.alpha < self.beta < self.gamma:
            raise ValueError(
                f"beta must lie between -alpha and gamma (the middle axle is between the front "
                f"and rear axles), got beta={self.beta}"
            )
        return self
