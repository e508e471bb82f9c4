"""The exception hierarchy of rigctl.

Every error rigctl raises on purpose derives from :class:`RigctlError` and,
where a built-in exception describes the same situation, from that built-in
too, so callers may catch either (``except ValueError`` keeps working for a
bad configuration value). The CLI maps the classes to exit codes: errors of
bad input (:class:`InputError` and its children) exit 2; a run that trips or
misses its criteria exits 1.

The real-time drive loop never lets these escape a cycle: drivers report
faults as a status word (see :mod:`drivers.base`), and the supervisor turns
them into a trip.
"""

from __future__ import annotations

__all__ = [
    "CapabilityError",
    "ConfigError",
    "DriveJoinError",
    "DriveLimitError",
    "DriverDependencyError",
    "DriverError",
    "DriverNotFoundError",
    "DriverStateError",
    "FormatError",
    "InputError",
    "IterationError",
    "ModelError",
    "RealtimeProcessError",
    "RigctlError",
    "SafetyError",
    "SignalError",
]


class RigctlError(Exception):
    """Base class of every error rigctl raises on purpose."""


class InputError(RigctlError, ValueError):
    """Bad input from the operator: a file, a value, an option.

    The CLI prints the message without a traceback and exits 2.
    """


class ConfigError(InputError):
    """An invalid configuration file, environment override or CLI flag.

    Examples: ``sample_rate_hz = -5`` in ``rig.toml``; ``alpha + gamma != 1``
    in a vehicle file; ``RIGCTL_SAMPLE_RATE_HZ=fast``. The message names the
    file, the field path, the bad value and what is allowed.
    """


class FormatError(InputError):
    """A file that cannot be read as the format it claims to be.

    Examples: an RPC III file whose header has no ``CHANNELS`` key, an MCAP
    file cut off inside its header, a CSV row with a missing column. The
    message names the file and what is wrong.
    """

    def __init__(self, path: object, problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class SignalError(InputError):
    """A time history that is not valid: NaN samples, a non-positive sample
    rate, duplicate channel names, a channel that does not exist."""


class ModelError(InputError):
    """Vehicle-model parameters or arguments that make no physical sense:
    negative stiffness, ``alpha + gamma != 1``, zero speed."""


class DriveLimitError(InputError):
    """A drive refused before any motion because it violates an actuator
    limit (stroke, velocity, acceleration) or does not fit the rig.

    Attributes name the channel, the time (s) and the offending value.
    """

    def __init__(
        self,
        message: str,
        *,
        channel: str | None = None,
        time_s: float | None = None,
        value: float | None = None,
        limit: float | None = None,
    ) -> None:
        self.channel = channel
        self.time_s = time_s
        self.value = value
        self.limit = limit
        super().__init__(message)


class DriveJoinError(DriveLimitError):
    """A drive refused because an end of it is not at rest: the ramp in
    ends, and the ramp out starts, at rest, so joining them to a moving
    drive sample would exceed the acceleration limit (or, with the ``"ramp"``
    join policy, bringing that end to rest would leave the stroke).

    Attributes
    ----------
    end : str
        ``"start"`` or ``"end"``.
    velocity_m_s : float
        The drive's velocity at that end (m/s).
    """

    def __init__(self, message: str, *, end: str, velocity_m_s: float, **kw: object) -> None:
        self.end = end
        self.velocity_m_s = velocity_m_s
        super().__init__(message, **kw)  # type: ignore[arg-type]


class SafetyError(RigctlError, RuntimeError):
    """A safety condition that ended a run (a trip, an abort)."""


class RealtimeProcessError(SafetyError):
    """The real-time process (see :mod:`rigctl.runtime.rtprocess`) died, did
    not start or stopped answering: the run ended without the supervisor's
    ramp, and the rig is no longer commanded by rigctl."""


class IterationError(RigctlError, RuntimeError):
    """Drive iteration cannot go on (for example a diverging update that no
    gain reduction rescues)."""


class DriverError(RigctlError, RuntimeError):
    """A driver could not be set up or used (outside the real-time cycle)."""


class DriverNotFoundError(DriverError, ConfigError, LookupError):
    """No driver is registered under the requested name or import path.

    A configuration error (``driver.name`` names nothing): the CLI exits 2.
    """


class DriverDependencyError(DriverError, ConfigError, ImportError):
    """A driver's optional dependency is not installed.

    Example: ``driver = "analog"`` with ``backend = "nidaqmx"`` when the
    ``nidaqmx`` package is missing. The message names the driver, the module
    and the cause. A configuration error of this machine: the CLI exits 2.
    """


class DriverStateError(DriverError):
    """A lifecycle transition that is not allowed from the current state
    (for example ``activate()`` on an UNCONFIGURED driver)."""


class CapabilityError(InputError, DriverError):
    """A request the driver cannot honour because it does not declare the
    capability (see :class:`drivers.base.Capabilities`); raised before the
    driver is activated, so nothing has moved. The CLI exits 2.

    Examples: ``rigctl play --virtual`` on the CAN driver (its rig runs on the
    wall clock: a loop that does not sleep would play the drive faster than
    real time); ``rewind()`` on a driver that cannot take cycles back.
    """
