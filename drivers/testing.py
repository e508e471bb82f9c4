"""One conformance suite for every rig driver (after python-can's back-to-back
tests): lifecycle, held/active behaviour, a step and a sine through each
actuator arriving at the sensors with the expected sign and scale, fault
reporting, clean close.

How to run it for a driver
--------------------------
The suite ships with the package (it needs pytest: ``pip install rigctl[test]``).
A driver of your own is checked by one test module that returns a
:class:`Backend` (an UNCONFIGURED driver plus how to inject a fault through
the backend's own means) and subclasses :class:`DriverConformance`::

    import pytest
    from drivers.testing import Backend, DriverConformance
    from drivers.base import Status

    def make_backend() -> Backend:
        rig = load_rig_config("my-rig.toml")
        driver = MyDriver(rig)
        return Backend(
            name="mine",
            driver=driver,
            faults={"pressure": lambda d: (d.my_pull_pressure(), Status.PRESSURE_LOW)[1]},
        )

    class TestMyDriverConformance(DriverConformance):
        @pytest.fixture
        def backend(self):
            b = make_backend()
            yield b
            b.close()

and runs pytest. rigctl's own drivers are checked the same way: one factory
function per backend in ``BACKEND_FACTORIES`` of
``tests/drivers/test_conformance.py``. Every test only uses the public
:class:`drivers.base.RigDriver` interface, exchanging one frame per cycle, the
way the drive loop does. What
the driver declares in its :class:`drivers.base.Capabilities` is checked too
(virtual time, rewind, hardware timing, state snapshots); a capability it does
not declare is skipped.

Expectations on the rig: actuators are position-controlled around their
``home_m``; a command of a few mm arrives at the actuator's
``position_channel`` within ``position_tolerance``; with ``check_vehicle``
the load cell under a raised post reads more and the deflection of its
suspension (an ``lvdt`` channel whose name contains the actuator's name)
reads less (compression): the sign conventions of ``docs/conventions.md``.
"""

from __future__ import annotations

import gc
import math
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import pytest

from drivers.base import RigDriver, State, Status
from rigctl.errors import DriverStateError

__all__ = ["Backend", "DriverConformance", "run_cycles"]

#: A fault injector: does something through the backend's own means (an
#: emulator fault, a DAQ wire pulled) and returns the status bits the driver
#: must then report.
FaultInjector = Callable[[RigDriver], Status]


@dataclass
class Backend:
    """A driver under test and what the suite needs to know about it.

    Attributes
    ----------
    name : str
        For messages.
    driver : RigDriver
        A fresh, UNCONFIGURED driver.
    faults : mapping of str to FaultInjector
        Faults to inject on a configured driver, each returning the bits expected
        (``Status.FAULT`` among them: the driver must also be in FAULT with a
        ``fault_reason``).
    fault_within_cycles : int
        Cycles within which an injected fault must show in the status.
    settle_s : float
        Time for a step to settle at the sensors (s).
    position_tolerance : float
        Relative error allowed on the commanded displacement at the position channel.
    step_m : float
        Step and sine amplitude (m); a few mm is safe on any rig.
    check_vehicle : bool
        Also check the load-cell and LVDT signs (needs a vehicle on the posts).
    teardown : callable, optional
        Called after the driver is closed (stop an emulator, a thread).
    """

    name: str
    driver: RigDriver
    faults: Mapping[str, FaultInjector] = field(default_factory=dict)
    fault_within_cycles: int = 50
    settle_s: float = 1.0
    position_tolerance: float = 0.05
    step_m: float = 0.004
    check_vehicle: bool = True
    teardown: Callable[[], None] | None = None

    def close(self) -> None:
        try:
            if self.driver is not None:
                self.driver.close()
        finally:
            if self.teardown is not None:
                self.teardown()


