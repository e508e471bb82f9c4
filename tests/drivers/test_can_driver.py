"""The CAN driver against the rig emulator on python-can's ``virtual`` bus:
end-to-end readings, lifecycle, and every detected failure."""

from __future__ import annotations

import time
import uuid
from contextlib import contextmanager

import can
import can.interfaces.virtual
import numpy as np
import pytest

from drivers.base import Capabilities, State, Status, create_driver
from drivers.can import CanDriver
from drivers.can.emulator import CanRigEmulator
from drivers.sim.plant import SimulatedRig
from rigctl.config import load_rig_config
from rigctl.errors import ConfigError, DriverError, DriverStateError

QUIET = {"noise": False, "seed": 1}


@pytest.fixture
def rig():
    return load_rig_config(env={}, overrides={"driver.name": "can"})


@pytest.fixture
def channel():
    return f"test-{uuid.uuid4().hex[:8]}"


@contextmanager
def link(rig, channel, *, mode="lockstep", plant_settings=None, **settings):
    """An emulator (running) and a configured driver on one virtual bus.

    A lock-step rig always answers, so a generous ``rx_timeout_s`` makes the
    pairing of setpoints and responses immune to scheduler stalls.
    """
    emu = CanRigEmulator(
        rig, {"channel": channel, "emulator": plant_settings or QUIET}, mode=mode
    ).start()
    if mode == "lockstep":
        settings.setdefault("rx_timeout_s", 0.5)
    drv = CanDriver(rig, {"channel": channel, **settings})
    try:
        drv.configure()
        yield emu, drv
    finally:
        drv.close()
        emu.close()
        assert drv.bus is None
        # No bus left open on the channel (python-can's virtual-bus registry).
        assert channel not in can.interfaces.virtual.channels


def ramp(n, target=(0.01, -0.01)):
    frac = np.minimum(np.arange(1, n + 1) / n, 1.0)[:, None]
    return frac * np.asarray(target)[None, :]


def test_registry_builds_the_can_driver(rig):
    drv = create_driver(rig)
    assert isinstance(drv, CanDriver) and drv.state is State.UNCONFIGURED
    drv.close()


def test_readings_equal_the_plant_to_the_dbc_resolution(rig, channel):
    setpoints = ramp(300)
    plant = SimulatedRig(rig, QUIET)
    expected = np.zeros((300, len(rig.channels)))
    # The rig receives the setpoints at the DBC's 5 um resolution.
    on_the_wire = np.round(setpoints / 5e-6) * 5e-6
    for k in range(300):
        plant.step(on_the_wire[k], True)
        plant.measure(expected[k])
    got = np.zeros_like(expected)
    with link(rig, channel) as (_emu, drv):
        drv.activate()
        for k in range(300):
            frame = drv.exchange(setpoints[k])
            assert frame.status == Status.OK, drv.status_reason
            got[k] = frame.values
        # The reading of the k-th cycle is the rig's state at k / fs, as in the sim.
        assert frame.timestamp == pytest.approx(299 * drv.period_s)
    steps = np.array([abs(sig.scale) for f in drv.codec.feedback for _i, sig in f.slots])
    order = [i for f in drv.codec.feedback for i, _ in f.slots]
    tol = np.empty(len(rig.channels))
    tol[order] = 0.5 * steps * (1 + 1e-9)
    assert np.all(np.abs(got - expected) <= tol)
    # The posts followed the ramp: the test is not trivially comparing zeros.
    assert got[-1, 5] == pytest.approx(0.01, abs=5e-4)


def test_inactive_driver_holds_and_reports_held(rig, channel):
    with link(rig, channel) as (emu, drv):
        for _ in range(50):
            frame = drv.exchange(np.array([0.05, 0.05]))
        assert frame.status == Status.HELD
        assert abs(frame.values[5]) < 1e-4  # the post did not move to 5 cm
        assert emu.stats["setpoints"] >= 50


