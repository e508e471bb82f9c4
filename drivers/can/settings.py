"""Settings of the CAN driver and emulator (``[driver.settings]`` of the rig
file) and the opening of a python-can bus from them.

The bus is whatever python-can interface the settings name: ``virtual`` in
tests, ``socketcan``, ``pcan``, ``kvaser``, ``vector`` ... on hardware, with
no code change. Extra keyword arguments for the interface go in
``bus_options``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import can
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rigctl.config import CONFIG_DIR, format_validation_error
from rigctl.errors import ConfigError, DriverDependencyError, DriverError

__all__ = ["DEFAULT_DBC", "CanSettings", "open_bus", "parse_can_settings"]

#: The rig's DBC, shipped inside the package (so a wheel has it too): the
#: layout that ``config/can/PROTOCOL.md`` documents.
DEFAULT_DBC = Path(__file__).with_name("rig.dbc")


class CanSettings(BaseModel):
    """``[driver.settings]`` of a CAN rig.

    Times are in seconds. ``dbc`` defaults to the DBC shipped with the driver
    (:data:`DEFAULT_DBC`); a relative path is resolved against the
    configuration folder of a source checkout (``rigctl.config.CONFIG_DIR``).
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    interface: str = Field("virtual", min_length=1, description="python-can interface name")
    channel: str | int = Field("rigctl", description="bus channel (can0, a virtual bus name...)")
    bitrate: int | None = Field(
        1_000_000, gt=0, le=20_000_000, description="nominal bit rate (bit/s)"
    )
    bus_options: dict[str, Any] = Field(default_factory=dict, description="extra can.Bus kwargs")
    dbc: str | None = Field(
        None, min_length=1, description="DBC file of the rig's layout (default: the shipped one)"
    )
    heartbeat_period_s: float = Field(
        0.01, gt=0, le=10.0, description="ControllerHeartbeat period (s)"
    )
    heartbeat_timeout_s: float | None = Field(
        None, gt=0, le=10.0, description="rig silence that counts as COMM_LOST (default: safety's)"
    )
    connect_timeout_s: float = Field(
        1.0,
        ge=0,
        le=60.0,
        description="wait for the rig's heartbeat on configure and reset (0: no wait)",
    )
    rx_timeout_s: float | None = Field(
        None,
        gt=0,
        le=10.0,
        description="wait for the response to a setpoint (default: 2 periods, >= 5 ms)",
    )
    send_timeout_s: float = Field(0.005, ge=0, le=10.0, description="bus send timeout (s)")
    rig_clock: bool = Field(
        False,
        description="the rig samples on its own clock and paces the exchange (the drive "
        "loop then does not sleep: the driver is hardware-timed)",
    )
    emulator: dict[str, Any] = Field(
        default_factory=dict,
        description="settings of the emulator's simulated plant (seed, nonlinear, noise, faults)",
    )

    def dbc_path(self) -> Path:
        """The DBC file: the shipped one by default, relative paths resolved
        against the config folder."""
        if self.dbc is None:
            return DEFAULT_DBC
        p = Path(self.dbc).expanduser()
        return p if p.is_absolute() else CONFIG_DIR / p


def parse_can_settings(settings: dict[str, Any], source: str = "driver.settings") -> CanSettings:
    """Validate settings; a bad one raises :class:`ConfigError` naming the field."""
    try:
        return CanSettings.model_validate(settings)
    except ValidationError as exc:
        raise ConfigError(
            format_validation_error(exc, f"{source} (can driver)", model=CanSettings)
        ) from None


def open_bus(settings: CanSettings) -> can.BusABC:
    """Open the python-can bus the settings describe.

    Raises
    ------
    DriverDependencyError
        The interface's own package (for example ``python-can[pcan]``) is missing.
    DriverError
        The interface refuses to open (no such device, no permission ...).
    """
    kwargs = dict(settings.bus_options)
    if settings.bitrate is not None:
        kwargs.setdefault("bitrate", settings.bitrate)
    try:
        return can.Bus(interface=settings.interface, channel=settings.channel, **kwargs)
    except ImportError as exc:
        raise DriverDependencyError(
            f"driver 'can' (module drivers.can) cannot use interface {settings.interface!r}: {exc}"
        ) from exc
    except (can.CanError, OSError, ValueError, TypeError, NotImplementedError) as exc:
        raise DriverError(
            f"can: cannot open interface {settings.interface!r} channel {settings.channel!r}: {exc}"
        ) from exc
