"""Settings of the simulated rig (``[driver.settings]`` of a rig file with
``driver.name = "sim"``), validated by pydantic like the rest of the
configuration so that a typo is an error, not a silently ignored value.

Every default describes a plausible heavy-vehicle rig (see ``domain.md``):
a servohydraulic post with a ~30 Hz closed-loop bandwidth and an 80 Hz
servo-valve, an air suspension with progressive springs and asymmetric
dampers, and sensors with small realistic noise and 16-bit converters.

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

    [driver.settings.suspension]
    rebound_ratio = 2.0
    friction_n = 0.0          # a steel leaf spring has kN of friction

    [driver.settings.sensors.middle_load]
    noise_std = 80.0          # N
    offset = 150.0

    [[driver.settings.faults]]
    kind = "dropout"
    channel = "middle_load"
    at_s = 2.0
    duration_s = 0.5
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from rigctl.config import format_validation_error
from rigctl.errors import ConfigError

__all__ = [
    "FAULT_KINDS",
    "ActuatorSettings",
    "FaultSpec",
    "SensorSettings",
    "SimSettings",
    "SuspensionSettings",
    "parse_settings",
]

#: Kinds of fault the simulated rig can inject.
FAULT_KINDS = ("nan", "stuck", "dropout", "stall", "comm_loss", "pressure_drop")


class _Model(BaseModel):
    # Finite numbers only, each with a physical upper bound: a typo is refused
    # here, not met as an overflow in the plant.
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class ActuatorSettings(_Model):
    """The servohydraulic posts (both posts share these)."""

    bandwidth_hz: float = Field(
        30.0, gt=0, le=200, description="-3 dB frequency of the closed position loop (Hz)"
    )
    valve_hz: float = Field(80.0, gt=0, le=1000.0,
                            description="servo-valve natural frequency (Hz)")
    valve_damping: float = Field(0.7, gt=0, le=10.0, description="servo-valve damping ratio")
    delay_s: float = Field(0.002, ge=0, le=0.05, description="transport delay of the command (s)")
    force_capacity_n: float = Field(
        300e3, gt=0, le=1e7,
        description="force at full supply pressure (N): supply pressure x area"
    )
    end_stop_margin_m: float = Field(
        0.005, ge=0, le=0.5, description="mechanical end stops beyond the configured stroke (m)"
    )

    @model_validator(mode="after")
    def _loop_below_valve(self) -> ActuatorSettings:
        if self.bandwidth_hz >= 0.8 * self.valve_hz:
            raise ValueError(
                f"bandwidth_hz ({self.bandwidth_hz}) must be below 0.8 x valve_hz "
                f"({self.valve_hz}): a position loop cannot be faster than its valve"
            )
        return self


class SuspensionSettings(_Model):
    """Nonlinearity of the suspensions (used only when ``nonlinear`` is true)."""

    progression: float = Field(
        1.0, ge=0, le=1000.0,
        description="cubic spring hardening: k*d*(1 + progression*(d/reference_m)^2)"
    )
    reference_m: float = Field(0.1, gt=0, le=1.0,
                               description="deflection scale of the progression (m)")
    rebound_ratio: float = Field(
        2.0, gt=0, le=20.0,
        description="rebound (extension) / compression damping, same mean damping"
    )
    friction_n: float = Field(0.0, ge=0, le=1e5, description="Coulomb friction per suspension (N)")
    friction_velocity_m_s: float = Field(
        0.01, gt=0, le=10.0,
        description="velocity over which the friction force builds up (tanh) (m/s)"
    )


class SensorSettings(_Model):
    """One channel's sensor imperfections (absent keys take the kind's default)."""

    noise_std: float | None = Field(None, ge=0, le=1e9,
                                    description="white noise std, channel unit")
    offset: float = Field(0.0, ge=-1e9, le=1e9, description="constant offset, channel unit")
    bits: int | None = Field(None, ge=0, le=32, description="ADC bits over the range; 0 = none")


class FaultSpec(_Model):
    """A fault from the settings' ``faults`` list (see :mod:`drivers.sim.faults`)."""

    kind: Literal["nan", "stuck", "dropout", "stall", "comm_loss", "pressure_drop"]
    channel: str | None = None
    at_s: float | None = Field(None, ge=0, le=1e6, description="plant time when it starts (s)")
    duration_s: float | None = Field(None, gt=0, le=1e6,
                                     description="how long it lasts (s); None: ever")
    fraction: float | None = Field(
        None, ge=0, lt=1, description="pressure_drop: remaining force capacity fraction"
    )
    flagged: bool | None = Field(None, description="stall: also set ACTUATOR_FAULT")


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
    sensors: dict[str, SensorSettings] = Field(default_factory=dict)
    default_bits: int = Field(16, ge=0, le=32, description="ADC bits when a channel gives none")

    @property
    def noise_scale(self) -> float:
        if isinstance(self.noise, bool):
            return 1.0 if self.noise else 0.0
        if not 0 <= self.noise <= 1000:
            raise ConfigError(f"sim settings: noise scale must be 0 <= value <= 1000, got "
                              f"{self.noise}")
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
        raise ConfigError(format_validation_error(exc, "driver.settings (sim)",
                                                  model=SimSettings)) from None
    _ = parsed.noise_scale  # validates a negative scale
    return parsed
