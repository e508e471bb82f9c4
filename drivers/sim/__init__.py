"""The simulated rig, registered as driver ``"sim"``: the physics
(:class:`SimulatedRig`, :mod:`drivers.sim.plant`) behind the driver
interface (:class:`SimDriver`, :mod:`drivers.sim.driver`). Used by CI, by a
fresh install, and reused by the CAN emulator and the simulated DAQ."""

from drivers.sim.driver import SimDriver
from drivers.sim.plant import SimulatedRig
from drivers.sim.settings import FAULT_KINDS, SimSettings

__all__ = ["FAULT_KINDS", "SimDriver", "SimSettings", "SimulatedRig"]
