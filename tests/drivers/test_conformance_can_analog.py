"""The driver conformance suite (drivers/testing.py) for the CAN
driver (with the rig emulator on a ``virtual`` bus) and the analog driver
(on the simulated DAQ)."""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator

import pytest

from drivers.base import RigDriver, Status
from drivers.testing import Backend, DriverConformance
from rigctl.config import load_rig_config


def make_can_backend() -> Backend:
    """CanDriver against a lock-step CanRigEmulator (default plant settings)."""
    from drivers.can import CanDriver
    from drivers.can.emulator import CanRigEmulator

    rig = load_rig_config(env={}, overrides={"driver.name": "can"})
    channel = f"conformance-{uuid.uuid4().hex[:8]}"
    emu = CanRigEmulator(rig, {"channel": channel}).start()

    def via_emulator(expected: Status, action: Callable[[], None]):
        def _inject(driver: RigDriver) -> Status:
            emu.plant.clear_faults()
            action()
            return expected

        return _inject

    return Backend(
        name="can",
        # A lock-step rig always answers: a long wait keeps the pairing exact
        # through scheduler stalls (a silent rig still shows within the timeout).
        driver=CanDriver(rig, {"channel": channel, "rx_timeout_s": 0.2}),
        faults={
            "dropout": via_emulator(
                Status.SENSOR_FAULT, lambda: emu.inject_fault("dropout", "middle_load")
            ),
            "pressure_drop": via_emulator(
                Status.PRESSURE_LOW, lambda: emu.inject_fault("pressure_drop", "rear")
            ),
            "stall": via_emulator(
                Status.ACTUATOR_FAULT, lambda: emu.inject_fault("stall", "middle", flagged=True)
            ),
            "lost_frame": via_emulator(
                Status.SEQUENCE_ERROR, lambda: emu.drop_frames("RigFeedback1")
            ),
            # Last: a silent rig latches "controller heartbeat lost" on its side.
            "comm_loss": via_emulator(
                Status.COMM_LOST, lambda: emu.inject_fault("comm_loss", duration_s=0.5)
            ),
        },
        teardown=emu.close,
    )


def make_analog_backend() -> Backend:
    """AnalogDriver on the simulated DAQ (default plant settings, 16-bit converters)."""
    from drivers.analog import AnalogDriver

    rig = load_rig_config(env={}, overrides={"driver.name": "analog"})

    def via_plant(kind: str, channel: str | None, expected: Status, **params: object):
        def _inject(driver: RigDriver) -> Status:
            driver.backend.plant.inject_fault(kind, channel, **params)  # type: ignore[attr-defined]
            return expected

        return _inject

    return Backend(
        name="analog",
        driver=AnalogDriver(rig),
        faults={
            # A broken sensor wire reads at the rail: saturated, out of range.
            "broken_wire": via_plant("nan", "rear_lvdt", Status.OUT_OF_RANGE),
            "dropout": via_plant("dropout", "middle_load", Status.SENSOR_FAULT),
            "pressure_drop": via_plant("pressure_drop", "rear", Status.PRESSURE_LOW),
            "stall": via_plant("stall", "middle", Status.ACTUATOR_FAULT, flagged=True),
        },
    )


BACKEND_FACTORIES: dict[str, Callable[[], Backend]] = {
    "can": make_can_backend,
    "analog": make_analog_backend,
}


class TestCanAnalogConformance(DriverConformance):
    @pytest.fixture(params=sorted(BACKEND_FACTORIES))
    def backend(self, request: pytest.FixtureRequest) -> Iterator[Backend]:
        b = BACKEND_FACTORIES[request.param]()
        yield b
        b.close()
