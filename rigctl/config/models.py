"""The pydantic models of a rig configuration: the rig, its channels and
actuators, the vehicle, safety, identification, iteration, monitoring and
recording. Every model forbids unknown keys and bounds every number."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from rigctl.errors import ConfigError

__all__ = [
    "CONFIG_DIR",
    "ENV_CONFIG_FILE",
    "ENV_PREFIX",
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


class _Model(BaseModel):
    # No NaN or infinity anywhere: every number of a rig is finite and bounded.
    model_config = ConfigDict(
        extra="forbid", validate_assignment=True, frozen=False, allow_inf_nan=False
    )


# Physical upper bounds. A value past one of these is a typo or a unit slip
# (1e308 s, mm for m), never a rig: refused here, before it overflows a ramp
# or asks for a 75 GiB buffer. Generous for a heavy-vehicle shaker rig.
#: Longest ramp in or out the configuration may imply (s).
MAX_RAMP_S = 600.0
#: Longest excitation or drive duration of a procedure (s).
MAX_DURATION_S = 3600.0
#: Highest frequency of any band (Hz): above the fastest rig's Nyquist rate.
MAX_BAND_HZ = 1000.0
#: Largest magnitude of a calibration coefficient or a sensor range value.
MAX_ENGINEERING_VALUE = 1e12


#: Most float64 values one recording of a procedure may hold (2 GiB).
MAX_RECORD_VALUES = 2**28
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


def _check_triple(name: str, unit: str, v: Any, lo: float, hi: float, *, lo_open: bool) -> None:
    for axle, x in zip(("front", "middle", "rear"), v, strict=True):
        ok = (lo < x if lo_open else lo <= x) and x <= hi
        if not ok:
            op = "<" if lo_open else "<="
            raise ValueError(f"{axle} {name} must be {lo:g} {op} value <= {hi:g} {unit}, got {x}")


# --------------------------------------------------------------------------- vehicle


class VehicleConfig(_Model):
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
        _check_triple("stiffness per unit mass", "N/(kg m)", v, 0.0, 1e4, lo_open=True)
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
            _check_triple(what, unit, v, 0.0, hi, lo_open=False)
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


class ChannelConfig(_Model):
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


class ActuatorConfig(_Model):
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


class DriverConfig(_Model):
    """Which driver runs the rig: a registered name (``sim``, ``can``,
    ``analog``, or an entry point of group ``rigctl.drivers``) or an import
    path ``package.module:Class``. ``settings`` are validated by the driver."""

    name: str = Field("sim", min_length=1)
    settings: dict[str, Any] = Field(default_factory=dict)


class SafetyConfig(_Model):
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


def _check_band(v: tuple[float, float]) -> tuple[float, float]:
    if not 0 <= v[0] < v[1] <= MAX_BAND_HZ:
        raise ValueError(
            f"band must be (low, high) Hz with 0 <= low < high <= {MAX_BAND_HZ:g}, got {list(v)}"
        )
    return v


class IdentifyConfig(_Model):
    """System identification excitation (``rigctl identify``)."""

    # Pink noise over 0.3-30 Hz at 0.7 mm RMS peaks near half of the default
    # actuators' velocity (1 m/s) and acceleration (60 m/s^2) limits.
    level_rms_m: float = Field(
        0.0007, gt=0, le=0.5, description="RMS displacement per actuator (m)"
    )
    band_hz: tuple[float, float] = Field((0.3, 30.0), description="excitation band (Hz)")
    duration_s: float = Field(120.0, gt=0, le=MAX_DURATION_S, description="excitation (s)")
    spectrum: Literal["white", "pink"] = "pink"
    signal: Literal["random", "periodic-random"] = "random"
    segment_s: float = Field(
        8.0, gt=0, le=600.0, description="FRF segment length (s): resolution 1/segment"
    )
    estimator: Literal["H1", "H2", "Hv"] = "H1"
    seed: int = Field(0, ge=0, le=2**63 - 1, description="random generator seed")

    @field_validator("band_hz")
    @classmethod
    def _band(cls, v: tuple[float, float]) -> tuple[float, float]:
        return _check_band(v)


class ZeroConfig(_Model):
    """Zeroing at rest before a session's first motion (:mod:`rigctl.runtime.zeroing`)."""

    duration_s: float = Field(
        2.0,
        ge=0,
        le=600,
        description="time the rig is held at rest while every LVDT and load "
        "channel is read (s); 0: no zeroing",
    )
    drift_limit: float = Field(
        1.0,
        gt=0,
        le=1e3,
        description="refuse when a channel's drift (mean of the last third "
        "minus the first) exceeds this many noise standard deviations",
    )