def test_no_rig_on_the_bus(rig, channel):
    drv = CanDriver(rig, {"channel": channel, "connect_timeout_s": 0.05})
    with pytest.raises(DriverError, match=r"no RigHeartbeat from the rig on interface 'virtual'"):
        drv.configure()
    assert drv.bus is None
    drv.close()


def test_bad_settings_name_the_field(rig):
    with pytest.raises(ConfigError, match=r"can driver\): bitrat: Extra inputs"):
        CanDriver(rig, {"bitrat": 500000})
    with pytest.raises(ConfigError, match=r"heartbeat_period_s: Input should be greater than 0"):
        CanDriver(rig, {"heartbeat_period_s": 0})


def test_unknown_interface_is_a_driver_error(rig):
    drv = CanDriver(rig, {"interface": "no-such-interface"})
    with pytest.raises(DriverError, match=r"no-such-interface"):
        drv.configure()
    drv.close()


def test_clamped_setpoint_is_flagged_and_not_wrapped(rig, channel):
    with link(rig, channel) as (emu, drv):
        drv.activate()
        frame = drv.exchange(np.array([0.2, 0.0]))
        assert Status.OUT_OF_RANGE in frame.status
        assert "setpoint clamped" in drv.status_reason and "middle" in drv.status_reason
        assert emu.received_setpoints[0] == pytest.approx(0.15, abs=1e-9)


def test_lost_feedback_frame_is_a_sequence_error(rig, channel):
    with link(rig, channel) as (emu, drv):
        drv.exchange(np.zeros(2))
        emu.drop_frames("RigFeedback2")
        frame = drv.exchange(np.zeros(2))
        assert Status.SEQUENCE_ERROR in frame.status
        assert "missing RigFeedback2" in drv.status_reason
        # The channels of the missing frame are NaN, not stale values.
        assert np.isnan(frame.values[[3, 4, 5]]).all() and np.isfinite(frame.values[:3]).all()
        frame = drv.exchange(np.zeros(2))
        assert "RigFeedback2: 1 frame(s) lost" in drv.status_reason
        for _ in range(3):
            frame = drv.exchange(np.zeros(2))
        assert frame.status == Status.HELD
        assert drv.link_stats["lost_frames"] == 1


def test_reading_outside_the_dbc_range(rig, channel):
    with link(rig, channel) as (emu, drv):
        emu.override_channel("middle_load", 6.0e5)
        frame = drv.exchange(np.zeros(2))
        assert Status.OUT_OF_RANGE in frame.status
        assert "middle_load" in drv.status_reason
        assert frame.values[3] == pytest.approx(6.0e5, abs=20)
        emu.override_channel("middle_load", float("nan"))
        frame = drv.exchange(np.zeros(2))
        assert Status.SENSOR_FAULT in frame.status and np.isnan(frame.values[3])
        assert "no valid reading for middle_load" in drv.status_reason


def test_rig_silence_is_comm_lost_and_fault(rig, channel):
    with link(rig, channel, rx_timeout_s=0.01) as (emu, drv):
        drv.activate()
        emu.inject_fault("comm_loss")
        t0 = time.monotonic()
        status = Status.OK
        while time.monotonic() - t0 < 2.0 and Status.COMM_LOST not in status:
            status = drv.exchange(np.zeros(2)).status
        assert Status.COMM_LOST in status and Status.FAULT in status
        assert drv.state is State.FAULT
        assert "no RigHeartbeat" in drv.fault_reason or "no feedback" in drv.fault_reason
        # Detected after the timeout, not on the first silent cycle.
        assert time.monotonic() - t0 >= (
            drv.heartbeat_timeout_s - 2 * drv.can_settings.heartbeat_period_s
        )
        drv.can_settings.connect_timeout_s = 0.1
        with pytest.raises(DriverStateError, match=r"reset refused: no heartbeat"):
            drv.reset()


def test_error_frame_is_a_fault(rig, channel):
    with link(rig, channel) as (emu, drv):
        emu.send_error_frame()
        frame = drv.exchange(np.zeros(2))
        assert Status.FAULT in frame.status and drv.state is State.FAULT
        assert "error frame" in drv.fault_reason
        assert drv.link_stats["error_frames"] == 1


