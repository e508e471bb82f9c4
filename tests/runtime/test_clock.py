"""The clock is chosen from the driver's declared capabilities (rigctl/runtime/clock.py):
the defaults, the refusals (nothing moves), and the hardware-paced clock."""

from __future__ import annotations

import time

import numpy as np
import pytest
from rig_double import LagRig

from drivers.base import Capabilities, State
from drivers.sim import SimDriver
from rigctl.errors import CapabilityError, DriverError, InputError
from rigctl.runtime.loop import (
    Clock,
    DriveLoop,
    HardwareClock,
    RealTimeClock,
    VirtualClock,
    clock_for,
)
from rigctl.runtime.play import play_drive
from rigctl.signals import TimeHistory

FS = 1000.0


class WallRig(LagRig):
    """The test double declaring nothing, as a hardware driver would."""

    driver_name = "wallrig"
    capabilities = Capabilities()


class PacedRig(LagRig):
    """A hardware-timed double: each exchange blocks until its own next tick,
    every ``tick_s`` (a clock that runs faster than the rig's nominal rate, so
    a run shows whose clock paced it)."""

    driver_name = "pacedrig"
    capabilities = Capabilities(hardware_timed=True)

    def __init__(self, rig, *, tick_s=0.0004, **kw):
        super().__init__(rig, **kw)
        self.tick_s = tick_s
        self._next_tick = None

    def _exchange(self, setpoints, frame, active):
        now = time.perf_counter()
        if self._next_tick is None or now > self._next_tick + self.tick_s:
            self._next_tick = now  # (re)start the hardware clock after an idle spell
        while time.perf_counter() < self._next_tick:
            pass
        self._next_tick += self.tick_s
        return super()._exchange(setpoints, frame, active)


def _drive(duration_s=0.2, amp=0.005):
    # Whole periods of 1 - cos: at rest at both ends, as pre-flight requires.
    t = np.arange(round(duration_s * FS)) / FS
    x = 0.5 * amp * (1.0 - np.cos(2 * np.pi * t / duration_s))
    return TimeHistory(FS, ["middle_drive", "rear_drive"], np.c_[x, -x])


@pytest.fixture
def quick_rig(rig_config):
    rig = rig_config.model_copy(deep=True)
    rig.safety.ramp_min_time_s = 0.05
    return rig


# ------------------------------------------------------------------ the choice


def test_default_clock_follows_the_declared_capabilities(rig_config):
    assert isinstance(clock_for(SimDriver(rig_config)), VirtualClock)
    assert isinstance(clock_for(LagRig(rig_config)), VirtualClock)  # a declared simulation
    assert isinstance(clock_for(WallRig(rig_config)), RealTimeClock)
    assert isinstance(clock_for(PacedRig(rig_config)), HardwareClock)
    # the loop asks the same function
    assert isinstance(DriveLoop(rig_config, WallRig(rig_config)).clock, RealTimeClock)
    assert isinstance(DriveLoop(rig_config, LagRig(rig_config)).clock, VirtualClock)


def test_realtime_is_allowed_on_a_simulation_and_is_the_drivers_clock_when_hardware_timed(
    rig_config,
):
    assert isinstance(clock_for(SimDriver(rig_config), "realtime"), RealTimeClock)
    assert isinstance(clock_for(WallRig(rig_config), "realtime"), RealTimeClock)
    assert isinstance(clock_for(PacedRig(rig_config), "realtime"), HardwareClock)


@pytest.mark.parametrize("requested", ["virtual", VirtualClock()], ids=["name", "instance"])
@pytest.mark.parametrize("driver_cls", [WallRig, PacedRig])
def test_virtual_time_on_a_driver_without_it_is_refused(rig_config, requested, driver_cls):
    drv = driver_cls(rig_config)
    with pytest.raises(
        CapabilityError,
        match=rf"driver '{drv.driver_name}' cannot run in "
        r"virtual time: .* nothing moved",
    ):
        clock_for(drv, requested)
    with pytest.raises(InputError):  # the CLI's exit 2
        DriveLoop(rig_config, drv, clock=requested)
    assert drv.state is State.UNCONFIGURED and drv.n == 0


