"""Drivers: the only layer of rigctl that touches the rig (see :mod:`drivers.base`)."""

from drivers.base import (
    BUILTIN_DRIVERS,
    ENTRY_POINT_GROUP,
    Capabilities,
    Frame,
    RigDriver,
    State,
    Status,
    create_driver,
    load_driver_class,
)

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