def test_send_failure_does_not_raise(rig, channel):
    with link(rig, channel) as (_emu, drv):
        drv.bus.shutdown()  # the adapter went away under the driver
        frame = drv.exchange(np.zeros(2))
        assert Status.FAULT in frame.status and drv.state is State.FAULT
        assert "CAN send failed" in drv.fault_reason


def test_abort_latches_the_rig_and_reset_clears_it(rig, channel):
    with link(rig, channel) as (emu, drv):
        drv.activate()
        for sp in ramp(200, (0.02, 0.02)):
            drv.exchange(sp)
        assert drv.send_abort("operator")
        status = Status.OK
        for _ in range(20):
            status = drv.exchange(np.array([0.02, 0.02])).status
            if Status.FAULT in status:
                break
        assert drv.state is State.FAULT and emu.fault_name == "abort"
        assert "rig reports fault 'abort'" in drv.fault_reason
        # The rig ramps home by itself, velocity-limited (0.2 m/s default ramp).
        for _ in range(400):
            frame = drv.exchange(np.array([0.02, 0.02]))
        assert abs(frame.values[5]) < 1e-3
        drv.reset()
        assert drv.state is State.INACTIVE and emu.fault_name == "none"
        assert drv.exchange(np.zeros(2)).status == Status.HELD


def test_controller_heartbeat_loss_latches_the_rig(rig, channel):
    with link(rig, channel) as (emu, drv):
        drv.activate()
        time.sleep(3 * drv.can_settings.heartbeat_period_s)  # the rig has seen it ACTIVE
        drv._heartbeat_task.stop()  # the controller's heartbeat dies, its loop does not
        t0 = time.monotonic()
        status = Status.OK
        while time.monotonic() - t0 < 2.0 and Status.FAULT not in status:
            status = drv.exchange(np.zeros(2)).status
            time.sleep(0.002)
        assert emu.fault_name == "controller_heartbeat_lost"
        assert "controller_heartbeat_lost" in drv.fault_reason


def test_supervisor_fault_sends_an_abort(rig, channel):
    with link(rig, channel) as (emu, drv):
        drv.exchange(np.zeros(2))
        drv.fault("tracking error on middle")
        for _ in range(5):
            drv.exchange(np.zeros(2))
        assert emu.stats["aborts"] == 1 and emu.fault_name == "abort"
        assert drv.fault_reason == "tracking error on middle"


def test_close_is_idempotent_and_releases_the_bus(rig, channel):
    emu = CanRigEmulator(rig, {"channel": channel, "emulator": QUIET}).start()
    try:
        drv = CanDriver(rig, {"channel": channel})
        drv.configure()
        drv.activate()
        bus = drv.bus
        drv.close()
        drv.close()
        assert drv.bus is None and drv.state is State.UNCONFIGURED
        with pytest.raises(can.CanOperationError):
            bus.send(can.Message(arbitration_id=1, data=b""))
        frame = drv.exchange(np.zeros(2))  # after close: a FAULT frame, no exception
        assert Status.FAULT in frame.status
    finally:
        emu.close()


def test_reconfigure_after_a_pause_is_clean(rig, channel):
    with link(rig, channel) as (emu, drv):
        drv.activate()
        for sp in ramp(20):
            drv.exchange(sp)
        drv.deactivate()
        drv.cleanup()
        time.sleep(3 * drv.heartbeat_timeout_s)  # longer than the rig's watchdog
        drv.configure()
        frame = drv.exchange(np.zeros(2))
        # No latched "heartbeat lost", no counter gap from the restarted controller.
        assert frame.status == Status.HELD, drv.status_reason
        assert emu.fault_name == "none" and emu.stats["setpoint_gaps"] == 0


def test_sample_index_unwraps_past_16_bits(rig, channel):
    with link(rig, channel) as (emu, drv):
        emu._step_index = 65530  # as if the rig had run for 65.5 s
        stamps = [drv.exchange(np.zeros(2)).timestamp for _ in range(12)]
        assert np.all(np.diff(stamps) == pytest.approx(drv.period_s))
        assert stamps[-1] == pytest.approx(65541 * drv.period_s)


