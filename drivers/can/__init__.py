"""CAN driver of the rig: the DBC codec, the controller-side driver and a
rig-side emulator (see :mod:`drivers.can.driver`, :mod:`drivers.can.codec`,
:mod:`drivers.can.emulator`).

The emulator is not imported here: it needs the simulated rig, which the
driver itself does not.
"""

from drivers.can.codec import RigCanCodec
from drivers.can.driver import CanDriver
from drivers.can.settings import CanSettings, open_bus, parse_can_settings

__all__ = ["CanDriver", "CanSettings", "RigCanCodec", "open_bus", "parse_can_settings"]
