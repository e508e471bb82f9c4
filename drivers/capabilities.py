"""What a driver can do beyond exchanging frames, declared by the driver.

The runtime (drive loop, play, identify, iterate, the session files) asks a
driver's :class:`Capabilities` and nothing else: it never guesses from the
driver's name or looks for methods (after python-can, whose bus declares its
optional hooks in the base class with safe defaults). Every capability is
off unless the driver declares it, so a driver that declares nothing is
treated as real hardware: paced by the wall clock, never rewound, no state
saved. Re-exported by :mod:`drivers.base` and :mod:`drivers`.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from rigctl.errors import DriverError

__all__ = ["CAPABILITY_METHODS", "Capabilities", "check_declaration"]

#: The methods a driver must implement for each capability it declares.
CAPABILITY_METHODS: dict[str, tuple[str, ...]] = {
    "rewind": ("exchange_block_speculative", "rewind"),
    "state_snapshot": ("snapshot_state", "restore_state"),
}


@dataclass(frozen=True)
class Capabilities:
    """The optional abilities of a driver; all False by default (real hardware).

    Declare them as a class attribute (``capabilities = Capabilities(...)``)
    or, when they depend on the settings, set ``self.capabilities`` in
    ``__init__`` (before any I/O).

    Attributes
    ----------
    virtual_time : bool
        The rig advances only when exchanged (a simulation): a loop may run it
        as fast as it likes, and ``rigctl play --virtual`` is allowed. Never
        for anything that moves on the wall clock, however it is connected: a
        loop that does not sleep would play the drive faster than real time.
    rewind : bool
        :meth:`~drivers.base.RigDriver.exchange_block_speculative` and
        :meth:`~drivers.base.RigDriver.rewind` are implemented: in virtual time
        the loop exchanges blocks of cycles ahead and takes them back when a
        cycle needs the per-cycle path (a trip, an abort).
    hardware_timed : bool
        The driver's own clock paces :meth:`~drivers.base.RigDriver.exchange`
        (it blocks until the hardware's next sample): the loop must not sleep
        between cycles. Contradicts ``virtual_time``.
    state_snapshot : bool
        :meth:`~drivers.base.RigDriver.snapshot_state` and
        :meth:`~drivers.base.RigDriver.restore_state` are implemented: an
        iteration session saves the rig's state after each play and a resumed
        session continues from exactly that state.
    process_bound : bool
        The driver reaches its rig only from the process that made it
        (python-can's in-process ``virtual`` bus, an emulator living in the
        same process): the loop cannot move to a real-time process of its
        own (:mod:`rigctl.runtime.rtprocess`) and plays in the caller's.
    """

    virtual_time: bool = False
    rewind: bool = False
    hardware_timed: bool = False
    state_snapshot: bool = False
    process_bound: bool = False

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, bool):
                raise TypeError(f"Capabilities.{f.name} must be True or False, got {value!r}")

    def to_dict(self) -> dict[str, bool]:
        """``{name: bool}`` of every capability (for descriptions and JSON)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def declared(self) -> tuple[str, ...]:
        """Names of the capabilities that are on."""
        return tuple(name for name, on in self.to_dict().items() if on)


def check_declaration(cls: type, caps: object, name: str, base: type) -> Capabilities:
    """Check that ``caps`` is a sound declaration for the driver class ``cls``.

    Parameters
    ----------
    cls : type
        The driver class (its methods are checked, not an instance's).
    caps : object
        What the driver declares.
    name : str
        The driver's name, for the message.
    base : type
        The driver base class whose default methods a declared capability
        must override (:class:`drivers.base.RigDriver`; passed in so that this
        module does not depend on the base class that re-exports it).

    Returns
    -------
    Capabilities
        ``caps``, checked.

    Raises
    ------
    DriverError
        ``caps`` is not a :class:`Capabilities`, declares ``virtual_time``
        with ``hardware_timed``, or declares ``rewind`` / ``state_snapshot``
        without overriding the base class's methods for it.
    """
    if not isinstance(caps, Capabilities):
        raise DriverError(
            f"driver {name!r}: capabilities must be a drivers.base.Capabilities, got "
            f"{type(caps).__name__} {caps!r}"
        )
    if caps.virtual_time and caps.hardware_timed:
        raise DriverError(
            f"driver {name!r} declares both virtual_time (the rig advances only when "
            f"exchanged) and hardware_timed (its own clock paces the exchange): a rig is one "
            f"or the other"
        )
    for capability, methods in CAPABILITY_METHODS.items():
        if not getattr(caps, capability):
            continue
        missing = [
            m
            for m in methods
            if not callable(getattr(cls, m, None)) or getattr(cls, m) is getattr(base, m)
        ]
        if missing:
            raise DriverError(
                f"driver {name!r} declares the {capability!r} capability but does not "
                f"implement {', '.join(m + '()' for m in missing)}"
            )
    return caps