class IterationConfig(_Model):
    """Drive-file iteration (``rigctl iterate``)."""

    tolerance_pct: float = Field(3.0, gt=0, le=100.0, description="RMS error goal per channel (%)")
    max_iterations: int = Field(8, ge=1, le=100)
    gain: float = Field(1.0, gt=0, le=2.0)
    update: Literal["classic", "anderson", "newton"] = "newton"
    inverse: Literal["tikhonov", "tsvd"] = "tikhonov"
    regularisation: float = Field(1e-3, ge=0, le=1e3, description="Tikhonov parameter, relative")
    condition_limit: float = Field(
        1e3, gt=1, le=1e12, description="TSVD condition-number threshold"
    )
    band_hz: tuple[float, float] = Field((0.3, 40.0), description="correction band (Hz)")
    drive_limit_action: Literal["clip", "stop"] = "clip"
    initial_drive: Literal["auto", "frf", "model"] = "auto"
    fade_s: float = Field(
        1.0, ge=0, le=60.0, description="fade of every drive's first and last seconds to rest (s)"
    )
    liftoff_fraction: float = Field(
        0.05,
        ge=0,
        lt=1,
        description="a wheel whose load cell reads below this fraction of "
        "its mean is off its post; those samples are left out of the correction (0: off)",
    )
    model_steps: int = Field(
        2,
        ge=0,
        le=100,
        description="newton update: steps on the calibrated vehicle model "
        "before the Anderson step takes over",
    )
    error_band_hz: tuple[float, float] | None = Field(
        None, description="band of the judged RMS error (Hz), inside band_hz; default band_hz"
    )
    repeat_best: Literal["auto", "always", "never"] = Field(
        "auto",
        description="play the best drive once more at the end for the error budget's "
        "repeatability floor: auto = in virtual time only",
    )
    model_residual_limit_pct: float = Field(
        15.0,
        gt=0,
        le=1000,
        description="newton update: no model step when the calibration's "
        "fit residual exceeds this (%)",
    )
    model_disagreement_limit_pct: float = Field(
        150.0,
        gt=0,
        le=1e4,
        description="newton update: no model step when its predicted "
        "response change and the FRF's differ by more than this (% of the model's)",
    )
    zero: ZeroConfig = Field(default_factory=ZeroConfig)
    identify: IdentifyConfig = Field(default_factory=IdentifyConfig)

    @field_validator("band_hz")
    @classmethod
    def _band(cls, v: tuple[float, float]) -> tuple[float, float]:
        return _check_band(v)

    @model_validator(mode="after")
    def _error_band_inside_the_correction_band(self) -> IterationConfig:
        if self.error_band_hz is not None:
            lo, hi = self.error_band_hz
            b_lo, b_hi = self.band_hz
            if not 0 < lo < hi:
                raise ValueError(
                    f"error_band_hz must be (low, high) Hz with 0 < low < high, "
                    f"got {list(self.error_band_hz)}"
                )
            if lo < b_lo or hi > b_hi:
                raise ValueError(
                    f"error_band_hz {list(self.error_band_hz)} must lie inside the "
                    f"correction band band_hz {list(self.band_hz)}: no update "
                    f"corrects the error outside it"
                )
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
        None,
        description="mutual TLS: a listener requires client certificates, a connecting "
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
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"], max_length=32)
    connect: list[str] = Field(default_factory=list, max_length=32)
    multicast_scouting: bool = False
    key_prefix: str = Field("rigctl/{rig}", description="{rig} is replaced by the rig name")
    block_period_s: float = Field(
        0.02, ge=0.001, le=1.0, description="sample block publication period (s)"
    )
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
    queue_blocks: int = Field(
        256, ge=4, le=10_000, description="blocks the loop may queue before dropping"
    )


class ServiceConfig(_Model):
    """``rigctl serve``: the rig as a long-running service (docs/service.md)."""

    state_dir: str = Field(
        "rigctl-service",
        min_length=1,
        description="directory of the service's drives, recordings, sessions and log "
        "(relative to the working directory)",
    )
    lock_dir: str | None = Field(
        None,
        description="directory of the rig lock files (default $XDG_RUNTIME_DIR/rigctl, "
        "else <tmp>/rigctl-<uid>)",
    )
    lease_timeout_s: float = Field(
        3.0,
        ge=0.2,
        le=600.0,
        description="a lease not renewed for this long expires: a moving rig ramps to rest (s)",
    )
    access: list[str] = Field(
        default_factory=list,
        max_length=256,
        description="who may take the lease when authentication is configured: 'cert:<CN>' "
        "for a mutual-TLS client certificate, a user name for user/password logins",
    )
    hold_period_s: float = Field(
        0.01,
        ge=0.001,
        le=0.05,
        description="period of the supervised hold at rest between jobs (s)",
    )
    zero_frames: int = Field(
        500, ge=10, le=100_000, description="frames averaged by 'zero' at rest"
    )
    max_upload_bytes: int = Field(
        64 * 2**20, ge=1024, le=2**30, description="largest drives/put request (bytes)"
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


class RigConfig(_Model):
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
