"""Settings of the simulated rig (``[driver.settings]`` of a rig file with
``driver.name = "sim"``), validated by pydantic like the rest of the
configuration so that a typo is an error, not a silently ignored value.

Every default describes a plausible heavy-vehicle rig: a servohydraulic
post with a ~30 Hz closed-loop bandwidth, an 80 Hz servo-valve and a
100 kg platen, a suspension with progressive springs and asymmetric
dampers, and sensors with small realistic noise and 16-bit converters. The
vehicle is the rig's configured one unless ``vehicle`` makes the sim's truth
differ from it (what rigctl is told is then wrong, as on a real rig).

In a rig file::

    [driver]
    name = "sim"

    [driver.settings]
    seed = 1
    nonlinear = true          # false: the exact linear model
    noise = true              # or a scale factor, 0 for none

    [driver.settings.actuator]
    bandwidth_hz = 30.0
    delay_s = 0.002
    platen_mass_kg = 100.0    # between the load cell and the tyre

    [driver.settings.suspension]
    spring_law = "air"        # "cubic" (default), "air" or "linear"
    air_height_m = 0.25
    bump_clearance_m = 0.05   # bump stop 50 mm below the static ride height
    rebound_ratio = 2.0
    damping_scale = 1.0       # 0: dampers disconnected
    friction_n = 0.0          # a steel leaf spring has kN of friction

    [driver.settings.vehicle]  # the sim's truth against the configured vehicle
    stiffness_scale = [1.0, 1.3, 1.3]
    inertia_ratio_scale = 0.85

    [driver.settings.sensors.middle_load]
    noise_std = 80.0          # N
    offset = 150.0

    [driver.settings.sensors.rear_actuator]
    noise_std = 1e-4          # m: a noisy position transducer (0.1 mm RMS)

    [driver.settings.sensors.rear_lvdt]
    gain = -1.0               # wired the wrong way round (2.0: mis-scaled)

    [[driver.settings.faults]]
    kind = "dropout"
    channel = "middle_load"
    at_s = 2.0
    duration_s = 0.5

    [[driver.settings.faults]]
    kind = "runaway"          # also: stale (frozen frames), out_of_range (value = ...)
    channel = "rear"
    at_s = 3.0
    velocity_m_s = -1.5

Fault kinds and their parameters: :mod:`drivers.sim.faults`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from rigctl.config import VehicleConfig, format_validation_error
from rigctl.errors import ConfigError

__all__ = [
    "FAULT_KINDS",
    "ActuatorSettings",
    "FaultSpec",
    "SensorSettings",
    "SimSettings",
    "SuspensionSettings",
    "VehicleTruthSettings",
    "parse_settings",
]

#: Kinds of fault the simulated rig can inject.
FAULT_KINDS = (
    "nan",
    "stuck",
    "dropout",
    "stall",
    "comm_loss",
    "pressure_drop",
    "runaway",
    "stale",
    "out_of_range",
)


#: Upper bound of a platen's mass (kg): beyond, it is not a platen.
PLATEN_MAX_KG = 2000.0


class _Model(BaseModel):
    # Finite numbers only, each with a physical upper bound: a typo is refused
    # here, not met as an overflow in the plant.
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ActuatorSettings(_Model):
    """The servohydraulic posts (both posts share these)."""

    bandwidth_hz: float = Field(
        30.0, gt=0, le=200, description="-3 dB frequency of the closed position loop (Hz)"
    )
    valve_hz: float = Field(80.0, gt=0, le=1000.0, description="servo-valve natural frequency (Hz)")
    valve_damping: float = Field(0.7, gt=0, le=10.0, description="servo-valve damping ratio")
    delay_s: float = Field(0.002, ge=0, le=0.05, description="transport delay of the command (s)")
    force_capacity_n: float = Field(
        300e3, gt=0, le=1e7, description="force at full supply pressure (N): supply pressure x area"
    )
    end_stop_margin_m: float = Field(
        0.005, ge=0, le=0.5, description="mechanical end stops beyond the configured stroke (m)"
    )
    platen_mass_kg: float | tuple[float, float] = Field(
        100.0,
        description="moving mass between the load cell and the tyre (kg), one value or "
        "(middle, rear): the load cell reads the tyre force plus this mass times the "
        "post's acceleration",
    )

    @field_validator("platen_mass_kg")
    @classmethod
    def _platen(cls, v: float | tuple[float, float]) -> float | tuple[float, float]:
        for m in (v,) if isinstance(v, float | int) else v:
            if not 0.0 <= m <= PLATEN_MAX_KG:
                raise ValueError(
                    f"platen mass must lie in [0, {PLATEN_MAX_KG:g}] kg (a real platen is "
                    f"50-200 kg), got {m}"
                )
        return v

    @property
    def platen_masses_kg(self) -> tuple[float, float]:
        """The platen mass of the middle and the rear post (kg)."""
        v = self.platen_mass_kg
        return (float(v), float(v)) if isinstance(v, float | int) else (float(v[0]), float(v[1]))

    @model_validator(mode="after")
    def _loop_below_valve(self) -> ActuatorSettings:
        if self.bandwidth_hz >= 0.8 * self.valve_hz:
            raise ValueError(
                f"bandwidth_hz ({self.bandwidth_hz}) must be below 0.8 x valve_hz "
                f"({self.valve_hz}): a position loop cannot be faster than its valve"
            )
        return self


class SuspensionSettings(_Model):
    """The suspensions' spring law, stops, dampers and friction (the same on
    every axle; see :mod:`drivers.sim.springs`).

    With ``nonlinear = false`` only ``damping_scale`` applies: the springs
    are linear at the vehicle's stiffness and the stops, the damper
    asymmetry and the friction are absent.
    """

    spring_law: Literal["cubic", "air", "linear"] = Field(
        "cubic", description="cubic progression, polytropic air spring, or linear"
    )
    progression: float = Field(
        1.0, ge=0, le=1000.0, description="cubic law: k*d*(1 + progression*(d/reference_m)^2)"
    )
    reference_m: float = Field(0.1, gt=0, le=1.0, description="cubic law: deflection scale (m)")
    air_height_m: float = Field(
        0.25,
        ge=0.05,
        le=2.0,
        description="air law: gas volume over effective area, reservoir included (m)",
    )
    polytropic_index: float = Field(
        1.3, ge=1.0, le=1.4, description="air law: n of p*V^n = const (1 isothermal, 1.4 adiabatic)"
    )
    bump_clearance_m: float | None = Field(
        None, gt=0, le=0.5, description="compression from static to the bump stop (m); None: none"
    )
    rebound_clearance_m: float | None = Field(
        None, gt=0, le=0.5, description="extension from static to the rebound stop (m); None: none"
    )
    stop_stiffness_n_m: float = Field(
        2e6, gt=0, le=1e9, description="stiffness of a stop once its onset is passed (N/m)"
    )
    stop_onset_m: float = Field(
        0.01, ge=0, le=0.1, description="penetration over which a stop's stiffness builds up (m)"
    )
    damping_scale: float = Field(
        1.0,
        ge=0,
        le=10,
        description="damper condition: multiplies every damper; 0 disconnects them",
    )
    rebound_ratio: float = Field(
        2.0,
        gt=0,
        le=10,
        description="rebound (extension) / compression damping, same mean damping",
    )
    friction_n: float = Field(0.0, ge=0, le=1e5, description="Coulomb friction per suspension (N)")
    friction_velocity_m_s: float = Field(
        0.01,
        gt=0,
        le=10.0,
        description="velocity over which the friction force builds up (tanh) (m/s)",
    )

    @model_validator(mode="after")
    def _law_parameters(self) -> SuspensionSettings:
        own = {
            "cubic": {"progression", "reference_m"},
            "air": {"air_height_m", "polytropic_index"},
            "linear": set(),
        }
        stray = sorted((own["cubic"] | own["air"]) - own[self.spring_law] & self.model_fields_set)
        if stray:
            raise ValueError(
                f"{', '.join(stray)} do not apply to spring_law={self.spring_law!r} "
                f"(cubic: progression, reference_m; air: air_height_m, polytropic_index)"
            )
        if self.bump_clearance_m is None and self.rebound_clearance_m is None:
            stray = sorted({"stop_stiffness_n_m", "stop_onset_m"} & self.model_fields_set)
            if stray:
                raise ValueError(
                    f"{', '.join(stray)} set without a stop: give bump_clearance_m and/or "
                    f"rebound_clearance_m"
                )
        return self

    @property
    def has_stops(self) -> bool:
        """Whether a bump or rebound stop is configured."""
        return self.bump_clearance_m is not None or self.rebound_clearance_m is not None


class VehicleTruthSettings(_Model):
    """The simulated vehicle's truth, when it is not the rig's configured
    vehicle (``rig.vehicle``, what rigctl's models are told): a whole vehicle
    (``override``) and/or scale factors on it, so that a case "vehicle data
    30% off" is the configured vehicle as nominal and the sim's truth scaled.

    The scales act on physical quantities: the stiffness scale on ``k_i``
    (N/m), the mass scale on the sprung mass (so ``k_i/m`` of the truth is
    ``k_i/m * stiffness_scale / mass_scale``), the inertia scale on
    ``I_r = I/(m L^2)``, the damping scale on ``lambda = c_i/k_i`` (``c_i``
    then also follows the stiffness), and the unsprung-mass and tyre scales
    on every axle. Geometry (alpha, beta, gamma, L) only through ``override``.
    """

    override: VehicleConfig | None = Field(
        None, description="a complete vehicle replacing rig.vehicle as the truth"
    )
    mass_scale: float = Field(1.0, ge=0.25, le=4.0, description="sprung mass factor")
    inertia_ratio_scale: float = Field(1.0, ge=0.25, le=4.0, description="I_r factor")
    stiffness_scale: float | tuple[float, float, float] = Field(
        1.0, description="suspension stiffness factor, one or (front, middle, rear)"
    )
    damping_lambda_scale: float = Field(
        1.0, ge=0, le=10, description="factor on lambda = c/k (the dampers' rating)"
    )
    unsprung_mass_scale: float = Field(1.0, ge=0.25, le=4.0, description="axle mass factor")
    tyre_stiffness_scale: float = Field(1.0, ge=0.25, le=4.0, description="tyre stiffness factor")

    @field_validator("stiffness_scale")
    @classmethod
    def _stiffness(cls, v: float | tuple[float, float, float]) -> Any:
        for x in (v,) if isinstance(v, float | int) else v:
            if not 0.25 <= x <= 4.0:
                raise ValueError(f"stiffness scale factors must lie in [0.25, 4], got {x}")
        return v

    @property
    def stiffness_scales(self) -> tuple[float, float, float]:
        """The stiffness factor of the front, middle and rear suspension."""
        v = self.stiffness_scale
        if isinstance(v, float | int):
            return (float(v),) * 3
        return (float(v[0]), float(v[1]), float(v[2]))

    @property
    def is_identity(self) -> bool:
        """True when the truth is the configured vehicle itself."""
        return (
            self.override is None
            and all(
                getattr(self, f) == 1.0
                for f in (
                    "mass_scale",
                    "inertia_ratio_scale",
                    "damping_lambda_scale",
                    "unsprung_mass_scale",
                    "tyre_stiffness_scale",
                )
            )
            and self.stiffness_scales == (1.0, 1.0, 1.0)
        )


class SensorSettings(_Model):
    """One channel's sensor imperfections (absent keys take the kind's default)."""

    noise_std: float | None = Field(None, ge=0, le=1e9, description="white noise std, channel unit")
    offset: float = Field(0.0, ge=-1e9, le=1e9, description="constant offset, channel unit")
    gain: float = Field(
        1.0,
        ge=-100.0,
        le=100.0,
        description="factor on the true value (a sensor wired with the wrong sign: -1, "
        "mis-scaled: 2); non-zero. What rigctl is told (the channel's unit) does not change, "
        "as with a wrong calibration on a real rig",
    )

    @field_validator("gain")
    @classmethod
    def _gain(cls, v: float) -> float:
        if v == 0:
            raise ValueError("a sensor gain must be non-zero")
        return v

    bits: int | None = Field(None, ge=0, le=32, description="ADC bits over the range; 0 = none")
    measures: Literal["axle_accel", "post_accel", "tyre_force"] | None = Field(
        None,
        description="what the channel measures when its kind and name do not say it: an "
        "axle's or a post's acceleration, or the true tyre force (no platen inertia); the "
        "axle from the name (middle, rear) or the order",
    )


class FaultSpec(_Model):
    """A fault from the settings' ``faults`` list (see :mod:`drivers.sim.faults`)."""

    kind: Literal[
        "nan",
        "stuck",
        "dropout",
        "stall",
        "comm_loss",
        "pressure_drop",
        "runaway",
        "stale",
        "out_of_range",
    ]
    channel: str | None = None
    at_s: float | None = Field(None, ge=0, le=1e6, description="plant time when it starts (s)")
    duration_s: float | None = Field(
        None, gt=0, le=1e6, description="how long it lasts (s); None: ever"
    )
    fraction: float | None = Field(
        None, ge=0, lt=1, description="pressure_drop: remaining force capacity fraction"
    )
    flagged: bool | None = Field(None, description="stall: also set ACTUATOR_FAULT")
    velocity_m_s: float | None = Field(
        None,
        ge=-100.0,
        le=100.0,
        description="runaway: the post's signed speed (m/s); default 1.5 x its limit",
    )
    value: float | None = Field(
        None,
        ge=-1e12,
        le=1e12,
        description="out_of_range: the raw reading, outside the channel's range "
        "(channel unit); default 10 % of the span above the range",
    )


