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

The models are in :mod:`rigctl.config.models`, reading files and
environment overrides in :mod:`rigctl.config.loading`; both are
re-exported here.
"""

from rigctl.config.loading import (
    allowed_range,
    format_validation_error,
    load_rig_config,
    load_vehicle_config,
    read_toml,
)
from rigctl.config.models import (
    CONFIG_DIR,
    ENV_CONFIG_FILE,
    ENV_PREFIX,
    MAX_BAND_HZ,
    MAX_DURATION_S,
    MAX_ENGINEERING_VALUE,
    MAX_RAMP_S,
    MAX_RECORD_VALUES,
    ActuatorConfig,
    CalibrationConfig,
    ChannelConfig,
    DriverConfig,
    IdentifyConfig,
    IterationConfig,
    MonitoringConfig,
    RecordingConfig,
    RigConfig,
    SafetyConfig,
    ServiceConfig,
    TlsConfig,
    VehicleConfig,
)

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
    "allowed_range",
    "format_validation_error",
    "load_rig_config",
    "load_vehicle_config",
    "read_toml",
]
