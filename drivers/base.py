"""The hardware abstraction: the driver base class, its lifecycle, and the
registry of drivers.

A driver is the only thing in rigctl that touches the rig. Its lifecycle
states have physical meaning (after ros2_control):

``UNCONFIGURED``
    No I/O open. Nothing is read, nothing moves.
``INACTIVE``
    I/O open; sensors are read every cycle; the actuators are **held** where
    they are (setpoints are ignored).
``ACTIVE``
    Setpoints are honoured.
``FAULT``
    Something failed; the driver holds the actuators (or the hardware's own
    interlock does) and reports why in :attr:`RigDriver.fault_reason`.

Each transition has one hook (``_on_configure``, ``_on_activate``,
``_on_deactivate``, ``_on_cleanup``, ``_on_error``, ``_on_reset``) that a
backend may override. The real-time operation :meth:`RigDriver.exchange`
is a template method (after python-can's ``recv``/``_recv_internal``): it
checks the state, calls the backend's ``_exchange`` and turns any exception
into a FAULT status; nothing is raised through the real-time cycle.

Beyond the exchange a driver declares what it can do in
:attr:`RigDriver.capabilities` (:class:`Capabilities`: virtual time,
rewinding speculative blocks, hardware-timed I/O, state save/restore); the
optional methods behind them have safe defaults here, and the runtime uses
only what is declared, never the driver's name.

Backends are found by name in :data:`BUILTIN_DRIVERS`, in the entry-point
group ``rigctl.drivers``, or by an import path ``package.module:Class``.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Mapping
from importlib import metadata
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from drivers.capabilities import Capabilities, check_declaration
from drivers.frames import Frame, State, Status
from rigctl.errors import (
    CapabilityError,
    DriverDependencyError,
    DriverError,
    DriverNotFoundError,
    DriverStateError,
)

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.signals import Channel

__all__ = [
    "BUILTIN_DRIVERS",
    "ENTRY_POINT_GROUP",
    "Capabilities",
    "Frame",
    "RigDriver",
    "State",
    "Status",
    "create_driver",
    "load_driver_class",
]

ENTRY_POINT_GROUP = "rigctl.drivers"

#: Built-in drivers: name -> "module:Class", imported lazily so that a missing
#: optional dependency of one backend never breaks another.
BUILTIN_DRIVERS: dict[str, str] = {
    "sim": "drivers.sim:SimDriver",
    "can": "drivers.can:CanDriver",
    "analog": "drivers.analog:AnalogDriver",
}


class RigDriver:
    """Base class of every driver.

    Parameters
    ----------
    rig : RigConfig
        The rig: channels (measured, in this order in every frame), actuators
        (setpoints in this order), sample rate.
    settings : mapping, optional
        Backend settings (``[driver.settings]`` of the rig file); default
        ``rig.driver.settings``.

    Notes
    -----
    A backend implements ``_exchange`` and whichever lifecycle hooks it
    needs; it may also override ``exchange_block`` when its hardware is
    clocked in blocks. Backends must not raise from ``_exchange`` for
    conditions the loop can act on; they set status bits instead. An
    exception escaping ``_exchange`` is still caught and becomes a FAULT.

    A backend declares its :attr:`capabilities`; declaring ``rewind`` or
    ``state_snapshot`` needs the methods behind it (checked when the class
    is defined and again on :meth:`configure`, raising :class:`DriverError`).
    """

    #: Name used in the registry and in messages (a subclass that sets none
    #: is known by its class name).
    driver_name: ClassVar[str] = "base"
    #: What the driver can do (see :class:`Capabilities`); nothing by default.
    #: A backend whose abilities depend on its settings sets
    #: ``self.capabilities`` in ``__init__``.
    capabilities: Capabilities = Capabilities()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "driver_name" not in cls.__dict__ and cls.driver_name == RigDriver.driver_name:
            cls.driver_name = cls.__name__
        check_declaration(cls, cls.capabilities, cls.driver_name, RigDriver)

    def __init__(self, rig: RigConfig, settings: Mapping[str, Any] | None = None) -> None:
        self.rig = rig
        self.settings: dict[str, Any] = dict(rig.driver.settings if settings is None else settings)
        self.channels: tuple[Channel, ...] = tuple(rig.measured_channels())
        self.actuator_names: tuple[str, ...] = tuple(a.name for a in rig.actuators)
        self.sample_rate = float(rig.sample_rate_hz)
        self.period_s = 1.0 / self.sample_rate
        self.state = State.UNCONFIGURED
        self.fault_reason = ""
        self.frame = Frame(len(self.channels))
        self._closed = False

    # -- description ---------------------------------------------------------------

    def describe(self) -> dict[str, Any]:
        """Description of the driver and its channels (the same channel
        descriptions the recording and monitoring use)."""
        return {
            "driver": self.driver_name,
            "capabilities": self.capabilities.to_dict(),
            "sample_rate_hz": self.sample_rate,
            "channels": [c.to_dict() for c in self.channels],
            "actuators": list(self.actuator_names),
        }

    def channel_index(self, name: str) -> int:
        for i, c in enumerate(self.channels):
            if c.name == name:
                return i
        raise DriverError(f"driver {self.driver_name!r} has no channel {name!r}")

    # -- lifecycle -----------------------------------------------------------------

    def _transition(self, allowed: tuple[State, ...], target: State, hook: str) -> None:
        if self.state not in allowed:
            raise DriverStateError(
                f"{self.driver_name}: cannot go to {target.name} from {self.state.name} "
                f"(allowed from {', '.join(s.name for s in allowed)})"
            )
        try:
            getattr(self, hook)()
        except DriverError:
            raise
        except Exception as exc:  # a backend failure during set-up is a driver error
            self._enter_fault(f"{hook[4:]} failed: {exc}")
            raise DriverError(f"{self.driver_name}: {hook[4:]} failed: {exc}") from exc
        self.state = target

    def check_capabilities(self) -> Capabilities:
        """This driver's :attr:`capabilities`, checked against its methods.

        Raises
        ------
        DriverError
            An unsound declaration (see :func:`drivers.capabilities.check_declaration`).
        """
        return check_declaration(type(self), self.capabilities, self.driver_name, RigDriver)

    def configure(self) -> None:
        """UNCONFIGURED -> INACTIVE: open I/O, start reading sensors.

        Raises
        ------
        DriverError
            The I/O could not be opened, or the driver's capabilities are
            unsound (checked before any I/O).
        """
        if self.state is State.UNCONFIGURED:
            self.check_capabilities()
        self._closed = False
        self._transition((State.UNCONFIGURED,), State.INACTIVE, "_on_configure")

    def activate(self) -> None:
        """INACTIVE -> ACTIVE: setpoints are honoured from the next exchange.

        The caller (the safety supervisor) must send setpoints that start at
        the actuators' current positions: activation never moves anything by
        itself.
        """
        self._transition((State.INACTIVE,), State.ACTIVE, "_on_activate")

    def deactivate(self) -> None:
        """ACTIVE -> INACTIVE: hold the actuators where they are."""
        self._transition((State.ACTIVE,), State.INACTIVE, "_on_deactivate")

    def cleanup(self) -> None:
        """INACTIVE -> UNCONFIGURED: close I/O."""
        self._transition((State.INACTIVE,), State.UNCONFIGURED, "_on_cleanup")

    def reset(self) -> None:
        """FAULT -> INACTIVE, when the backend agrees that the fault has cleared.

        Raises
        ------
        DriverStateError
            When not in FAULT, or when ``_on_reset`` refuses.
        """
        self._transition((State.FAULT,), State.INACTIVE, "_on_reset")
        self.fault_reason = ""

    def fault(self, reason: str) -> None:
        """Enter FAULT from any state (called by the supervisor or a backend)."""
        self._enter_fault(reason)

    def _enter_fault(self, reason: str) -> None:
        if self.state is not State.FAULT:
            self.fault_reason = reason
            self.state = State.FAULT
            try:
                self._on_error(reason)
            except Exception as exc:  # the error hook must not mask the fault
                self.fault_reason = f"{reason}; error hook failed: {exc}"

    def close(self) -> None:
        """Close all I/O from any state. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.state is State.ACTIVE:
                self._on_deactivate()
            if self.state is not State.UNCONFIGURED:
                self._on_cleanup()
        finally:
            self._on_close()
            self.state = State.UNCONFIGURED

    def __enter__(self) -> RigDriver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True) and getattr(self, "state", None) not in (
            None,
            State.UNCONFIGURED,
        ):
            warnings.warn(
                f"driver {self.driver_name!r} was not closed", ResourceWarning, stacklevel=1
            )

    # -- hooks (backends override what they need) -----------------------------------

    def _on_configure(self) -> None:
        """Open I/O. Called once on UNCONFIGURED -> INACTIVE."""

    def _on_activate(self) -> None:
        """Start honouring setpoints. Called on INACTIVE -> ACTIVE."""

    def _on_deactivate(self) -> None:
        """Hold the actuators. Called on ACTIVE -> INACTIVE and by close()."""

    def _on_cleanup(self) -> None:
        """Close I/O. Called on INACTIVE -> UNCONFIGURED and by close()."""

    def _on_error(self, reason: str) -> None:
        """Make the hardware safe after a fault. Called on entry to FAULT."""

    def _on_reset(self) -> None:
        """Clear a fault; raise DriverStateError to refuse. Called on FAULT -> INACTIVE."""

    def _on_close(self) -> None:
        """Release everything (always called once by close())."""

    # -- real time -----------------------------------------------------------------

    def exchange(self, setpoints: np.ndarray) -> Frame:
        """Send one setpoint per actuator (m) and return one frame of measurements.

        Called in the real-time loop, once per cycle. Returns the driver's own
        :class:`Frame` (overwritten by the next call: copy what you keep).
        Never raises for a backend failure: the driver goes to FAULT and the
        frame's status carries ``Status.FAULT``.

        Parameters
        ----------
        setpoints : numpy.ndarray, shape (n_actuators,)
            Actuator position commands (m), in the order of the rig's
            actuators. Ignored unless the driver is ACTIVE.
        """
        frame = self.frame
        state = self.state
        if state is State.UNCONFIGURED:
            frame.values[:] = np.nan
            frame.status = Status.FAULT
            return frame
        try:
            status = self._exchange(setpoints, frame, state is State.ACTIVE)
        except Exception as exc:
            self._enter_fault(f"exchange failed: {type(exc).__name__}: {exc}")
            frame.status = Status.FAULT
            return frame
        if self.state is State.FAULT:
            status |= Status.FAULT
        elif self.state is not State.ACTIVE:
            status |= Status.HELD
        frame.status = status
        return frame

    def exchange_block(
        self, setpoints: np.ndarray, values: np.ndarray, timestamps: np.ndarray
    ) -> Status:
        """Exchange ``n`` cycles at once (hardware-timed backends).

        Parameters
        ----------
        setpoints : numpy.ndarray, shape (n, n_actuators)
            Setpoints (m) for ``n`` consecutive cycles.
        values : numpy.ndarray, shape (n, n_channels)
            Filled with the measurements.
        timestamps : numpy.ndarray, shape (n,)
            Filled with the time of each frame (s).

        Returns
        -------
        Status
            The OR of the status of every frame in the block.
        """
        total = Status.OK
        for i in range(setpoints.shape[0]):
            frame = self.exchange(setpoints[i])
            values[i] = frame.values
            timestamps[i] = frame.timestamp
            total |= frame.status
        return total

    def _exchange(self, setpoints: np.ndarray, frame: Frame, active: bool) -> Status:
        """Backend hook: honour ``setpoints`` if ``active`` (else hold), fill
        ``frame.values`` and ``frame.timestamp``, return the status bits."""
        raise NotImplementedError(f"driver {self.driver_name!r} does not implement _exchange")

    # -- optional hooks (declared in capabilities) ---------------------------------

    def _lacks(self, capability: str, what: str) -> CapabilityError:
        return CapabilityError(
            f"driver {self.driver_name!r} cannot {what}: it does not declare the "
            f"{capability!r} capability (drivers.base.Capabilities)"
        )

    def exchange_block_speculative(
        self,
        setpoints: np.ndarray,
        values: np.ndarray,
        timestamps: np.ndarray,
        statuses: np.ndarray,
    ) -> object | None:
        """Exchange ``n`` cycles that :meth:`rewind` can take back (``rewind``
        capability; virtual time only). Called in the drive loop.

        Parameters
        ----------
        setpoints : numpy.ndarray, shape (n, n_actuators)
            Setpoints (m), finite.
        values : numpy.ndarray, shape (n, n_channels)
            Filled with the readings, exactly as ``n`` calls of :meth:`exchange`
            would give them.
        timestamps : numpy.ndarray, shape (n,)
            Filled with the frame times (s).
        statuses : numpy.ndarray of int, shape (n,)
            Filled with each frame's status word.

        Returns
        -------
        object or None
            A snapshot to pass to :meth:`rewind`, or None when nothing was
            exchanged (the caller then takes the per-cycle path). The default
            exchanges nothing and returns None.
        """
        return None

    def rewind(self, snapshot: object) -> None:
        """Undo the cycles since :meth:`exchange_block_speculative` returned
        ``snapshot`` (``rewind`` capability).

        Raises
        ------
        CapabilityError
            The driver does not declare ``rewind`` (the default).
        """
        raise self._lacks("rewind", "rewind exchanged cycles")

    def snapshot_state(self) -> bytes:
        """The rig's whole internal state as bytes (``state_snapshot``
        capability), for an iteration session to save after each play.

        Raises
        ------
        CapabilityError
            The driver does not declare ``state_snapshot`` (the default).
        """
        raise self._lacks("state_snapshot", "save its state")

    def restore_state(self, state: bytes) -> None:
        """Put back a state from :meth:`snapshot_state` (``state_snapshot``
        capability; the driver configured).

        Raises
        ------
        CapabilityError
            The driver does not declare ``state_snapshot`` (the default).
        """
        raise self._lacks("state_snapshot", "restore a saved state")


