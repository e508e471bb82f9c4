"""Drivers as a lab would write them outside rigctl, loaded by the import path
``lab_rig:LabSimRig`` (``[driver] name`` in the rig file).

They wrap the simulated rig's physics (:class:`drivers.sim.plant.SimulatedRig`)
in a driver of their own: rigctl's core sees only their names and declared
capabilities, never that a simulation is underneath.

``LabSimRig``
    A lab's own simulation: declares ``virtual_time`` and ``state_snapshot``.
``LabRig``
    The same physics declaring nothing, as a hardware driver would: rigctl
    must pace it by the wall clock.

Every instance is recorded in :data:`INSTANCES` (with what was done to it) so
that a test can tell whether a driver it never holds was configured or moved.
"""

from __future__ import annotations

import pickle

from drivers.base import Capabilities, Frame, RigDriver, Status
from drivers.sim.plant import SimulatedRig

#: Every driver made, in order (tests clear it).
INSTANCES: list[LabSimRig] = []


class LabSimRig(RigDriver):
    driver_name = "lab-sim"
    capabilities = Capabilities(virtual_time=True, state_snapshot=True)

    def __init__(self, rig, settings=None):
        super().__init__(rig, settings)
        self.plant: SimulatedRig | None = None
        self.configured = self.activated = self.exchanges = self.restored = 0
        INSTANCES.append(self)

    def _on_configure(self):
        self.configured += 1
        self.plant = SimulatedRig(self.rig, self.settings)

    def _on_activate(self):
        self.activated += 1

    def _on_cleanup(self):
        self.plant = None

    def _on_close(self):
        self.plant = None

    def _exchange(self, setpoints, frame: Frame, active: bool) -> Status:
        self.exchanges += 1
        status, frame.timestamp = self.plant.exchange_one(setpoints, active, frame.values)
        return status

    def snapshot_state(self) -> bytes:
        return pickle.dumps(self.plant)

    def restore_state(self, state: bytes) -> None:
        self.plant = pickle.loads(state)
        self.restored += 1


class LabRig(LabSimRig):
    driver_name = "lab-rig"
    capabilities = Capabilities()