def test_paced_rig_runs_on_its_own_clock(rig, channel):
    with link(rig, channel, mode="paced", rig_clock=True) as (emu, drv):
        # rig_clock makes the driver hardware-timed; never virtual time, paced or not.
        # python-can's virtual bus lives in this process only: process_bound.
        assert drv.capabilities == Capabilities(hardware_timed=True, process_bound=True)
        assert CanDriver(rig).capabilities == Capabilities(process_bound=True)
        drv.activate()
        stamps = []
        t0 = time.monotonic()
        for sp in ramp(200):
            frame = drv.exchange(sp)  # no sleep: the rig's clock paces the exchange
            stamps.append(frame.timestamp)
        elapsed = time.monotonic() - t0
        assert drv.link_stats["late_cycles"] < 100
        assert np.all(np.diff(stamps) >= 0)
        # The rig's clock advanced with wall time, not once per setpoint only.
        assert emu.stats["steps"] >= drv.link_stats["cycles"] * 0.5
        assert frame.values[5] == pytest.approx(0.01, abs=2e-3)
        # 200 exchanges took about 200 rig periods, not the microseconds of a lock-step rig.
        assert elapsed >= 0.5 * 200 * drv.period_s


def test_emulator_rejects_an_unknown_mode(rig):
    with pytest.raises(ConfigError, match=r"emulator mode must be one of"):
        CanRigEmulator(rig, {"channel": "x"}, mode="turbo")


def test_emulator_command_line(channel, capsys):
    from drivers.can.emulator import main

    assert main(["--interface", "virtual", "--channel", channel, "--duration", "0.1"]) == 0
    out = capsys.readouterr().out
    assert f"emulator: lockstep on virtual {channel}" in out and "stopped after 0 steps" in out


def test_emulator_command_line_bad_config(tmp_path, capsys):
    from drivers.can.emulator import main

    assert main(["--config", str(tmp_path / "missing.toml")]) == 2
    assert "missing.toml: configuration file not found" in capsys.readouterr().err


def test_repeated_rig_frame_is_out_of_order(rig, channel):
    with link(rig, channel) as (_emu, drv):
        drv.exchange(np.zeros(2))
        time.sleep(0.03)
        drv.exchange(np.zeros(2))  # takes in the latest RigHeartbeat
        last = drv._heartbeat_check.last
        intruder = can.Bus(interface="virtual", channel=channel)
        try:
            data = drv.codec.encode_heartbeat(rig=True, state=0, counter=last)
            intruder.send(
                can.Message(
                    arbitration_id=drv.codec.rig_heartbeat_msg.frame_id,
                    is_extended_id=False,
                    data=data,
                )
            )
            frame = drv.exchange(np.zeros(2))
        finally:
            intruder.shutdown()
        assert Status.SEQUENCE_ERROR in frame.status
        assert f"RigHeartbeat: counter {last} repeated or out of order" in drv.status_reason


def test_rig_sees_a_controller_heartbeat_gap(rig, channel):
    with link(rig, channel) as (emu, drv):
        time.sleep(0.03)
        drv._hb_counter += 5  # as if five heartbeats were lost on the bus
        time.sleep(0.03)
        seen = Status.OK
        for _ in range(5):
            seen |= drv.exchange(np.zeros(2)).status
        assert emu.stats["heartbeat_gaps"] == 1
        assert Status.SEQUENCE_ERROR in seen


@pytest.mark.parametrize(
    ("previous", "counter", "lost"),
    [(254, 255, 0), (255, 0, 0), (10, 12, 1), (250, 3, 8), (10, 10, -1), (10, 5, -1)],
)
def test_rolling_counter_check(previous, counter, lost):
    from drivers.can.counters import RollingCounter

    check = RollingCounter("RigState")
    assert check.check(previous) == 0  # the first frame of a stream is always in order
    assert check.check(counter) == lost
