"""The drive loop against a test-double driver (tests/rig_double.py): clean
runs, every fault and limit of the supervisor, aborts, consumers and clocks.

The whole setpoint stream that leaves the loop is checked for steps in every
test that moves: no step may exceed velocity_limit / sample_rate.
"""

from __future__ import annotations

import math
import os
import signal
import time

import numpy as np
import pytest
from rig_double import LagRig
from scipy.signal import lfilter

from drivers.base import State, Status
from rigctl.dsp.filtering import fade_ends
from rigctl.errors import DriveLimitError, DriverStateError, SafetyError
from rigctl.runtime.loop import BlockConsumer, DriveLoop, RealTimeClock, VirtualClock
from rigctl.runtime.play import play_drive
from rigctl.signals import TimeHistory

FS = 1000.0


class Collect(BlockConsumer):
    """Keeps a copy of every block and event."""

    name = "collect"

    def __init__(self, capacity=100_000, on_block=None):
        super().__init__(capacity=capacity, poll_s=0.001)
        self.values, self.setpoints, self.starts, self.phases, self.events = [], [], [], [], []
        self.on_block = on_block
        self.summary = None

    def handle_block(self, block):
        self.values.append(block.values.copy())
        self.setpoints.append(block.setpoints.copy())
        self.starts.append((block.start_time, block.n))
        self.phases.append(block.phase)
        if self.on_block:
            self.on_block(block)

    def handle_event(self, event):
        self.events.append(event)

    def on_finish(self, summary):
        self.summary = summary

    @property
    def sp(self):
        return np.concatenate(self.setpoints)

    @property
    def val(self):
        return np.concatenate(self.values)


def sine_drive(duration_s=2.0, amp=0.01, f=2.0, offset=(0.0, 0.0)):
    """A sine faded to rest over its first and last 0.1 s (a drive that starts
    moving is refused: see test_joins.py)."""
    t = np.arange(round(duration_s * FS)) / FS
    x = fade_ends(amp * np.sin(2 * np.pi * f * t)[:, None], round(0.1 * FS))[:, 0]
    return TimeHistory(FS, ["middle_drive", "rear_drive"], np.c_[x + offset[0], -x + offset[1]])


def assert_no_step(rig, setpoints):
    limit = np.array([a.velocity_m_s for a in rig.actuators]) / rig.sample_rate_hz
    steps = np.abs(np.diff(setpoints, axis=0))
    assert (steps <= limit * (1 + 1e-9)).all(), f"setpoint step {steps.max()} > {limit}"


def run(rig, drive=None, driver=None, **kw):
    driver = driver or LagRig(rig)
    if driver.state is State.UNCONFIGURED:
        driver.configure()
    col = Collect()
    res = play_drive(
        rig,
        drive or sine_drive(),
        driver=driver,
        clock="virtual",
        consumers=[col, *kw.pop("consumers", ())],
        handle_signals=False,
        **kw,
    )
    return res, col, driver


# --------------------------------------------------------------------- clean run


def test_clean_run_ramps_plays_and_returns_home(rig_config):
    start = [0.02, -0.015]
    drive = sine_drive(offset=(0.005, 0.0))
    res, col, drv = run(rig_config, drive, LagRig(rig_config, start_position=start))
    assert not res.tripped and res.trip is None
    sp = col.sp
    assert len(sp) == res.timing.cycles == col.summary["cycles"]
    assert_no_step(rig_config, sp)
    # ramp in from where the actuators were, ramp out to home exactly
    np.testing.assert_allclose(sp[0], start, atol=1e-5)
    np.testing.assert_array_equal(sp[-1], [0.0, 0.0])
    n_in = round(res.ramp_in_s * FS)
    np.testing.assert_array_equal(sp[n_in : n_in + drive.n_samples], drive.samples)
    assert col.phases[0] == "ramp_in" and col.phases[-1] == "ramp_out"
    # blocks are contiguous on the sample grid
    t = 0.0
    for start_time, n in col.starts:
        assert start_time == pytest.approx(t)
        t += n / FS
    assert drv.state is State.INACTIVE
    assert [e["reason"] for e in col.events] == ["ramp_in", "drive", "ramp_out"]


