"""Configuration: pydantic models of the rig, the vehicle, iteration and
monitoring, and the loader for TOML files with environment and CLI overrides.

Every model forbids unknown keys (``extra="forbid"``) so that a typo in a file
is an error, not a silently ignored setting. The defaults describe the
built-in simulated rig carrying the paper's tanker trailer (Table 3
parameters), so every command works on a fresh install without any file.

Precedence, lowest first: the model defaults, the TOML file, environment
variables ``RIGCTL_<FIELD>`` (nested fields joined by ``__``, e.g.
``RIGCTL_MONITORING__ENABLED=false``), then CLI flags passed as
``overrides``. ``RIGCTL_CONFIG`` names the rig file when none is given.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from rigctl.errors import ConfigError

__all__ = [
    "ActuatorConfig",
    "CalibrationConfig",
    "ChannelConfig",
    "DriverConfig",
    "IdentifyConfig",
    "IterationConfig",
    "MonitoringConfig",
    "RigConfig",
    "SafetyConfig",
    "VehicleConfig",
    "ZeroConfig",
    "format_validation_error",
    "load_rig_config",
    "load_vehicle_config",
    "read_toml",
]

ENV_PREFIX = "RIGCTL_"
ENV_CONFIG_FILE = "RIGCTL_CONFIG"
#: The repository's configuration folder (present in a source checkout).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


# --------------------------------------------------------------------------- vehicle


class VehicleConfig(_Model):
    """Pitch-plane parameters of the vehicle (the paper's Tables 1-3).

    Geometry follows ``model-notes.md``: the front axle is ``alpha*L`` ahead
    of the centre of gravity, the middle axle ``beta*L`` and the rear axle
    ``gamma*L`` behind it, ``alpha + gamma = 1``. Stiffness is per unit
    sprung mass, damping is stiffness-proportional (``c_i = lambda*k_i``).
    """

    name: str = "tanker-optimised"
    description: str = ""
    mass_kg: float = Field(19535.0, gt=0, description="sprung mass m (kg)")
    wheelbase_m: float = Field(5.06, gt=0, description="front-to-rear axle distance L (m)")
    alpha: float = Field(0.58, gt=0, lt=1, description="front axle ahead of the Cg, / L")
    beta: float = Field(0.173, description="middle axle behind the Cg, / L")
    gamma: float = Field(0.42, gt=0, lt=1, description="rear axle behind the Cg, / L")
    inertia_ratio: float = Field(0.140, gt=0, description="I_r = I / (m L^2)")
    stiffness_per_mass: tuple[float, float, float] = Field(
        (44.32, 43.37, 43.37), description="k_i / m for front, middle, rear (N/(kg m))"
    )
    damping_lambda_s: float = Field(0.010, ge=0, description="c_i / k_i (s)")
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
        for axle, k in zip(("front", "middle", "rear"), v, strict=True):
            if not k > 0:
                raise ValueError(f"{axle} stiffness per unit mass must be > 0 N/(kg m), got {k}")
        return v

    @field_validator("unsprung_mass_kg", "tyre_stiffness_n_m", "tyre_damping_n_s_m")
    @classmethod
    def _non_negative(cls, v: tuple[float, float, float] | None) -> Any:
        if v is not None and any(not x >= 0 for x in v):
            raise ValueError(f"values must be >= 0, got {list(v)}")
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


# --------------------------------------------------------------------------- rig


class CalibrationConfig(_Model):
    """Conversion between volts and engineering units of an analog channel.

    ``linear``: ``value = gain * volts + offset``. ``polynomial``:
    ``value = sum(coefficients[i] * volts**i)`` (ascending powers).
    """

    type: Literal["linear", "polynomial"] = "linear"
    gain: float = 1.0
    offset: float = 0.0
    coefficients: tuple[float, ...] | None = None
    volts_range: tuple[float, float] = (-10.0, 10.0)

    @model_validator(mode="after")
    def _check(self) -> CalibrationConfig:
        if self.type == "polynomial" and not self.coefficients:
            raise ValueError("a polynomial calibration needs 'coefficients'")
        if self.type == "linear" and self.gain == 0:
            raise ValueError("a linear calibration needs a non-zero 'gain'")
        lo, hi = self.volts_range
        if not lo < hi:
            raise ValueError(f"volts_range must be (low, high) with low < high, got {lo}, {hi}")
        return self


class ChannelConfig(_Model):
    """One measured channel of the rig.

    ``address`` is the driver's name for the source (a DAQ terminal such as
    ``Dev1/ai0``, a DBC signal); the simulated rig uses the channel name.
    ``range`` is the sensor's physical range, used by the supervisor's
    sanity check (a reading outside it is a sensor fault).
    """

    name: str = Field(min_length=1)
    unit: str = ""
    kind: Literal["lvdt", "load", "actuator", "accel", "setpoint", "road", "other"] = "other"
    description: str = ""
    address: str = ""
    range: tuple[float, float] | None = None
    calibration: CalibrationConfig | None = None

    @field_validator("range")
    @classmethod
    def _range(cls, v: tuple[float, float] | None) -> tuple[float, float] | None:
        if v is not None and not v[0] < v[1]:
            raise ValueError(f"range must be (low, high) with low < high, got {list(v)}")
        return v

    def to_channel(self):  # -> rigctl.signals.Channel (imported lazily: config is a leaf)
        from rigctl.signals import Channel

        return Channel(self.name, self.unit, self.kind, self.description)


class ActuatorConfig(_Model):
    """One servohydraulic actuator and its limits.

    Stroke is symmetric about ``home_m``: the setpoint must stay within
    ``home_m +/- stroke_m``.
    """

    name: str = Field(min_length=1)
    drive_channel: str = Field(min_length=1, description="channel name in drive files")
    position_channel: str = Field(min_length=1, description="measured actuator position")
    force_channel: str = Field(min_length=1, description="load cell under the actuator")
    stroke_m: float = Field(0.100, gt=0, description="half stroke (m)")
    velocity_m_s: float = Field(1.0, gt=0, description="velocity limit (m/s)")
    acceleration_m_s2: float = Field(60.0, gt=0, description="acceleration limit (m/s^2)")
    force_n: float = Field(250e3, gt=0, description="|load cell force| limit (N)")
    home_m: float = Field(0.0, description="home position (m)")


class DriverConfig(_Model):
    """Which driver runs the rig: a registered name (``sim``, ``can``,
    ``analog``, or an entry point of group ``rigctl.drivers``) or an import
    path ``package.module:Class``. ``settings`` are validated by the driver."""

    name: str = Field("sim", min_length=1)
    settings: dict[str, Any] = Field(default_factory=dict)


class SafetyConfig(_Model):
    """Limits and ramps of the safety supervisor."""

    ramp_velocity_fraction: float = Field(
        0.2, gt=0, le=1, description="ramp speed as a fraction of the velocity limit"
    )
    ramp_min_time_s: float = Field(1.0, ge=0, description="shortest ramp in or out (s)")
    tracking_error_m: float = Field(0.010, gt=0, description="|setpoint - position| trip (m)")
    tracking_lag_s: float = Field(
        0.02, ge=0, le=0.5,
        description="actuator lag allowed by the tracking check: the position is compared "
        "with the span of the setpoints over this window (s)",
    )
    stuck_samples: int = Field(
        200, ge=2, description="identical readings in a row that count as a stuck sensor"
    )
    heartbeat_timeout_s: float = Field(0.05, gt=0, description="driver silence that trips (s)")
    trip_on_warning: bool = False


class IdentifyConfig(_Model):
    """System identification excitation (``rigctl identify``)."""

    # Pink noise over 0.3-30 Hz at 0.7 mm RMS peaks near half of the default
    # actuators' velocity (1 m/s) and acceleration (60 m/s^2) limits.
    level_rms_m: float = Field(0.0007, gt=0, description="RMS displacement per actuator (m)")
    band_hz: tuple[float, float] = Field((0.3, 30.0), description="excitation band (Hz)")
    duration_s: float = Field(120.0, gt=0)
    spectrum: Literal["white", "pink"] = "pink"
    signal: Literal["random", "periodic-random"] = "random"
    segment_s: float = Field(8.0, gt=0, description="FRF segment length (s): resolution 1/segment")
    estimator: Literal["H1", "H2", "Hv"] = "H1"
    seed: int = 0

    @field_validator("band_hz")
    @classmethod
    def _band(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not 0 <= v[0] < v[1]:
            raise ValueError(f"band must be (low, high) Hz with 0 <= low < high, got {list(v)}")
        return v


class ZeroConfig(_Model):
    """Zeroing at rest before a session's first motion (:mod:`rigctl.zeroing`)."""

    duration_s: float = Field(
        2.0, ge=0, description="time the rig is held at rest while every LVDT and load channel "
        "is read (s); 0: no zeroing")
    drift_limit: float = Field(
        1.0, gt=0, description="refuse when a channel's drift (mean of the last third minus "
        "the first) exceeds this many noise standard deviations")