class SimSettings(_Model):
    """All settings of the simulated rig."""

    seed: int = Field(0, ge=0, le=2**63 - 1, description="random generator seed")
    nonlinear: bool = True
    noise: bool | float = Field(True, description="sensor noise on/off, or a scale factor")
    faults: list[FaultSpec] = Field(default_factory=list, max_length=1000)
    internal_rate_hz: float = Field(
        1000.0, ge=500, le=20000, description="lowest integration rate; substeps below it (Hz)"
    )
    actuator: ActuatorSettings = Field(default_factory=ActuatorSettings)
    suspension: SuspensionSettings = Field(default_factory=SuspensionSettings)
    vehicle: VehicleTruthSettings = Field(default_factory=VehicleTruthSettings)
    sensors: dict[str, SensorSettings] = Field(default_factory=dict)
    default_bits: int = Field(16, ge=0, le=32, description="ADC bits when a channel gives none")

    @property
    def noise_scale(self) -> float:
        if isinstance(self.noise, bool):
            return 1.0 if self.noise else 0.0
        if not 0 <= self.noise <= 1000:
            raise ConfigError(
                f"sim settings: noise scale must be 0 <= value <= 1000, got {self.noise}"
            )
        return float(self.noise)


def parse_settings(settings: Mapping[str, Any] | SimSettings | None) -> SimSettings:
    """Validate the simulated rig's settings.

    Raises
    ------
    ConfigError
        Naming ``driver.settings``, the field path, the value and what is allowed.
    """
    if isinstance(settings, SimSettings):
        return settings
    try:
        parsed = SimSettings.model_validate(dict(settings or {}))
    except ValidationError as exc:
        raise ConfigError(
            format_validation_error(exc, "driver.settings (sim)", model=SimSettings)
        ) from None
    _ = parsed.noise_scale  # validates a negative scale
    return parsed