# ------------------------------------------------------------------------ registry


def _import_target(target: str, name: str) -> type[RigDriver]:
    module_name, _, attr = target.partition(":")
    if not module_name or not attr:
        raise DriverNotFoundError(
            f"driver {name!r}: import path {target!r} must look like 'package.module:Class'"
        )
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        missing = exc.name or "?"
        if missing == module_name or module_name.startswith(missing + "."):
            raise DriverNotFoundError(f"driver {name!r}: module {module_name!r} not found") from exc
        raise DriverDependencyError(
            f"driver {name!r} (module {module_name!r}) needs the package {missing!r}, which is "
            f"not installed: {exc}"
        ) from exc
    except ImportError as exc:
        raise DriverDependencyError(
            f"driver {name!r} (module {module_name!r}) could not be imported: {exc}"
        ) from exc
    try:
        cls = getattr(module, attr)
    except AttributeError:
        raise DriverNotFoundError(
            f"driver {name!r}: module {module_name!r} has no attribute {attr!r}"
        ) from None
    if not (isinstance(cls, type) and issubclass(cls, RigDriver)):
        raise DriverNotFoundError(f"driver {name!r}: {target!r} is not a RigDriver subclass")
    return cls


def load_driver_class(name: str) -> type[RigDriver]:
    """Find a driver class by registry name, entry point or import path.

    Raises
    ------
    DriverNotFoundError
        No such driver (the message lists the known names).
    DriverDependencyError
        The driver exists but an optional dependency is missing.
    """
    if ":" in name:
        return _import_target(name, name)
    if name in BUILTIN_DRIVERS:
        return _import_target(BUILTIN_DRIVERS[name], name)
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == name:
            return _import_target(ep.value, name)
    known = sorted(
        {*BUILTIN_DRIVERS, *(ep.name for ep in metadata.entry_points(group=ENTRY_POINT_GROUP))}
    )
    raise DriverNotFoundError(
        f"no driver named {name!r}; known drivers: {', '.join(known)} "
        f"(or give an import path 'package.module:Class')"
    )


def create_driver(rig: RigConfig, **kwargs: Any) -> RigDriver:
    """Instantiate the driver named in ``rig.driver`` (UNCONFIGURED)."""
    cls = load_driver_class(rig.driver.name)
    return cls(rig, **kwargs)