class IterationConfig(_Model):
    """Drive-file iteration (``rigctl iterate``)."""

    tolerance_pct: float = Field(3.0, gt=0, description="RMS error goal per channel (%)")
    max_iterations: int = Field(8, ge=1)
    gain: float = Field(1.0, gt=0, le=2.0)
    update: Literal["classic", "adaptive", "describing", "anderson", "newton"] = "newton"
    inverse: Literal["tikhonov", "tsvd"] = "tikhonov"
    regularisation: float = Field(1e-3, ge=0, description="Tikhonov parameter, relative")
    condition_limit: float = Field(1e3, gt=1, description="TSVD condition-number threshold")
    band_hz: tuple[float, float] = Field((0.3, 40.0), description="correction band (Hz)")
    drive_limit_action: Literal["clip", "stop"] = "clip"
    initial_drive: Literal["auto", "frf", "model"] = "auto"
    fade_s: float = Field(
        1.0, ge=0, description="fade of every drive's first and last seconds to rest (s)")
    liftoff_fraction: float = Field(
        0.05, ge=0, lt=1, description="a wheel whose load cell reads below this fraction of "
        "its mean is off its post; those samples are left out of the correction (0: off)")
    model_steps: int = Field(
        2, ge=0, description="newton update: steps on the calibrated vehicle model before the "
        "Anderson step takes over")
    error_band_hz: tuple[float, float] | None = Field(
        None, description="band of the judged RMS error (Hz), inside band_hz; default band_hz")
    repeat_best: Literal["auto", "always", "never"] = Field(
        "auto", description="play the best drive once more at the end for the error budget's "
        "repeatability floor: auto = in virtual time only")
    model_residual_limit_pct: float = Field(
        15.0, gt=0, description="newton update: no model step when the calibration's fit "
        "residual exceeds this (%)")
    model_disagreement_limit_pct: float = Field(
        150.0, gt=0, description="newton update: no model step when its predicted response "
        "change and the FRF's differ by more than this (% of the model's)")
    zero: ZeroConfig = Field(default_factory=ZeroConfig)
    identify: IdentifyConfig = Field(default_factory=IdentifyConfig)

    @model_validator(mode="after")
    def _error_band_inside_the_correction_band(self) -> IterationConfig:
        if self.error_band_hz is not None:
            lo, hi = self.error_band_hz
            b_lo, b_hi = self.band_hz
            if not 0 < lo < hi:
                raise ValueError(f"error_band_hz must be (low, high) Hz with 0 < low < high, "
                                 f"got {list(self.error_band_hz)}")
            if lo < b_lo or hi > b_hi:
                raise ValueError(f"error_band_hz {list(self.error_band_hz)} must lie inside the "
                                 f"correction band band_hz {list(self.band_hz)}: no update "
                                 f"corrects the error outside it")
        return self


