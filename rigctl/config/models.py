"""The pydantic models of a rig configuration: the rig, its channels,
calibrations, actuators, driver and safety limits. Every model forbids
unknown keys and bounds every number.

The rig's other sections live beside it and are re-exported here: the
vehicle in :mod:`rigctl.config.vehicle`, identification, zeroing and
iteration in :mod:`rigctl.config.procedures`, monitoring, recording and the
service in :mod:`rigctl.config.services`, the shared base model and bounds
in :mod:`rigctl.config.bounds`."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from rigctl.config.bounds import (
    MAX_BAND_HZ,
    MAX_DURATION_S,
    MAX_ENGINEERING_VALUE,
    MAX_RAMP_S,
    MAX_RECORD_VALUES,
    ConfigModel,
)
from rigctl.config.procedures import IdentifyConfig, IterationConfig, ZeroConfig
from rigctl.config.services import MonitoringConfig, RecordingConfig, ServiceConfig, TlsConfig
from rigctl.config.vehicle import VehicleConfig
from rigctl.errors import ConfigError

__all__ = [
    "CONFIG_DIR",
    "ENV_CONFIG_FILE",
    "ENV_PREFIX",
    "MAX_BAND_HZ",
    "MAX_DURATION_S",
    "MAX_ENGINEERING_VALUE",
    "MAX_RAMP_S",
    "MAX_RECORD_VALUES",
    "ActuatorConfig",
    "CalibrationConfig",
    "ChannelConfig",
    "DriverConfig",
    "IdentifyConfig",
    "IterationConfig",
    "MonitoringConfig",
    "RecordingConfig",
    "RigConfig",
    "SafetyConfig",
    "ServiceConfig",
    "TlsConfig",
    "VehicleConfig",
    "ZeroConfig",
]

ENV_PREFIX = "RIGCTL_"
ENV_CONFIG_FILE = "RIGCTL_CONFIG"
#: The repository's configuration folder (present in a source checkout).
CONFIG_DIR = Path(__file__).resolve().parents[2] / "config"

# Peak velocity and acceleration of a minimum-jerk move of unit distance and
# duration: the ramp of rigctl.runtime.preflight.ramp_duration_s.
_MJ_PEAK_VELOCITY = 1.875
_MJ_PEAK_ACCELERATION = 10.0 / 3.0**0.5


def _longest_ramp_s(a: ActuatorConfig, safety: SafetyConfig) -> float:
    """Duration (s) of the ramp across the whole stroke (2 x ``stroke_m``)."""
    distance = 2.0 * a.stroke_m
    return max(
        safety.ramp_min_time_s,
        _MJ_PEAK_VELOCITY * distance / (safety.ramp_velocity_fraction * a.velocity_m_s),
        (_MJ_PEAK_ACCELERATION * distance / a.acceleration_m_s2) ** 0.5,
    )


# --------------------------------------------------------------------------- rig


class CalibrationConfig(ConfigModel):
    """Conversion between volts and engineering units of an analog channel.

    ``linear``: ``value = gain * volts + offset``. ``polynomial``:
    ``value = sum(coefficients[i] * volts**i)`` (ascending powers).
    """

    type: Literal["linear", "polynomial"] = "linear"
    gain: float = Field(1.0, ge=-MAX_ENGINEERING_VALUE, le=MAX_ENGINEERING_VALUE)
    offset: float = Field(0.0, ge=-MAX_ENGINEERING_VALUE, le=MAX_ENGINEERING_VALUE)
    coefficients: tuple[float, ...] | None = Field(None, max_length=10)
    volts_range: tuple[float, float] = (-10.0, 10.0)

    @model_validator(mode="after")
    def _check(self) -> CalibrationConfig:
        if self.type == "polynomial" and not self.coefficients:
            raise ValueError("a polynomial calibration needs 'coefficients'")
        if self.type == "linear" and self.gain == 0:
            raise ValueError("a linear calibration needs a non-zero 'gain'")
        lo, hi = self.volts_range
        if not -1000.0 <= lo < hi <= 1000.0:
            raise ValueError(
                f"volts_range must be (low, high) with -1000 <= low < high <= 1000 "
                f"V, got {lo}, {hi}"
            )
        big = [c for c in self.coefficients or () if not abs(c) <= MAX_ENGINEERING_VALUE]
        if big:
            raise ValueError(
                f"coefficients must lie within +/-{MAX_ENGINEERING_VALUE:g}, got {big}"
            )
        return self


class ChannelConfig(ConfigModel):
    """One measured channel of the rig.

    ``address`` is the driver's name for the source (a DAQ terminal such as
    ``Dev1/ai0``, a DBC signal); the simulated rig uses the channel name.
    ``range`` is the sensor's physical range, used by the supervisor's
    sanity check (a reading outside it is a sensor fault). ``kind`` is
    required: it says what the sensor measures (a driver reads the channel by
    it), and an actuator's position channel must be of kind ``actuator``, its
    force channel of kind ``load``.
    """

    name: str = Field(min_length=1)
    unit: str = ""
    kind: Literal["lvdt", "load", "actuator", "accel", "setpoint", "road", "other"] = Field(
        description="what the channel measures"
    )
    description: str = ""
    address: str = ""
    range: tuple[float, float] | None = None
    calibration: CalibrationConfig | None = None

    @field_validator("range")
    @classmethod
    def _range(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not -MAX_ENGINEERING_VALUE <= v[0] < v[1] <= MAX_ENGINEERING_VALUE:
            raise ValueError(
                f"range must be (low, high) with low < high, both within "
                f"+/-{MAX_ENGINEERING_VALUE:g}, got {list(v)}"
            )
        return v

    def to_channel(self):  # -> rigctl.signals.Channel (imported lazily: config is a leaf)
        from rigctl.signals import Channel

        return Channel(self.name, self.unit, self.kind, self.description)


class ActuatorConfig(ConfigModel):
    """One servohydraulic actuator and its limits.

    Stroke is symmetric about ``home_m``: the setpoint must stay within
    ``home_m +/- stroke_m``.
    """

    name: str = Field(min_length=1)
    drive_channel: str = Field(min_length=1, description="channel name in drive files")
    position_channel: str = Field(min_length=1, description="measured actuator position")
    force_channel: str = Field(min_length=1, description="load cell under the actuator")
    stroke_m: float = Field(0.100, gt=0, le=1.0, description="half stroke (m)")
    velocity_m_s: float = Field(1.0, ge=1e-3, le=10.0, description="velocity limit (m/s)")
    acceleration_m_s2: float = Field(
        60.0, ge=1e-2, le=2000.0, description="acceleration limit (m/s^2)"
    )
    force_n: float = Field(250e3, gt=0, le=1e7, description="|load cell force| limit (N)")
    home_m: float = Field(0.0, ge=-1.0, le=1.0, description="home position (m)")
    # 0 by default: a rig that does not state its platen gets no inertia
    # correction (rigctl assess says so), rather than a guess.
    platen_mass_kg: float = Field(
        0.0,
        ge=0.0,
        le=2000.0,
        description="moving mass between the load cell and the tyre (kg): the load cell reads "
        "the wheel force plus this mass times the post's acceleration (rigctl assess)",
    )
    accel_channel: str | None = Field(
        None,
        min_length=1,
        description="an accelerometer on the post (channel of kind accel), for the platen's "
        "inertia; None: the post's acceleration from its position channel",
    )


class DriverConfig(ConfigModel):
    """Which driver runs the rig: a registered name (``sim``, ``can``,
    ``analog``, or an entry point of group ``rigctl.drivers``) or an import
    path ``package.module:Class``. ``settings`` are validated by the driver."""

    name: str = Field("sim", min_length=1)
    settings: dict[str, Any] = Field(default_factory=dict)


class SafetyConfig(ConfigModel):
    """Limits and ramps of the safety supervisor."""

    ramp_velocity_fraction: float = Field(
        0.2, ge=0.01, le=1, description="ramp speed as a fraction of the velocity limit"
    )
    ramp_min_time_s: float = Field(1.0, ge=0, le=300.0, description="shortest ramp in or out (s)")
    tracking_error_m: float = Field(
        0.010, gt=0, le=1.0, description="|setpoint - position| trip (m)"
    )
    tracking_lag_s: float = Field(
        0.02,
        ge=0,
        le=0.5,
        description="actuator lag allowed by the tracking check: the position is compared "
        "with the span of the setpoints over this window (s)",
    )
    stuck_samples: int = Field(
        200,
        ge=2,
        le=100_000,
        description="identical readings in a row that count as a stuck sensor",
    )
    heartbeat_timeout_s: float = Field(
        0.05, gt=0, le=10.0, description="driver silence that trips (s)"
    )
    trip_on_warning: bool = False
    join: Literal["refuse", "ramp"] = Field(
        "refuse",
        description="a drive end that is not at rest: refuse the drive, or join it to rest "
        "with a ramp within the limits (rigctl play --join)",
    )
    motion_filter_hz: float = Field(
        60.0,
        gt=0,
        le=200.0,
        description="corner frequency of the estimator of actuator velocity and acceleration "
        "that the velocity and acceleration trips check (Hz): every pole of the critically "
        "damped filter at 2 pi x this; below the Nyquist frequency of the rig's sample rate",
    )


def _default_channels() -> list[ChannelConfig]:
    return [
        ChannelConfig(
            name="front_lvdt",
            unit="m",
            kind="lvdt",
            range=(-0.2, 0.2),
            description="front suspension deflection",
        ),
        ChannelConfig(
            name="middle_lvdt",
            unit="m",
            kind="lvdt",
            range=(-0.2, 0.2),
            description="middle suspension deflection",
        ),
        ChannelConfig(
            name="rear_lvdt",
            unit="m",
            kind="lvdt",
            range=(-0.2, 0.2),
            description="rear suspension deflection",
        ),
        ChannelConfig(
            name="middle_load",
            unit="N",
            kind="load",
            range=(-5e5, 5e5),
            description="load cell under the middle actuator",
        ),
        ChannelConfig(
            name="rear_load",
            unit="N",
            kind="load",
            range=(-5e5, 5e5),
            description="load cell under the rear actuator",
        ),
        ChannelConfig(
            name="middle_actuator",
            unit="m",
            kind="actuator",
            range=(-0.15, 0.15),
            description="middle actuator position",
        ),
        ChannelConfig(
            name="rear_actuator",
            unit="m",
            kind="actuator",
            range=(-0.15, 0.15),
            description="rear actuator position",
        ),
        ChannelConfig(
            name="middle_accel",
            unit="m/s^2",
            kind="accel",
            range=(-500.0, 500.0),
            description="middle axle vertical acceleration",
        ),
        ChannelConfig(
            name="rear_accel",
            unit="m/s^2",
            kind="accel",
            range=(-500.0, 500.0),
            description="rear axle vertical acceleration",
        ),
    ]


def _default_actuators() -> list[ActuatorConfig]:
    return [
        # the built-in simulated rig's posts carry 100 kg platens (the sim's default)
        ActuatorConfig(
            name="middle",
            drive_channel="middle_drive",
            position_channel="middle_actuator",
            force_channel="middle_load",
            platen_mass_kg=100.0,
        ),
        ActuatorConfig(
            name="rear",
            drive_channel="rear_drive",
            position_channel="rear_actuator",
            force_channel="rear_load",
            platen_mass_kg=100.0,
        ),
    ]


class RigConfig(ConfigModel):
    """The whole rig: channels, actuators, driver, vehicle and procedures."""

    name: str = Field("sim-rig", min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = "simulated two-post rig with the paper's tanker trailer"
    sample_rate_hz: float = Field(1000.0, ge=100.0, le=2048.0)
    channels: list[ChannelConfig] = Field(default_factory=_default_channels, max_length=256)
    actuators: list[ActuatorConfig] = Field(default_factory=_default_actuators, max_length=16)
    driver: DriverConfig = Field(default_factory=DriverConfig)
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    iteration: IterationConfig = Field(default_factory=IterationConfig)
    monitoring: MonitoringConfig = Field(default_factory=MonitoringConfig)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)
    service: ServiceConfig = Field(default_factory=ServiceConfig)

    @model_validator(mode="after")
    def _motion_filter_below_nyquist(self) -> RigConfig:
        fc, fs = self.safety.motion_filter_hz, self.sample_rate_hz
        if not fc < fs / 2:
            raise ValueError(
                f"safety.motion_filter_hz ({fc:g} Hz) must be below the Nyquist frequency of "
                f"sample_rate_hz ({fs / 2:g} Hz); lower it (a servohydraulic post needs 40-80 Hz) "
                f"or raise sample_rate_hz"
            )
        return self

    @model_validator(mode="after")
    def _consistent(self) -> RigConfig:
        names = [c.name for c in self.channels]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"duplicate channel names {dup}")
        if not self.actuators:
            raise ValueError("a rig needs at least one actuator")
        drives = [a.drive_channel for a in self.actuators]
        if len(set(drives)) != len(drives):
            raise ValueError(f"actuators share drive channels {drives}")
        kinds = {c.name: c.kind for c in self.channels}
        for a in self.actuators:
            for what, kind in (("position_channel", "actuator"), ("force_channel", "load")):
                ch = getattr(a, what)
                if ch not in names:
                    raise ValueError(
                        f"actuator {a.name!r}: {what} {ch!r} is not a configured channel "
                        f"({', '.join(names)})"
                    )
                if kinds[ch] != kind:
                    raise ValueError(
                        f"actuator {a.name!r}: {what} {ch!r} is of kind {kinds[ch]!r}; it must "
                        f"be of kind {kind!r}"
                    )
            if a.drive_channel in names:
                raise ValueError(
                    f"actuator {a.name!r}: drive channel {a.drive_channel!r} clashes with a "
                    f"measured channel"
                )
            ramp_s = _longest_ramp_s(a, self.safety)
            if not ramp_s <= MAX_RAMP_S:
                raise ValueError(
                    f"actuator {a.name!r}: a ramp over its full stroke would take {ramp_s:.4g} s "
                    f"(stroke_m={a.stroke_m:g}, velocity_m_s={a.velocity_m_s:g}, "
                    f"acceleration_m_s2={a.acceleration_m_s2:g}, safety.ramp_velocity_fraction="
                    f"{self.safety.ramp_velocity_fraction:g}); at most {MAX_RAMP_S:g} s is allowed"
                )
        columns = len(self.channels) + 2 * len(self.actuators)
        n_values = self.iteration.identify.duration_s * self.sample_rate_hz * columns
        if not n_values <= MAX_RECORD_VALUES:
            raise ValueError(
                f"iteration.identify.duration_s={self.iteration.identify.duration_s:g} s at "
                f"{self.sample_rate_hz:g} Hz over {columns} columns is {n_values:.3g} values; at "
                f"most {MAX_RECORD_VALUES:.3g} fit in memory (shorten the excitation)"
            )
        return self

    # -- convenience ---------------------------------------------------------------

    @property
    def key_prefix(self) -> str:
        """Zenoh key prefix with the rig name filled in."""
        return self.monitoring.key_prefix.replace("{rig}", self.name)

    def channel(self, name: str) -> ChannelConfig:
        for c in self.channels:
            if c.name == name:
                return c
        raise ConfigError(
            f"rig {self.name!r} has no channel {name!r}; channels are "
            f"{', '.join(c.name for c in self.channels)}"
        )

    def actuator(self, name: str) -> ActuatorConfig:
        for a in self.actuators:
            if name in (a.name, a.drive_channel):
                return a
        raise ConfigError(
            f"rig {self.name!r} has no actuator {name!r}; actuators are "
            f"{', '.join(a.name for a in self.actuators)}"
        )

    @property
    def drive_channels(self) -> list[str]:
        return [a.drive_channel for a in self.actuators]

    def measured_channels(self):  # -> list[rigctl.signals.Channel]
        return [c.to_channel() for c in self.channels]

    def setpoint_channels(self):  # -> list[rigctl.signals.Channel]
        from rigctl.signals import Channel

        return [
            Channel(a.drive_channel, "m", "setpoint", f"{a.name} actuator setpoint")
            for a in self.actuators
        ]