def test_response_is_aligned_to_drive_sample_zero(rig_config):
    drive = sine_drive()
    drv = LagRig(rig_config, noise=1e-10)  # a little noise: a constant channel is "stuck"
    res, _, _ = run(rig_config, drive, drv)
    assert res.response.n_samples == drive.n_samples == res.samples
    assert res.response.names == tuple(c.name for c in rig_config.channels)
    # Independent expectation: the double's first-order lag applied to the
    # drive, starting from the end of the ramp in (which sits at drive[0]).
    a = (1 / FS) / (drv.tau_s + 1 / FS)
    u = drive["middle_drive"]
    expected = lfilter([a], [1, -(1 - a)], u, zi=[(1 - a) * u[0]])[0]
    np.testing.assert_allclose(res.response["middle_actuator"], expected, atol=1e-8)


def test_driver_reused_not_recreated(rig_config):
    drv = LagRig(rig_config)
    drv.configure()
    for _ in range(2):
        res, _, _ = run(rig_config, sine_drive(0.5), drv)
        assert not res.tripped
    assert drv.configured == 1 and drv.activations == 2 and drv.state is State.INACTIVE


def test_loop_needs_an_inactive_driver(rig_config):
    drv = LagRig(rig_config)
    with pytest.raises(DriverStateError, match="is UNCONFIGURED; the loop needs it INACTIVE"):
        DriveLoop(rig_config, drv).run(np.zeros((10, 2)))
    drv.configure()
    drv.fault("test")
    with pytest.raises(DriverStateError, match="reset"):
        play_drive(rig_config, sine_drive(0.2), driver=drv, handle_signals=False)


@pytest.mark.parametrize(
    ("drive", "match"),
    [
        (TimeHistory(500.0, ["middle_drive", "rear_drive"], np.zeros((100, 2))), "500 Hz"),
        (TimeHistory(FS, ["middle_drive"], np.zeros(100)), "no channel 'rear_drive'"),
        (TimeHistory(FS, ["middle_drive", "rear_drive", "x"], np.zeros((100, 3))), "'x' drives"),
        (
            TimeHistory(
                FS,
                ["middle_drive", "rear_drive"],
                np.c_[np.full(100, np.nan), np.zeros(100)],
                allow_nonfinite=True,
            ),
            "non-finite",
        ),
        (sine_drive(amp=0.12, f=0.2), "leaves the stroke"),
        (sine_drive(amp=0.02, f=12.0), "velocity limit"),
        (sine_drive(amp=0.002, f=30.0), "acceleration limit"),
    ],
    ids=["rate", "missing", "unknown", "nan", "stroke", "velocity", "acceleration"],
)
def test_preflight_refusal_moves_nothing(rig_config, drive, match):
    drv = LagRig(rig_config)
    drv.configure()
    with pytest.raises(DriveLimitError, match=match):
        play_drive(rig_config, drive, driver=drv, handle_signals=False)
    assert drv.activations == 0 and drv.sent == [] and drv.n == 0


def test_loop_checks_the_drive_itself(rig_config):
    # A service calling the loop directly gets the same pre-flight protection.
    drv = LagRig(rig_config)
    drv.configure()
    step = np.zeros((100, 2))
    step[50:, 1] = 0.05  # a 50 mm step
    with pytest.raises(DriveLimitError, match="'rear_drive' exceeds the velocity limit"):
        DriveLoop(rig_config, drv).run(step)
    with pytest.raises(DriveLimitError, match=r"shape \(n_samples, 2\)"):
        DriveLoop(rig_config, drv).run(np.zeros((100, 3)))
    assert drv.activations == 0 and drv.n == 0