class TlsConfig(_Model):
    """Certificate files (paths) for Zenoh ``tls/`` endpoints; the mapping to
    Zenoh's keys is in :mod:`rigctl.monitoring.session`."""

    root_ca_certificate: str
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    enable_mtls: bool | None = Field(
        None, description="mutual TLS: a listener requires client certificates, a connecting "
        "session presents one; default on when connect_certificate and connect_private_key are set",
    )


class MonitoringConfig(_Model):
    """Live publication over Eclipse Zenoh.

    The defaults keep everything on loopback: multicast scouting off, one
    listening endpoint on ``tcp/127.0.0.1``. A deployment that leaves the
    machine sets ``listen``/``connect`` and, usually, ``tls`` and a user.
    """

    enabled: bool = True
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    key_prefix: str = Field("rigctl/{rig}", description="{rig} is replaced by the rig name")
    block_period_s: float = Field(0.02, gt=0, description="sample block publication period")
    tls: TlsConfig | None = None
    user: str | None = None
    password: str | None = None
    auth_dictionary_file: str | None = Field(
        None, description="user:password lines a listening session accepts (Zenoh usrpwd)"
    )


class RecordingConfig(_Model):
    """Streaming MCAP recording."""

    chunk_period_s: float = Field(
        0.5, gt=0, le=1.0, description="flush a chunk at least this often (s)"
    )
    queue_blocks: int = Field(256, ge=4, description="blocks the loop may queue before dropping")