def run_cycles(driver: RigDriver, setpoints: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    """Exchange one frame per row of ``setpoints`` (n, n_actuators); return the
    readings (n, n_channels), timestamps (n,) and statuses."""
    n = setpoints.shape[0]
    values = np.empty((n, len(driver.channels)))
    times = np.empty(n)
    statuses = []
    for i in range(n):
        frame = driver.exchange(setpoints[i])
        values[i] = frame.values
        times[i] = frame.timestamp
        statuses.append(frame.status)
    return values, times, statuses


def _home(driver: RigDriver) -> np.ndarray:
    return np.array([driver.rig.actuator(a).home_m for a in driver.actuator_names])


def _smooth_step(n: int, rise: int, amplitude: float) -> np.ndarray:
    # raised-cosine edge: a step that no actuator's velocity limit notices
    x = np.ones(n) * amplitude
    edge = 0.5 * (1 - np.cos(np.pi * np.arange(rise) / rise))
    x[:rise] = amplitude * edge
    return x


class DriverConformance:
    """The suite; subclasses provide a ``backend`` fixture yielding a :class:`Backend`."""

    # -- lifecycle --------------------------------------------------------------------

    def test_lifecycle_transitions(self, backend: Backend) -> None:
        d = backend.driver
        assert d.state is State.UNCONFIGURED, d.state
        d.configure()
        assert d.state is State.INACTIVE, d.state
        d.activate()
        assert d.state is State.ACTIVE, d.state
        d.deactivate()
        assert d.state is State.INACTIVE, d.state
        d.cleanup()
        assert d.state is State.UNCONFIGURED, d.state
        d.configure()  # and again: a driver can be reconfigured after cleanup
        assert d.state is State.INACTIVE, d.state

    def test_illegal_transitions_raise(self, backend: Backend) -> None:
        d = backend.driver
        with pytest.raises(DriverStateError, match="cannot go to ACTIVE from UNCONFIGURED"):
            d.activate()
        with pytest.raises(DriverStateError, match="cannot go to UNCONFIGURED from UNCONFIGURED"):
            d.cleanup()
        d.configure()
        with pytest.raises(DriverStateError, match="cannot go to INACTIVE from INACTIVE"):
            d.configure()
        with pytest.raises(DriverStateError, match="cannot go to INACTIVE from INACTIVE"):
            d.deactivate()
        with pytest.raises(DriverStateError, match="cannot go to INACTIVE from INACTIVE"):
            d.reset()
        d.activate()
        with pytest.raises(DriverStateError, match="cannot go to UNCONFIGURED from ACTIVE"):
            d.cleanup()
        assert d.state is State.ACTIVE, d.state

    def test_unconfigured_exchange_reports_fault(self, backend: Backend) -> None:
        d = backend.driver
        frame = d.exchange(_home(d))
        assert Status.FAULT in frame.status, f"UNCONFIGURED exchange gave {frame.status!r}"
        assert np.all(np.isnan(frame.values)), "UNCONFIGURED readings must be NaN"

    def test_inactive_holds_actuators(self, backend: Backend) -> None:
        d = backend.driver
        d.configure()
        n = int(0.3 * d.sample_rate)
        sp = np.tile(_home(d) + backend.step_m, (n, 1))
        values, _, statuses = run_cycles(d, sp)
        assert all(Status.HELD in s for s in statuses), "INACTIVE frames must carry HELD"
        for j, name in enumerate(d.actuator_names):
            pos = values[:, d.channel_index(d.rig.actuator(name).position_channel)]
            moved = np.abs(pos - _home(d)[j]).max()
            assert moved < 0.1 * backend.step_m, f"{name} moved {moved} m while INACTIVE"

    # -- motion -----------------------------------------------------------------------

    @staticmethod
    def _channels_of(d: RigDriver, j: int) -> tuple[int, int | None, int | None]:
        act = d.rig.actuator(d.actuator_names[j])
        pos = d.channel_index(act.position_channel)
        force = d.channel_index(act.force_channel)
        lvdt = [i for i, c in enumerate(d.channels) if c.kind == "lvdt" and act.name in c.name]
        return pos, force, (lvdt[0] if len(lvdt) == 1 else None)

    def test_step_arrives_with_sign_and_scale(self, backend: Backend) -> None:
        d = backend.driver
        d.configure()
        d.activate()
        fs = d.sample_rate
        home = _home(d)
        n_rest, n_step = int(0.2 * fs), int(backend.settle_s * fs)
        avg = max(1, int(0.1 * fs))
        for j in range(len(d.actuator_names)):
            sp = np.tile(home, (n_rest + n_step, 1))
            sp[n_rest:, j] += _smooth_step(n_step, max(1, int(0.05 * fs)), backend.step_m)
            values, _, statuses = run_cycles(d, sp)
            assert not any(s.is_fault for s in statuses), statuses[-1].describe()
            before = values[n_rest - avg : n_rest].mean(axis=0)
            after = values[-avg:].mean(axis=0)
            delta = after - before
            pos, force, lvdt = self._channels_of(d, j)
            name = d.actuator_names[j]
            assert delta[pos] == pytest.approx(backend.step_m, rel=backend.position_tolerance), (
                f"{name}: commanded a {backend.step_m} m step, position changed by {delta[pos]} m"
            )
            for k in range(len(d.actuator_names)):
                if k != j:
                    other = self._channels_of(d, k)[0]
                    assert abs(delta[other]) < backend.position_tolerance * backend.step_m, (
                        f"{d.actuator_names[k]} moved {delta[other]} m when {name} stepped"
                    )
            if backend.check_vehicle:
                assert delta[force] > 0, f"load under raised {d.actuator_names[j]} did not rise"
                if lvdt is not None:
                    assert -backend.step_m < delta[lvdt] < 0, (
                        f"{d.channels[lvdt].name} should compress by less than the step, "
                        f"changed by {delta[lvdt]} m"
                    )
            # back home before the next actuator
            back = np.tile(home, (n_step, 1))
            back[:, j] += backend.step_m - _smooth_step(
                n_step, max(1, int(0.05 * fs)), backend.step_m
            )
            run_cycles(d, back)

    def test_sine_arrives_with_sign_and_scale(self, backend: Backend) -> None:
        d = backend.driver
        d.configure()
        d.activate()
        fs = d.sample_rate
        f_hz = 2.0
        n = round(3.0 / f_hz * fs)  # three periods, the last two analysed
        t = np.arange(n) / fs
        ramp = np.clip(t / (1.0 / f_hz), 0.0, 1.0)  # one period of fade-in
        for j in range(len(d.actuator_names)):
            sp = np.tile(_home(d), (n, 1))
            sp[:, j] += backend.step_m * ramp * np.sin(2 * np.pi * f_hz * t)
            values, _, _ = run_cycles(d, sp)
            pos = self._channels_of(d, j)[0]
            tail = slice(n // 3, n)
            ref = np.exp(-2j * np.pi * f_hz * t[tail])
            got = 2 * np.mean((values[tail, pos] - values[tail, pos].mean()) * ref)
            cmd = 2 * np.mean(sp[tail, j] * ref)
            ratio = got / cmd
            assert abs(ratio) == pytest.approx(1.0, abs=backend.position_tolerance + 0.02), (
                f"{d.actuator_names[j]}: position/command gain {abs(ratio):.3f} at {f_hz} Hz"
            )
            lag_deg = -math.degrees(np.angle(ratio))
            assert 0.0 <= lag_deg < 45.0, f"phase lag {lag_deg:.1f} deg at {f_hz} Hz"

    # -- faults -----------------------------------------------------------------------

    def test_injected_faults_are_reported(self, backend: Backend) -> None:
        if not backend.faults:
            pytest.skip(f"{backend.name}: no fault injection")
        d = backend.driver
        for label, inject in backend.faults.items():
            d.configure()
            d.activate()
            run_cycles(d, np.tile(_home(d), (5, 1)))
            expected = inject(d)
            seen = Status.OK
            for _ in range(backend.fault_within_cycles):
                seen |= d.exchange(_home(d)).status
                if expected in seen:
                    break
            assert expected in seen, (
                f"{label}: expected {expected.describe()}, saw {seen.describe()}"
            )
            if Status.FAULT in expected:  # a backend that faults itself must say why
                assert d.state is State.FAULT, f"{label}: FAULT reported in state {d.state}"
                assert d.fault_reason, f"{label}: FAULT without a fault_reason"
            d.close()

    def test_supervisor_fault_and_reset(self, backend: Backend) -> None:
        d = backend.driver
        d.configure()
        d.activate()
        d.fault("tracking error on middle")
        assert d.state is State.FAULT, d.state
        assert d.fault_reason == "tracking error on middle", d.fault_reason
        frame = d.exchange(_home(d))
        assert Status.FAULT in frame.status, f"a FAULT driver reported {frame.status!r}"
        with pytest.raises(DriverStateError, match="cannot go to ACTIVE from FAULT"):
            d.activate()
        d.reset()
        assert d.state is State.INACTIVE, d.state
        assert d.fault_reason == "", d.fault_reason

    # -- declared capabilities --------------------------------------------------------
    # What a driver declares in drivers.base.Capabilities is what the runtime
    # relies on (virtual time, rewinding, pacing, saved state): each declared
    # capability is checked here; an undeclared one is skipped.

    def test_capabilities_are_sound_and_described(self, backend: Backend) -> None:
        d = backend.driver
        caps = d.check_capabilities()
        assert d.describe()["capabilities"] == caps.to_dict()

    def test_virtual_time_advances_only_when_exchanged(self, backend: Backend) -> None:
        d = backend.driver
        if not d.capabilities.virtual_time:
            pytest.skip(f"{backend.name}: does not declare virtual_time")
        d.configure()
        d.activate()
        home = np.tile(_home(d), (20, 1))
        _, before, _ = run_cycles(d, home)
        time.sleep(0.05)  # 50 periods of wall time: a virtual-time rig must not notice
        _, after, _ = run_cycles(d, home)
        steps = np.diff(np.concatenate([before, after]))
        np.testing.assert_allclose(
            steps,
            d.period_s,
            rtol=1e-6,
            err_msg=(
                "a virtual-time driver's frames must be one period apart per exchange, whatever "
                "the wall clock did"
            ),
        )

    def test_a_hardware_timed_driver_paces_the_exchange(self, backend: Backend) -> None:
        d = backend.driver
        if not d.capabilities.hardware_timed:
            pytest.skip(f"{backend.name}: does not declare hardware_timed")
        d.configure()
        n = max(20, int(0.2 * d.sample_rate))
        run_cycles(d, np.tile(_home(d), (5, 1)))
        t0 = time.perf_counter()
        run_cycles(d, np.tile(_home(d), (n, 1)))
        elapsed = time.perf_counter() - t0
        # The loop does not sleep for such a driver: its exchange must wait for
        # the hardware, or the rig would be driven faster than real time.
        assert elapsed >= 0.5 * n * d.period_s, (
            f"{n} exchanges took {elapsed:.4f} s, under half of {n} periods: not paced"
        )

    def test_rewind_takes_a_speculative_block_back(self, backend: Backend) -> None:
        d = backend.driver
        if not d.capabilities.rewind:
            pytest.skip(f"{backend.name}: does not declare rewind")
        d.configure()
        d.activate()
        run_cycles(d, np.tile(_home(d), (10, 1)))
        n = max(10, int(0.1 * d.sample_rate))
        sp = np.tile(_home(d), (n, 1))
        sp[:, 0] += _smooth_step(n, n // 2, backend.step_m)
        values = np.empty((n, len(d.channels)))
        stamps = np.empty(n)
        statuses = np.zeros(n, dtype=np.int64)
        snap = d.exchange_block_speculative(sp, values, stamps, statuses)
        assert snap is not None, "an ACTIVE driver that declares rewind exchanged nothing"
        d.rewind(snap)
        again, again_stamps, again_status = run_cycles(d, sp)
        # After the rewind the same cycles, one by one, read exactly what the
        # block read: the loop's speculative blocks are then the per-cycle run.
        np.testing.assert_array_equal(values, again)
        np.testing.assert_array_equal(stamps, again_stamps)
        assert [int(s) for s in statuses] == [int(s) for s in again_status]

    def test_state_snapshot_restores_the_readings(self, backend: Backend) -> None:
        d = backend.driver
        if not d.capabilities.state_snapshot:
            pytest.skip(f"{backend.name}: does not declare state_snapshot")
        d.configure()
        d.activate()
        run_cycles(d, np.tile(_home(d), (20, 1)))
        saved = d.snapshot_state()
        assert isinstance(saved, bytes), f"snapshot_state() gave {type(saved).__name__}"
        n = max(10, int(0.1 * d.sample_rate))
        sp = np.tile(_home(d), (n, 1))
        sp[:, -1] += _smooth_step(n, n // 2, backend.step_m)
        first, first_stamps, _ = run_cycles(d, sp)
        d.restore_state(saved)
        again, again_stamps, _ = run_cycles(d, sp)
        np.testing.assert_array_equal(first, again)
        np.testing.assert_array_equal(first_stamps, again_stamps)

    # -- close ------------------------------------------------------------------------

    def test_close_twice_and_context_manager(self, backend: Backend) -> None:
        d = backend.driver
        with d as entered:
            assert entered is d
            d.configure()
            d.activate()
            run_cycles(d, np.tile(_home(d), (3, 1)))
        assert d.state is State.UNCONFIGURED, d.state
        d.close()
        d.close()
        assert d.state is State.UNCONFIGURED, d.state

    def test_no_resource_warning(self, backend: Backend) -> None:
        d = backend.driver
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            d.configure()
            run_cycles(d, np.tile(_home(d), (3, 1)))
            d.close()
            backend.driver = d = None  # type: ignore[assignment]
            gc.collect()
        leaks = [w for w in caught if issubclass(w.category, ResourceWarning)]
        assert not leaks, f"ResourceWarning: {[str(w.message) for w in leaks]}"