def test_fault_before_motion_moves_nothing(rig_config):
    drv = LagRig(rig_config)
    drv.inject("status", 0.0, value=Status.PRESSURE_LOW)
    drv.configure()
    with pytest.raises(SafetyError, match="PRESSURE_LOW before motion; nothing moved"):
        play_drive(rig_config, sine_drive(0.2), driver=drv, handle_signals=False)
    assert drv.activations == 0


def test_start_outside_stroke_moves_nothing(rig_config):
    drv = LagRig(rig_config, start_position=[0.0, 0.13])
    drv.configure()
    with pytest.raises(SafetyError, match=r"'rear' is at 0.13 m, outside home 0 \+/- 0.1 m"):
        play_drive(rig_config, sine_drive(0.2), driver=drv, handle_signals=False)
    assert drv.activations == 0


# ------------------------------------------------------------------------ trips

# (kind, channel, value, expected reason, extra cycles after onset allowed)
FAULTS = [
    ("nan", "rear_lvdt", None, "nan", 0),
    ("range", "middle_accel", 600.0, "out_of_range", 0),
    ("status", None, Status.PRESSURE_LOW, "driver_status", 0),
    ("status", None, Status.COMM_LOST, "driver_status", 0),
    ("status", None, Status.ACTUATOR_FAULT, "driver_status", 0),
    ("status", None, Status.SENSOR_FAULT, "driver_status", 0),
    # a sudden run-away reads as a large acceleration first (rigctl.runtime.motion)
    ("runaway", None, 2.0, "acceleration", 0),
    ("force", "middle_load", 300e3, "force", 0),
    ("refuse", None, None, "driver_status", 0),
    ("interlock", None, None, "driver_held", 0),
]


def _onset_cycle(drv, at_s):
    # the double's time counts every exchange; the run's cycle 0 is the first active one
    return math.ceil(at_s * FS - 1e-9) - drv.first_active_n


class Counting(LagRig):
    def _on_activate(self):
        super()._on_activate()
        self.first_active_n = self.n


@pytest.mark.parametrize(
    ("kind", "channel", "value", "reason", "extra"),
    FAULTS,
    ids=[f"{f[0]}-{f[3]}-{f[2]}" for f in FAULTS],
)
def test_fault_trips_within_two_cycles_and_ramps_home(
    rig_config, kind, channel, value, reason, extra
):
    drv = Counting(rig_config)
    at_s = 1.6  # during the drive (ramp in 1 s after 50 ms of pre-motion reads)
    drv.inject(kind, at_s, channel, value)
    res, col, _ = run(rig_config, sine_drive(2.0), drv)
    assert res.tripped and res.trip.kind == "trip" and res.trip.reason == reason
    onset = _onset_cycle(drv, at_s)
    assert onset <= res.trip.cycle <= onset + 2 + extra
    if channel is not None:
        assert res.trip.channel == channel
    sp = col.sp
    assert_no_step(rig_config, sp)
    np.testing.assert_array_equal(sp[-1], [0.0, 0.0])
    trip_ramp = sp[res.trip.cycle :]
    frac = rig_config.safety.ramp_velocity_fraction
    assert np.abs(np.diff(trip_ramp, axis=0)).max() * FS <= frac * 1.0 + 1e-9
    assert col.phases[-1] == "trip_ramp"
    trips = [e for e in col.events if e["type"] == "trip"]
    assert len(trips) == 1 and trips[0]["reason"] == reason
    assert trips[0]["time_s"] == pytest.approx(res.trip.cycle / FS)
    # response stops at the trip
    assert res.samples == res.trip.cycle - round(res.ramp_in_s * FS) + 1
    assert drv.state is State.FAULT


