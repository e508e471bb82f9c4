"""What a driver exchanges with the loop: its lifecycle :class:`State`
(the meaning of each is in :mod:`drivers.base`), the :class:`Status` word
of every frame and the :class:`Frame` of measurements itself. Re-exported by
:mod:`drivers.base` and :mod:`drivers`."""

from __future__ import annotations

import enum

import numpy as np

__all__ = ["Frame", "State", "Status"]


class State(enum.Enum):
    """Lifecycle state of a driver (see :mod:`drivers.base`)."""

    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"


class Status(enum.IntFlag):
    """Health/status word returned with every frame of measurements.

    ``OK`` (0) means healthy. Any of the fault bits makes the supervisor trip;
    ``HELD`` only says that setpoints are not being honoured (the driver is
    not ACTIVE).
    """

    OK = 0
    FAULT = 1 << 0  #: the driver is in FAULT (see fault_reason)
    COMM_LOST = 1 << 1  #: heartbeat or frames from the rig missing
    SENSOR_FAULT = 1 << 2  #: the rig reports a sensor dropout or invalid reading
    ACTUATOR_FAULT = 1 << 3  #: actuator stalled, end-stop, valve fault
    PRESSURE_LOW = 1 << 4  #: hydraulic supply pressure below its minimum
    OUT_OF_RANGE = 1 << 5  #: a value outside its encodable or physical range
    SEQUENCE_ERROR = 1 << 6  #: missing or out-of-order frames (counters)
    HELD = 1 << 7  #: actuators held; setpoints ignored (not ACTIVE)

    @property
    def is_fault(self) -> bool:
        """True when any bit other than ``HELD`` is set."""
        return bool(self & ~Status.HELD)

    def describe(self) -> str:
        """Names of the set bits, e.g. ``"COMM_LOST|SEQUENCE_ERROR"``."""
        if self == Status.OK:
            return "OK"
        return "|".join(b.name for b in Status if b and b & self == b and b.name)


class Frame:
    """One frame of measurements, owned and reused by its driver.

    Attributes
    ----------
    values : numpy.ndarray, shape (n_channels,)
        Every configured channel, in the order of :attr:`RigDriver.channels`,
        in engineering units. NaN marks a reading the driver does not have.
    timestamp : float
        Time of the measurement on the driver's clock (s).
    status : Status
        Health word for this frame.
    """

    __slots__ = ("status", "timestamp", "values")

    def __init__(self, n_channels: int) -> None:
        self.values = np.full(n_channels, np.nan)
        self.timestamp = 0.0
        self.status = Status.OK
