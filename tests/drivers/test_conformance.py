"""The driver conformance suite (drivers/testing.py) run for every
built-in backend. Adding a backend is one factory function in
``BACKEND_FACTORIES``."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from drivers.base import RigDriver, Status
from drivers.testing import Backend, DriverConformance
from rigctl.config import load_rig_config


def make_sim_backend() -> Backend:
    """The simulated rig with its default (nonlinear, noisy) settings."""
    from drivers.sim import SimDriver

    rig = load_rig_config(env={})

    def inject(kind: str, channel: str | None, expected: Status, **params: object):
        def _inject(driver: RigDriver) -> Status:
            driver.inject_fault(kind, channel, **params)  # type: ignore[attr-defined]
            return expected

        return _inject

    return Backend(
        name="sim",
        driver=SimDriver(rig),
        faults={
            "dropout": inject("dropout", "middle_load", Status.SENSOR_FAULT),
            "comm_loss": inject("comm_loss", None, Status.COMM_LOST),
            "pressure_drop": inject("pressure_drop", "rear", Status.PRESSURE_LOW),
            "stall": inject("stall", "middle", Status.ACTUATOR_FAULT, flagged=True),
        },
    )


#: name -> factory returning a fresh Backend; engineers add theirs here.
BACKEND_FACTORIES: dict[str, Callable[[], Backend]] = {
    "sim": make_sim_backend,
}


class TestDriverConformance(DriverConformance):
    @pytest.fixture(params=sorted(BACKEND_FACTORIES))
    def backend(self, request: pytest.FixtureRequest) -> Iterator[Backend]:
        b = BACKEND_FACTORIES[request.param]()
        yield b
        b.close()


# -------------------------------------------------------------- the suite can fail


def _broken_sim(kind: str) -> Backend:
    """A sim driver with one deliberate defect, to show the suite catches it."""
    from drivers.sim import SimDriver

    class Broken(SimDriver):
        def _exchange(self, setpoints, frame, active):
            if kind == "inverted":
                return super()._exchange(-setpoints, frame, active)
            return super()._exchange(setpoints, frame, True)  # "never holds"

    return Backend(name=f"broken-{kind}", driver=Broken(load_rig_config(env={})))


@pytest.mark.parametrize(
    ("kind", "check", "match"),
    [
        ("inverted", "test_step_arrives_with_sign_and_scale", "position changed by -0.00"),
        ("inverted", "test_sine_arrives_with_sign_and_scale", "phase lag"),
        ("holds-never", "test_inactive_holds_actuators", "moved .* while INACTIVE"),
    ],
)
def test_suite_catches_defective_drivers(kind: str, check: str, match: str) -> None:
    backend = _broken_sim(kind)
    try:
        with pytest.raises(AssertionError, match=match):
            getattr(DriverConformance(), check)(backend)
    finally:
        backend.close()