def test_refusing_driver_holds_while_ramp_is_commanded(rig_config):
    drv = Counting(rig_config)
    drv.inject("refuse", 1.6)
    res, col, _ = run(rig_config, sine_drive(2.0), drv)
    # the trip ramp was commanded (recorded) but the FAULT driver ignored it
    assert len(drv.sent) == res.trip.cycle
    held = col.val[res.trip.cycle :, drv.pos_idx]
    assert np.ptp(held, axis=0).max() < 1e-5
    assert np.abs(col.sp[-1]).max() == 0.0


def test_stuck_trips_at_threshold(rig_config):
    drv = Counting(rig_config)
    drv.inject("stuck", 1.3, "front_lvdt")
    res, col, _ = run(rig_config, sine_drive(2.0), drv)
    assert res.trip.reason == "stuck" and res.trip.channel == "front_lvdt"
    threshold = _onset_cycle(drv, 1.3) + rig_config.safety.stuck_samples - 1
    assert threshold <= res.trip.cycle <= threshold + 2
    assert_no_step(rig_config, col.sp)


def test_heartbeat_trips_at_timeout(rig_config):
    drv = Counting(rig_config)
    drv.inject("silence", 1.3)
    res, col, _ = run(rig_config, sine_drive(2.0), drv)
    assert res.trip.reason == "heartbeat"
    threshold = _onset_cycle(drv, 1.3) + round(rig_config.safety.heartbeat_timeout_s * FS)
    assert threshold - 2 <= res.trip.cycle <= threshold + 2
    assert_no_step(rig_config, col.sp)


def test_stall_trips_by_tracking_error(rig_config):
    drv = Counting(rig_config)
    drv.inject("stall", 1.3)
    res, col, _ = run(rig_config, sine_drive(2.0, amp=0.03), drv)
    assert res.trip.reason == "tracking"
    # Independent: first cycle whose position is further than the threshold
    # outside the span of the last tracking_lag_s of setpoints.
    sp, pos = col.sp, col.val[:, drv.pos_idx]
    lag = round(rig_config.safety.tracking_lag_s * FS)
    onset = _onset_cycle(drv, 1.3)
    first = None
    for c in range(onset, len(sp)):
        win = sp[max(0, c - lag) : c + 1]
        err = np.maximum(win.min(0) - pos[c], pos[c] - win.max(0)).max()
        if err > rig_config.safety.tracking_error_m:
            first = c
            break
    assert first is not None and first <= res.trip.cycle <= first + 2
    assert_no_step(rig_config, col.sp)


def test_trip_during_ramp_in(rig_config):
    drv = Counting(rig_config, start_position=[0.05, 0.0])
    drv.inject("nan", 0.5, "middle_load")
    res, col, _ = run(rig_config, sine_drive(1.0), drv)
    assert res.trip.reason == "nan" and res.samples == 0 and res.response.n_samples == 0
    assert_no_step(rig_config, col.sp)
    np.testing.assert_array_equal(col.sp[-1], [0.0, 0.0])


# ------------------------------------------------------------------------ aborts


def test_abort_from_a_thread_ramps_home_and_leaves_inactive(rig_config):
    holder = {}

    def maybe_abort(block):
        if block.phase == "drive" and block.start_time > 1.4:
            holder["loop"].request_abort("remote stop", "zenoh")

    drv = LagRig(rig_config)
    drv.configure()
    col = Collect(on_block=maybe_abort)
    loop = DriveLoop(rig_config, drv, clock=VirtualClock(), consumers=[col])
    holder["loop"] = loop
    # A long drive: the abort comes from the consumer's thread, which a loaded
    # machine may starve for a while; the loop must still be running then.
    drive = sine_drive(30.0)
    res = loop.run(drive.samples)
    assert res.trip.kind == "abort" and res.trip.source == "zenoh"
    assert 0 < res.drive_samples_played < drive.n_samples
    assert drv.state is State.INACTIVE
    assert_no_step(rig_config, col.sp)
    np.testing.assert_array_equal(col.sp[-1], [0.0, 0.0])