def _default_channels() -> list[ChannelConfig]:
    return [
        ChannelConfig(name="front_lvdt", unit="m", kind="lvdt", range=(-0.2, 0.2),
                      description="front suspension deflection"),
        ChannelConfig(name="middle_lvdt", unit="m", kind="lvdt", range=(-0.2, 0.2),
                      description="middle suspension deflection"),
        ChannelConfig(name="rear_lvdt", unit="m", kind="lvdt", range=(-0.2, 0.2),
                      description="rear suspension deflection"),
        ChannelConfig(name="middle_load", unit="N", kind="load", range=(-5e5, 5e5),
                      description="load cell under the middle actuator"),
        ChannelConfig(name="rear_load", unit="N", kind="load", range=(-5e5, 5e5),
                      description="load cell under the rear actuator"),
        ChannelConfig(name="middle_actuator", unit="m", kind="actuator", range=(-0.15, 0.15),
                      description="middle actuator position"),
        ChannelConfig(name="rear_actuator", unit="m", kind="actuator", range=(-0.15, 0.15),
                      description="rear actuator position"),
        ChannelConfig(name="middle_accel", unit="m/s^2", kind="accel", range=(-500.0, 500.0),
                      description="middle axle vertical acceleration"),
        ChannelConfig(name="rear_accel", unit="m/s^2", kind="accel", range=(-500.0, 500.0),
                      description="rear axle vertical acceleration"),
    ]


def _default_actuators() -> list[ActuatorConfig]:
    return [
        ActuatorConfig(name="middle", drive_channel="middle_drive",
                       position_channel="middle_actuator", force_channel="middle_load"),
        ActuatorConfig(name="rear", drive_channel="rear_drive",
                       position_channel="rear_actuator", force_channel="rear_load"),
    ]