def test_a_clock_that_does_not_sleep_needs_a_driver_that_paces_itself(rig_config):
    with pytest.raises(
        CapabilityError,
        match="'wallrig' cannot run on a hardware clock: it "
        "does not declare the hardware_timed capability; nothing moved",
    ):
        clock_for(WallRig(rig_config), HardwareClock())

    class Unknown(Clock):  # a clock of no declared kind is taken for virtual time
        def wait(self):
            return 0.0

    with pytest.raises(CapabilityError, match="cannot run in virtual time"):
        clock_for(WallRig(rig_config), Unknown())
    assert clock_for(LagRig(rig_config), Unknown()).requires == "virtual_time"


def test_an_unknown_clock_name_is_bad_input(rig_config):
    with pytest.raises(InputError, match="clock must be 'virtual' or 'realtime', got 'fast'"):
        clock_for(SimDriver(rig_config), "fast")


def test_a_refused_play_never_configures_the_driver(quick_rig):
    drv = WallRig(quick_rig)
    with pytest.raises(CapabilityError, match="nothing moved"):
        play_drive(quick_rig, _drive(), driver=drv, clock="virtual", handle_signals=False)
    assert drv.configured == 0 and drv.n == 0 and drv.state is State.UNCONFIGURED


def test_an_unsound_instance_declaration_is_caught_before_the_clock(rig_config):
    drv = LagRig(rig_config)
    drv.capabilities = Capabilities(virtual_time=True, hardware_timed=True)
    with pytest.raises(
        DriverError,
        match=r"'lagrig' declares both virtual_time .* and "
        r"hardware_timed",
    ):
        clock_for(drv)


# ------------------------------------------------------------- hardware clock


class FakeTime:
    def __init__(self):
        self.t = 50.0
        self.slept = 0

    def perf_counter(self):
        return self.t

    def sleep(self, dt):
        self.slept += 1
        self.t += dt


def test_hardware_clock_never_sleeps_and_measures_from_the_previous_cycle(monkeypatch):
    fake = FakeTime()
    monkeypatch.setattr("rigctl.runtime.clock.time", fake)
    clk = HardwareClock()
    clk.start(0.001)
    assert clk.wait() == 0.0
    fake.t += 0.001  # the driver blocked one period: on time
    assert clk.wait() == 0.0
    fake.t += 0.0004  # a buffered sample returned early: not "early", just on time
    assert clk.wait() == 0.0
    fake.t += 0.0035  # the loop came back 2.5 periods late
    assert clk.wait() == pytest.approx(0.0025)
    assert clk.overruns == 2  # two samples clocked while the loop was away
    fake.t += 0.001
    assert clk.wait() == 0.0  # measured from the late cycle: no drift, no burst
    assert fake.slept == 0 and fake.t == pytest.approx(50.0059)
    assert clk.now() == pytest.approx(0.0059)
    assert clk.kind == "hardware" and clk.realtime


def test_a_hardware_timed_driver_paces_the_loop(quick_rig):
    """The double's clock ticks every 0.4 ms: on its own clock the run takes
    0.4 ms a cycle, where the wall clock would have made it 1 ms."""
    drv = PacedRig(quick_rig)
    drv.configure()
    res = play_drive(quick_rig, _drive(0.3), driver=drv, handle_signals=False)
    assert res.clock == "hardware" and res.timing.realtime and not res.tripped
    cycles = res.timing.cycles
    assert cycles >= 400  # 0.3 s of drive and the ramps
    assert res.timing.wall_s < 0.75 * cycles / FS  # 0.4 of it plus the loop's own work
    drv.close()
    wall = WallRig(quick_rig)
    rt = play_drive(quick_rig, _drive(0.3), driver=wall, handle_signals=False)
    wall.close()
    assert rt.clock == "realtime" and rt.timing.wall_s >= 0.9 * rt.timing.cycles / FS