def test_ctrl_c_twice_does_not_skip_the_ramp(rig_config, caplog):
    sent = []

    def interrupt(block):
        if (block.phase == "drive" or sent) and len(sent) < 2:
            sent.append(block.start_time)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)

    drv = LagRig(rig_config)
    drv.configure()
    col = Collect(on_block=interrupt)
    before = signal.getsignal(signal.SIGINT)
    # The realtime clock gives the main thread time to run the handler
    # between signals, as an operator's two Ctrl-C would.
    rig = rig_config.model_copy(deep=True)
    rig.safety.ramp_min_time_s = 0.3
    res = play_drive(rig, sine_drive(0.6), driver=drv, clock=RealTimeClock(), consumers=[col])
    # said as warnings of rigctl.runtime.abort (the CLI shows them on stderr)
    said = [r.getMessage() for r in caplog.records if r.name == "rigctl.runtime.abort"]
    assert all(r.levelname == "WARNING" for r in caplog.records if r.name == "rigctl.runtime.abort")
    assert any("ramping the actuators to home" in m for m in said)
    assert any("the ramp is not skipped" in m for m in said)
    assert len(sent) == 2
    assert res.trip.kind == "abort" and "SIGINT" in res.trip.message
    sp = col.sp
    assert_no_step(rig_config, sp)
    np.testing.assert_array_equal(sp[-1], [0.0, 0.0])
    assert col.phases[-1] == "trip_ramp"
    assert signal.getsignal(signal.SIGINT) is before


# --------------------------------------------------------------------- consumers


class Slow(BlockConsumer):
    name = "slow"

    def handle_block(self, block):
        time.sleep(0.05)  # 20 blocks/s: far slower than the loop makes them


def test_slow_consumer_drops_blocks_never_stalls_loop(rig_config):
    slow = Slow(capacity=4)
    res, col, _ = run(rig_config, sine_drive(2.0), consumers=[slow])
    assert not res.tripped
    assert slow.dropped > 0 and res.dropped_blocks == slow.dropped
    assert slow.delivered + slow.dropped == len(col.starts)


def test_consumer_slots_are_not_overwritten(rig_config):
    # Each block's setpoints must still match the program after the worker
    # has been slowed down: slots are reused only when no longer referenced.
    class Check(BlockConsumer):
        name = "check"

        def __init__(self):
            super().__init__(capacity=3)
            self.bad = 0
            self.seen = []

        def handle_block(self, block):
            before = block.setpoints.copy()
            time.sleep(0.01)
            self.bad += int(not np.array_equal(before, block.setpoints))
            self.seen.append((block.seq, before))

    chk = Check()
    _, col, _ = run(rig_config, sine_drive(2.0), consumers=[chk])
    assert chk.bad == 0 and chk.dropped > 0
    full = dict(enumerate(col.setpoints))
    for seq, sp in chk.seen:
        np.testing.assert_array_equal(sp, full[seq])


def test_failing_consumer_does_not_stop_the_run(rig_config):
    class Boom(BlockConsumer):
        name = "boom"

        def handle_block(self, block):
            raise OSError("disk full")

    res, _, _ = run(rig_config, sine_drive(0.5), consumers=[Boom()])
    assert not res.tripped and "disk full" in res.consumer_errors["boom"]


def test_consumer_capacity_validated():
    with pytest.raises(ValueError, match="capacity must be >= 1"):
        BlockConsumer(capacity=0)


# ------------------------------------------------------------------------- clocks