class RigConfig(_Model):
    """The whole rig: channels, actuators, driver, vehicle and procedures."""

    name: str = Field("sim-rig", min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = "simulated two-post rig with the paper's tanker trailer"
    sample_rate_hz: float = Field(1000.0, ge=100.0, le=2048.0)
    channels: list[ChannelConfig] = Field(default_factory=_default_channels)
    actuators: list[ActuatorConfig] = Field(default_factory=_default_actuators)
    driver: DriverConfig = Field(default_factory=DriverConfig)
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    safety: SafetyConfig = Field(default_factory=SafetyConfig)
    iteration: IterationConfig = Field(default_factory=IterationConfig)
    monitoring: MonitoringConfig = Field(default_factory=MonitoringConfig)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)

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
        for a in self.actuators:
            for what in ("position_channel", "force_channel"):
                ch = getattr(a, what)
                if ch not in names:
                    raise ValueError(
                        f"actuator {a.name!r}: {what} {ch!r} is not a configured channel "
                        f"({', '.join(names)})"
                    )
            if a.drive_channel in names:
                raise ValueError(
                    f"actuator {a.name!r}: drive channel {a.drive_channel!r} clashes with a "
                    f"measured channel"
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


# --------------------------------------------------------------------------- errors


def format_validation_error(exc: ValidationError, source: str) -> str:
    """Render a pydantic error as lines ``source: field.path: message (got value)``."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        msg = err["msg"].removeprefix("Value error, ")
        got = err.get("input")
        shown = "" if isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"{source}: {loc}: {msg}{shown}")
    return "\n".join(lines)


def read_toml(path: Path, *, what: str = "configuration file") -> dict[str, Any]:
    """Parse a TOML file; every failure is a :class:`ConfigError` naming the file.

    Parameters
    ----------
    path : Path
        The file.
    what : str
        What the file is, for the not-found message (``"modal-test file"``).
    """
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text file: {exc}") from None
    except OSError as exc:  # permissions, a broken mount: still the operator's input
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None


def load_vehicle_config(path: str | os.PathLike[str]) -> VehicleConfig:
    """Read a vehicle TOML file (the table may be top level or ``[vehicle]``).

    Raises
    ------
    ConfigError
        Naming the file, the field, the value and what is allowed.
    """
    p = Path(path)
    data = read_toml(p)
    if set(data) == {"vehicle"} and isinstance(data["vehicle"], dict):
        data = data["vehicle"]
    data.setdefault("name", p.stem)
    try:
        return VehicleConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, str(p))) from None


def _parse_env_value(raw: str) -> Any:
    # TOML's value grammar gives numbers, booleans, arrays and quoted strings;
    # anything else is a bare string.
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _set_path(data: dict[str, Any], path: list[str], value: Any, source: str) -> None:
    node = data
    for key in path[:-1]:
        nxt = node.setdefault(key, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"{source}: {'.'.join(path)}: {key!r} is not a table")
        node = nxt
    node[path[-1]] = value


def _env_overrides(env: Mapping[str, str]) -> list[tuple[str, list[str], Any]]:
    out = []
    for key, raw in sorted(env.items()):
        if not key.startswith(ENV_PREFIX) or key == ENV_CONFIG_FILE:
            continue
        path = [p.lower() for p in key[len(ENV_PREFIX):].split("__") if p]
        if path:
            out.append((f"environment variable {key}", path, _parse_env_value(raw)))
    return out


def load_rig_config(
    path: str | os.PathLike[str] | None = None,
    *,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> RigConfig:
    """Load the rig configuration.

    Parameters
    ----------
    path : path-like, optional
        A rig TOML file. Default: ``$RIGCTL_CONFIG`` if set, else the built-in
        defaults (the simulated rig). ``vehicle = "file.toml"`` in the file is
        read relative to the rig file; an inline ``[vehicle]`` table works too.
    env : mapping, optional
        Environment to read ``RIGCTL_*`` overrides from (default ``os.environ``).
    overrides : mapping, optional
        CLI flags as ``{"dotted.field.path": value}``; these win over all else.

    Raises
    ------
    ConfigError
        For a missing or malformed file, or any value the models reject; the
        message names the source, the field path, the value and what is allowed.
    """
    env = os.environ if env is None else env
    if path is None and env.get(ENV_CONFIG_FILE):
        path = env[ENV_CONFIG_FILE]
    data: dict[str, Any] = {}
    source = "built-in defaults"
    base = Path.cwd()
    if path is not None:
        p = Path(path)
        data = read_toml(p)
        source = str(p)
        base = p.resolve().parent
    vehicle = data.get("vehicle")
    if isinstance(vehicle, str):
        vpath = Path(vehicle)
        if not vpath.is_absolute():
            vpath = base / vpath
        data["vehicle"] = load_vehicle_config(vpath).model_dump()
    try:
        RigConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from None

    layered: list[tuple[str, list[str], Any]] = _env_overrides(env)
    for dotted, value in (overrides or {}).items():
        layered.append((f"command-line option for {dotted}", dotted.split("."), value))
    for src, keys, value in layered:
        if keys == ["vehicle"] and isinstance(value, str):
            # A vehicle file named on the command line or in the environment is
            # read relative to the working directory, like any path argument.
            value = load_vehicle_config(Path(value).expanduser()).model_dump()
        _set_path(data, keys, value, src)
        try:
            RigConfig.model_validate(data)
        except ValidationError as exc:
            raise ConfigError(format_validation_error(exc, src)) from None
    return RigConfig.model_validate(data)