class FakeTime:
    def __init__(self):
        self.t = 100.0

    def perf_counter(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def test_realtime_clock_sleeps_to_absolute_deadlines(monkeypatch):
    fake = FakeTime()
    monkeypatch.setattr("rigctl.runtime.clock.time", fake)
    clk = RealTimeClock(spin_s=0.0)
    clk.start(0.001)
    assert clk.wait() == 0.0
    fake.t += 0.0003  # work
    assert clk.wait() == pytest.approx(0.0)
    assert fake.t == pytest.approx(100.001)  # absolute: not 0.0013
    fake.t += 0.0055  # a 5.5 ms stall
    late = clk.wait()
    assert late == pytest.approx(0.0045)
    assert clk.overruns == 4  # deadlines 2..5 ms missed and skipped
    late = clk.wait()
    assert late == pytest.approx(0.0)  # no burst: next deadline is in the future
    assert fake.t == pytest.approx(100.007)


def test_virtual_clock_never_sleeps():
    clk = VirtualClock()
    clk.start(0.001)
    t0 = time.perf_counter()
    for _ in range(1000):
        assert clk.wait() == 0.0
    assert clk.now() == pytest.approx(0.999)
    assert time.perf_counter() - t0 < 0.5


def test_realtime_run_reports_timing(rig_config):
    drv = LagRig(rig_config)
    drv.configure()
    rig = rig_config.model_copy(deep=True)
    rig.safety.ramp_min_time_s = 0.05
    res = play_drive(rig, sine_drive(0.1), driver=drv, clock="realtime", handle_signals=False)
    t = res.timing
    assert t.realtime and t.cycles == res.samples + round((res.ramp_in_s + res.ramp_out_s) * FS)
    assert set(t.lateness_us) == {"p50", "p99", "p999", "max"}
    assert 0 <= t.lateness_us["p50"] <= t.lateness_us["p99"] <= t.lateness_us["max"]
    # wall time at least the run's duration: the clock really paced it
    assert t.wall_s >= 0.9 * t.cycles / FS


class SlowStart(BlockConsumer):
    """A consumer whose start costs what opening a recording costs the first
    time in a fresh process (an import, a file): tens of ms."""

    name = "slow-start"

    def on_start(self, info):
        time.sleep(0.04)


def test_cycle_0_is_on_time_after_a_costly_start_up(rig_config):
    """A regression: the collection and the consumers' start came after the
    schedule had started, so every real-time play began tens of ms late (more
    than the CAN heartbeat timeout). With a heap worth collecting and a slow
    consumer start, the first cycles must still start on time."""
    junk = [[{}] for _ in range(300_000)]  # ~0.6 M tracked objects: a collection costs ms
    rig = rig_config.model_copy(deep=True)
    rig.safety.ramp_min_time_s = 0.05
    drv = LagRig(rig)
    drv.configure()
    res = DriveLoop(rig, drv, clock=RealTimeClock(), consumers=[SlowStart()]).run(
        sine_drive(0.1).samples
    )
    del junk
    assert res.trip is None and res.timing.realtime
    assert res.lateness_s.shape == (res.timing.cycles,)
    # Before the fix the first cycle was >= 40 ms late (the consumer's start
    # alone); a generous bound for a noisy machine still tells the two apart.
    assert res.lateness_s[:10].max() < 0.015, res.lateness_s[:10]


def test_abort_pending_before_the_run_moves_nothing(rig_config):
    from rigctl.runtime.safety import Supervisor

    sup = Supervisor(rig_config)
    sup.request_abort("remote stop between jobs", "zenoh")
    drv = LagRig(rig_config, start_position=[0.03, 0.0])  # not at home: nothing may move
    drv.configure()
    col = Collect()
    res = play_drive(
        rig_config,
        sine_drive(0.5),
        driver=drv,
        supervisor=sup,
        consumers=[col],
        handle_signals=False,
    )
    assert res.tripped and res.trip.kind == "abort" and res.trip.source == "zenoh"
    assert res.samples == 0 and res.timing.cycles == 0 and res.ramp_in_s == 0.0
    assert drv.activations == 0 and drv.sent == [] and drv.state is State.INACTIVE
    assert [e["type"] for e in col.events] == ["abort"]
    assert sup.abort_requested  # stays pending until the caller clears it
