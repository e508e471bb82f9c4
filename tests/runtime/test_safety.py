"""The safety supervisor: pre-flight refusals, ramps, per-cycle checks and abort."""

from __future__ import annotations

import io
import math
import os
import signal
import threading

import numpy as np
import pytest
from scipy.signal import lfilter

from drivers.base import State, Status
from rigctl.dsp.filtering import fade_ends
from rigctl.errors import ConfigError, DriveLimitError
from rigctl.runtime.abort import abort_on_signals
from rigctl.runtime.safety import (
    ACCELERATION_TRIP_MARGIN,
    VELOCITY_TRIP_MARGIN,
    Supervisor,
    ramp,
    ramp_duration_s,
    validate_drive,
)
from rigctl.signals import TimeHistory

FS = 1000.0


def _drive(rig, middle, rear, rate=FS, names=("middle_drive", "rear_drive")):
    return TimeHistory(rate, list(names), np.c_[middle, rear], allow_nonfinite=True)


def _sine(n=2000, amp=0.01, f=2.0):
    t = np.arange(n) / FS
    return amp * np.sin(2 * np.pi * f * t)


# ------------------------------------------------------------------ pre-flight


def test_validate_returns_setpoints_in_actuator_order(rig_config):
    x = _sine()
    drive = TimeHistory(FS, ["rear_drive", "middle_drive"], np.c_[-x, x])
    sp = validate_drive(rig_config, drive)
    assert sp.shape == (x.size, 2)
    np.testing.assert_array_equal(sp[:, 0], x)
    np.testing.assert_array_equal(sp[:, 1], -x)


def test_wrong_rate_refused(rig_config):
    x = _sine()
    with pytest.raises(DriveLimitError, match=r"512 Hz but the rig runs at 1000 Hz") as e:
        validate_drive(rig_config, _drive(rig_config, x, x, rate=512.0))
    assert e.value.value == 512.0 and e.value.limit == 1000.0


def test_missing_channel_refused(rig_config):
    x = _sine()
    drive = TimeHistory(FS, ["middle_drive"], x)
    with pytest.raises(DriveLimitError, match=r"no channel 'rear_drive' for actuator 'rear'") as e:
        validate_drive(rig_config, drive)
    assert e.value.channel == "rear_drive"


def test_unknown_channel_refused(rig_config):
    x = _sine()
    drive = TimeHistory(FS, ["middle_drive", "rear_drive", "front_drive"], np.c_[x, x, x])
    with pytest.raises(DriveLimitError, match=r"'front_drive' drives no actuator") as e:
        validate_drive(rig_config, drive)
    assert e.value.channel == "front_drive"


def test_empty_drive_refused(rig_config):
    drive = TimeHistory(FS, ["middle_drive", "rear_drive"], np.zeros((0, 2)))
    with pytest.raises(DriveLimitError, match="no samples"):
        validate_drive(rig_config, drive)


def test_nan_refused_with_time(rig_config):
    x = _sine()
    y = x.copy()
    y[1234] = np.nan
    with pytest.raises(
        DriveLimitError, match=r"'rear_drive' has a non-finite sample .* 1\.234 s"
    ) as e:
        validate_drive(rig_config, _drive(rig_config, x, y))
    assert e.value.channel == "rear_drive" and e.value.time_s == pytest.approx(1.234)


def test_stroke_refused(rig_config):
    # A slow ramp to 0.12 m stays within velocity and acceleration limits.
    x = np.linspace(0, 0.12, 2000)
    with pytest.raises(
        DriveLimitError, match=r"'middle_drive' leaves the stroke .* limit \+/-0\.1 m"
    ) as e:
        validate_drive(rig_config, _drive(rig_config, x, np.zeros_like(x)))
    err = e.value
    assert err.channel == "middle_drive" and err.limit == 0.1
    assert err.value > 0.1
    first = int(np.argmax(x > 0.1))  # the first sample over the stroke, not the worst
    assert err.time_s == pytest.approx(first / FS) and err.value == x[first]


def test_stroke_is_about_home(rig_config):
    rig = rig_config.model_copy(deep=True)
    rig.actuators[0].home_m = 0.05
    x = np.linspace(0.05, 0.12, 2000)  # within home +/- 0.1
    validate_drive(rig, _drive(rig, x, np.zeros_like(x)))
    with pytest.raises(DriveLimitError, match=r"from home 0\.05 m"):
        validate_drive(rig, _drive(rig, -x, np.zeros_like(x)))


def test_velocity_refused(rig_config):
    # 20 mm at 15 Hz: peak velocity 1.88 m/s > 1 m/s; acceleration 178 m/s^2 also
    # exceeds, but velocity is checked first.
    t = np.arange(2000) / FS
    x = 0.02 * (np.cos(2 * np.pi * 15 * t) - 1.0)  # starts at rest
    with pytest.raises(
        DriveLimitError,
        match=r"'rear_drive' exceeds the velocity limit .* "
        r"limit \+/-1 m/s",
    ) as e:
        validate_drive(rig_config, _drive(rig_config, np.zeros_like(x), x))
    # first over the limit: where |0.02 w sin(w t)| first exceeds 1 m/s
    w = 2 * np.pi * 15
    assert 1.0 < abs(e.value.value) < 1.0 + 0.02 * w**2 / FS
    assert e.value.time_s == pytest.approx(np.arcsin(1.0 / (0.02 * w)) / w, abs=2e-3)


def test_acceleration_refused(rig_config):
    # 5 mm at 20 Hz: velocity 0.63 m/s is fine, acceleration 79 m/s^2 is not.
    t = np.arange(2000) / FS
    x = 0.005 * np.sin(2 * np.pi * 20 * t)  # zero acceleration at t = 0
    with pytest.raises(DriveLimitError, match=r"acceleration limit .* limit \+/-60 m/s\^2") as e:
        validate_drive(rig_config, _drive(rig_config, x, np.zeros_like(x)))
    assert e.value.channel == "middle_drive"
    w = 2 * np.pi * 20
    assert 60.0 < abs(e.value.value) < 0.005 * w**2
    assert e.value.time_s == pytest.approx(np.arcsin(60.0 / (0.005 * w**2)) / w, abs=2e-3)


# ----------------------------------------------------------------------- ramps


def test_ramp_ends_exactly_and_is_smooth(rig_config):
    r = ramp(rig_config, [0.03, -0.02], [-0.05, 0.0])
    np.testing.assert_array_equal(r[0], [0.03, -0.02])
    np.testing.assert_array_equal(r[-1], [-0.05, 0.0])
    v = np.diff(r, axis=0) * FS
    frac = rig_config.safety.ramp_velocity_fraction
    assert np.abs(v).max() <= frac * 1.0 + 1e-9
    # Minimum jerk: zero velocity at both ends, monotonic in between.
    assert np.abs(v[0]).max() < 1e-3 and np.abs(v[-1]).max() < 1e-3
    assert (v[:, 0] <= 0).all() and (v[:, 1] >= 0).all()


def test_ramp_duration_velocity_governed(rig_config):
    # 0.16 m at 0.2 m/s: T = 1.875 * 0.16 / 0.2 = 1.5 s > ramp_min_time_s = 1 s.
    assert ramp_duration_s(rig_config, [0.08, 0], [-0.08, 0]) == pytest.approx(1.5)
    r = ramp(rig_config, [0.08, 0], [-0.08, 0])
    assert len(r) == 1501
    peak = np.abs(np.diff(r[:, 0])).max() * FS
    assert peak == pytest.approx(0.2, rel=1e-3)  # the limit is reached, not exceeded


def test_ramp_minimum_time(rig_config):
    assert ramp_duration_s(rig_config, [0, 0], [0.001, 0]) == 1.0
    r = ramp(rig_config, [0.0, 0.0], [0.0, 0.0])
    assert len(r) == 1001 and not r.any()


def test_ramp_acceleration_governed(rig_config):
    rig = rig_config.model_copy(deep=True)
    rig.actuators[0].acceleration_m_s2 = 0.05
    rig.safety.ramp_min_time_s = 0.0
    d = 0.05
    t = math.sqrt(10 / math.sqrt(3) * d / 0.05)
    assert ramp_duration_s(rig, [0, 0], [d, 0]) == pytest.approx(t)
    a = np.diff(ramp(rig, [0, 0], [d, 0])[:, 0], 2) * FS * FS
    assert np.abs(a).max() <= 0.05 * 1.001


# ---------------------------------------------------------------- supervisor


class _Frames:
    """Healthy synthetic frames for the default rig: positions follow setpoints."""

    def __init__(self, rig, seed=0):
        self.rig = rig
        self.names = [c.name for c in rig.channels]
        self.rng = np.random.default_rng(seed)
        self.sup = Supervisor(rig)
        self.t = 0
        self.pos = [self.names.index(a.position_channel) for a in rig.actuators]
        self.force = [self.names.index(a.force_channel) for a in rig.actuators]

    def values(self, sp):
        v = 1e-6 * self.rng.standard_normal(len(self.names))
        v[self.pos] += sp
        v[self.force] += 60e3
        return v

    def arm(self, sp=(0.0, 0.0)):
        sp = np.array(sp, float)
        self.sup.arm(self.values(sp), sp, 0.0, 0.0)

    def step(self, sp, values=None, status=Status.OK, timestamp=None):
        self.t += 1
        sp = np.asarray(sp, float)
        v = self.values(sp) if values is None else values
        ts = self.t / FS if timestamp is None else timestamp
        return self.sup.check(v, ts, status, sp, self.t / FS, cycle=self.t)


def _moving(k):
    return np.array([1e-4 * k, -1e-4 * k])


def test_healthy_cycles_pass(rig_config):
    f = _Frames(rig_config)
    f.arm()
    for k in range(1, 500):
        assert f.step(_moving(k)) is None


@pytest.mark.parametrize(
    "bits",
    [
        Status.COMM_LOST,
        Status.PRESSURE_LOW,
        Status.SENSOR_FAULT,
        Status.ACTUATOR_FAULT,
        Status.FAULT,
    ],
)
def test_status_bits_trip(rig_config, bits):
    f = _Frames(rig_config)
    f.arm()
    trip = f.step([0, 0], status=bits | Status.HELD)
    assert trip is not None and trip.reason == "driver_status"
    assert bits.name in trip.message


def test_held_trips_only_when_motion_is_expected(rig_config):
    f = _Frames(rig_config)
    f.arm()
    trip = f.step([0, 0], status=Status.HELD)
    assert trip.reason == "driver_held" and "not honoured" in trip.message
    f = _Frames(rig_config)
    f.sup.arm(f.values(np.zeros(2)), np.zeros(2), 0.0, 0.0, expect_active=False)
    assert f.step([0, 0], status=Status.HELD) is None  # a rig held at rest


def test_heartbeat(rig_config):
    f = _Frames(rig_config)
    f.arm()
    f.step(_moving(1), timestamp=0.001)
    timeout_cycles = round(rig_config.safety.heartbeat_timeout_s * FS)
    trips = [f.step(_moving(k), timestamp=0.001) for k in range(2, 2 + timeout_cycles + 2)]
    first = next(i for i, t in enumerate(trips) if t is not None)
    # silent since cycle 1; 50 ms of silence is reached 50 cycles later
    assert timeout_cycles - 1 <= first + 1 <= timeout_cycles + 1
    assert trips[first].reason == "heartbeat" and trips[first].limit == 0.05


def test_nan_trips_naming_channel(rig_config):
    f = _Frames(rig_config)
    f.arm()
    v = f.values([0, 0])
    v[f.names.index("rear_accel")] = np.nan
    trip = f.step([0, 0], values=v)
    assert trip.reason == "nan" and trip.channel == "rear_accel"


def test_out_of_range_trips(rig_config):
    f = _Frames(rig_config)
    f.arm()
    v = f.values([0, 0])
    v[f.names.index("middle_accel")] = 600.0
    trip = f.step([0, 0], values=v)
    assert trip.reason == "out_of_range" and trip.channel == "middle_accel"
    assert trip.value == 600.0 and trip.limit == 500.0


def test_stuck_at_threshold_while_moving(rig_config):
    f = _Frames(rig_config)
    f.arm()
    n = rig_config.safety.stuck_samples
    i = f.names.index("front_lvdt")
    frozen = 0.00123
    trip = None
    for k in range(1, 3 * n):
        v = f.values(_moving(k))
        v[i] = frozen
        trip = f.step(_moving(k), values=v)
        if trip is not None:
            break
    assert trip.reason == "stuck" and trip.channel == "front_lvdt"
    assert k == n  # the n-th identical reading trips


def test_stuck_count_held_at_rest(rig_config):
    f = _Frames(rig_config)
    f.arm()
    n = rig_config.safety.stuck_samples
    i = f.names.index("front_lvdt")
    for _ in range(3 * n):  # at rest: a repeating reading is no fault
        v = f.values([0, 0])
        v[i] = 0.5e-3
        assert f.step([0, 0], values=v) is None


def test_stroke_trip(rig_config):
    f = _Frames(rig_config)
    f.arm([0.0999, 0])
    v = f.values([0.0999, 0])
    v[f.pos[0]] = 0.1003
    trip = f.step([0.0999, 0], values=v)
    assert trip.reason == "stroke" and trip.channel == "middle_actuator" and trip.limit == 0.1


def _filtered(rig, d, order):
    """Independent estimate: ``order`` poles at exp(-2 pi fc / fs) over the
    ``order - 1``-th differences ``d`` (the documented transfer function)."""
    p = math.exp(-2 * math.pi * rig.safety.motion_filter_hz / FS)
    den = [1.0]
    for _ in range(order):
        den = np.convolve(den, [1.0, -p])
    return lfilter([(1 - p) ** order], den, d)


def _follow(f, positions, noise=0.0, seed=0):
    """Frames whose positions are ``positions`` (n, 2) plus white noise, with
    the setpoints on the true positions (no tracking error); the first trip."""
    measured = positions + noise * np.random.default_rng(seed).standard_normal(positions.shape)
    for k in range(1, len(positions)):
        v = f.values(positions[k])
        v[f.pos] += measured[k] - positions[k]
        trip = f.step(positions[k], values=v)
        if trip is not None:
            return k, trip, measured
    return None, None, measured


def test_velocity_trip_on_the_estimate(rig_config):
    # a post that speeds up gently (40 m/s^2, below the acceleration trip) to 1.5 m/s
    f = _Frames(rig_config)
    f.arm()
    n = 200
    vel = np.minimum(40.0 * np.arange(n) / FS, 1.5)
    x = np.cumsum(vel) / FS
    k, trip, _ = _follow(f, np.c_[np.zeros(n), -x])
    assert trip.reason == "velocity" and trip.channel == "rear_actuator"
    assert trip.limit == pytest.approx(VELOCITY_TRIP_MARGIN * 1.0)
    v_ref = _filtered(rig_config, np.diff(-x, prepend=0.0) * FS, 2)
    first = int(np.argmax(np.abs(v_ref) > trip.limit))
    assert k == first  # the 1e-6 m noise of the frames moves nothing by a cycle
    assert trip.value == pytest.approx(v_ref[k], abs=1e-3) and trip.value < 0
    assert "moves at" in trip.message and "(estimated)" in trip.message


def test_acceleration_trip_on_a_sudden_runaway(rig_config):
    f = _Frames(rig_config)
    f.arm()
    n = 40
    x = np.r_[np.zeros(10), 1.5 / FS * np.arange(1, n - 9)]  # 1.5 m/s from cycle 10
    k, trip, _ = _follow(f, np.c_[x, np.zeros(n)])
    assert trip.reason == "acceleration" and trip.channel == "middle_actuator"
    assert trip.limit == pytest.approx(ACCELERATION_TRIP_MARGIN * 60.0)
    d2 = np.diff(np.diff(x, prepend=0.0) * FS, prepend=0.0) * FS
    a_ref = _filtered(rig_config, d2, 3)
    assert k == int(np.argmax(a_ref > trip.limit)) and k <= 10 + 3
    assert trip.value == pytest.approx(a_ref[k], rel=1e-3)


def test_position_noise_does_not_trip_a_drive_near_the_limits(rig_config):
    """0.1 mm RMS on both positions, a motion at 85 % of the velocity and
    acceleration limits: a first difference exceeds the trip level (the old
    check tripped), the estimate does not."""
    f = _Frames(rig_config)
    f.arm()
    w = 60.0  # rad/s: 0.85 m/s and 0.85 x 60 m/s^2 at the peaks
    t = np.arange(3000) / FS
    x = 0.85 / w * np.sin(w * t)
    _, trip, measured = _follow(f, np.c_[x, -x], noise=1e-4, seed=5)
    assert trip is None
    assert np.abs(np.diff(measured, axis=0)).max() * FS > VELOCITY_TRIP_MARGIN * 1.0


def test_motion_filter_above_nyquist_is_a_config_error(rig_config):
    rig = rig_config.model_copy(update={"sample_rate_hz": 100.0})  # not validated
    with pytest.raises(
        ConfigError,
        match=r"safety.motion_filter_hz: .*60 Hz must be > 0 and "
        r"below the Nyquist frequency 50 Hz",
    ):
        Supervisor(rig)


def test_estimator_starts_at_rest_position(rig_config):
    f = _Frames(rig_config)
    rest = np.array([0.01, -0.02])
    frame = f.values(rest + np.array([3e-4, -3e-4]))  # one noisy frame before motion
    f.sup.arm(frame, rest, 0.0, 0.0, rest_position=rest)
    assert f.sup._est_x == rest.tolist() and f.sup._est_v == [0.0, 0.0]
    assert f.sup._est_a == [0.0, 0.0]
    f.sup.arm(frame, rest, 0.0, 0.0)  # default: the frame's positions
    assert f.sup._est_x == frame[f.pos].tolist()


def test_force_is_absolute(rig_config):
    f = _Frames(rig_config)
    f.arm()
    v = f.values([0, 0])
    v[f.force[0]] = 240e3  # 180 kN above static, still within 250 kN absolute
    assert f.step([0, 0], values=v) is None
    v = f.values([0, 0])
    v[f.force[1]] = -251e3
    trip = f.step([0, 0], values=v)
    assert trip.reason == "force" and trip.channel == "rear_load" and trip.limit == 250e3


def test_tracking_tolerates_lag_within_window(rig_config):
    f = _Frames(rig_config)
    f.arm()
    lag = round(rig_config.safety.tracking_lag_s * FS)
    sp = np.array([0.5 * np.sin(2 * np.pi * 0.3 * k / FS) * 0.1 for k in range(3000)])
    for k in range(1, 3000):
        # position = setpoint `lag` cycles ago: 18 mm behind at the peak speed
        v = f.values([0, 0])
        v[f.pos[0]] += sp[max(0, k - lag)]
        assert f.step([sp[k], 0.0], values=v) is None


def test_tracking_trips_on_stall(rig_config):
    f = _Frames(rig_config)
    f.arm()
    thr = rig_config.safety.tracking_error_m
    for k in range(1, 2000):
        sp = 0.5 * k / FS * 0.1  # 50 mm/s ramp
        v = f.values([0, 0])  # stalled at 0 (plus sensor noise)
        trip = f.step([sp, 0.0], values=v)
        if trip is not None:
            break
    assert trip.reason == "tracking" and trip.channel == "middle_actuator"
    lag = round(rig_config.safety.tracking_lag_s * FS)
    # the span's lower edge is the setpoint `lag` cycles ago
    expected = math.floor(thr / (0.05 / FS)) + lag + 1
    assert expected - 1 <= k <= expected + 1


def test_abort_request_from_thread(rig_config):
    f = _Frames(rig_config)
    f.arm()
    th = threading.Thread(target=f.sup.request_abort, args=("stop now", "zenoh"))
    th.start()
    th.join()
    f.sup.request_abort("later", "operator")  # the first request wins
    trip = f.step([0, 0])
    assert trip.kind == "abort" and trip.source == "zenoh" and "stop now" in trip.message
    f.sup.clear_abort()
    assert f.step([0, 0]) is None


def test_sensor_fault_before_motion(rig_config):
    sup = Supervisor(rig_config)
    v = np.zeros(len(rig_config.channels))
    assert sup.sensor_fault(v) is None
    v[3] = 6e5
    assert "middle_load" in sup.sensor_fault(v) and "outside its range" in sup.sensor_fault(v)


def test_signals_become_abort_and_never_skip(rig_config):
    sup = Supervisor(rig_config)
    out = io.StringIO()
    before = signal.getsignal(signal.SIGINT)
    with abort_on_signals(sup, stream=out):
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        assert sup.abort_requested
    assert signal.getsignal(signal.SIGINT) is before
    text = out.getvalue()
    assert "ramping the actuators to home" in text
    assert "the ramp is not skipped" in text
    trip = sup.check(np.zeros(len(rig_config.channels)), 0.0, 0, np.zeros(2), 0.0, cycle=0)
    assert trip.kind == "abort" and "SIGINT" in trip.message and trip.source == "signal"


# ------------------------------------------------- the simulated rig's faults


def _sim_run(rig, tmp_path, kind, **fault):
    from drivers.sim import SimDriver
    from rigctl.io.mcap import read_records, read_time_history
    from rigctl.runtime.play import play_drive

    class Sim(SimDriver):
        def _on_activate(self):
            super()._on_activate()
            self.first_step = round(self.plant.time_s * self.plant.sample_rate)

    drv = Sim(rig)
    drv.configure()
    # fault 0.2 s into the drive: pre-motion 0.05 s + ramp in 1 s + 0.2 s
    at_s = 1.25
    drv.inject_fault(kind, at_s=at_s, **fault)
    t = np.arange(1000) / FS
    x = fade_ends(0.02 * np.sin(2 * np.pi * 2.0 * t)[:, None], round(0.1 * FS))[:, 0]
    drive = TimeHistory(FS, ["middle_drive", "rear_drive"], np.c_[x, 0.5 * x])
    out = tmp_path / f"{kind}.mcap"
    try:
        res = play_drive(rig, drive, driver=drv, clock="virtual", output=out, handle_signals=False)
        state = drv.state
        onset = round(at_s * FS) - drv.first_step
    finally:
        drv.close()
    rec = read_time_history(out, "/samples")
    events = read_records(out, "/events")
    return res, rec, events, onset, state


def _check_stream(rig, res, rec):
    sp = rec.samples[:, [rec.index("middle_drive"), rec.index("rear_drive")]]
    assert len(sp) == res.timing.cycles
    steps = np.abs(np.diff(sp, axis=0)) * FS
    assert steps.max() <= 1.0 + 1e-9  # the velocity limit, over the whole stream
    # the acceleration limit too, through the trip and the ramp home
    assert (np.abs(np.diff(sp, 2, axis=0)) * FS * FS).max() <= 60.0 * (1 + 1e-9)
    # the trip ramp: no faster than the ramps or the commanded speed at the trip
    frac = rig.safety.ramp_velocity_fraction
    at_trip = steps[res.trip.cycle - 1]
    assert (steps[res.trip.cycle :] <= np.maximum(frac * 1.0, at_trip) + 1e-9).all()
    np.testing.assert_array_equal(sp[-1], [0.0, 0.0])  # home


SIM_FAULTS = [
    ("nan", {"channel": "rear_lvdt"}, "nan", "rear_lvdt"),
    ("dropout", {"channel": "middle_accel"}, "driver_status", None),
    ("comm_loss", {}, "driver_status", None),
    ("pressure_drop", {"channel": "middle"}, "driver_status", None),
    ("stall", {"channel": "rear", "flagged": True}, "driver_status", None),
]


@pytest.mark.parametrize(
    ("kind", "fault", "reason", "channel"),
    SIM_FAULTS,
    ids=[f[0] + ("-flagged" if f[1].get("flagged") else "") for f in SIM_FAULTS],
)
def test_sim_fault_trips_within_two_cycles(rig_config, tmp_path, kind, fault, reason, channel):
    res, rec, events, onset, state = _sim_run(rig_config, tmp_path, kind, **fault)
    assert res.tripped and res.trip.reason == reason
    assert onset <= res.trip.cycle <= onset + 2
    if channel:
        assert res.trip.channel == channel
    _check_stream(rig_config, res, rec)
    trips = [e for e in events if e["type"] == "trip"]
    assert len(trips) == 1 and trips[0]["reason"] == reason and trips[0]["cycle"] == res.trip.cycle
    assert state is State.FAULT


def test_sim_stuck_trips_at_threshold(rig_config, tmp_path):
    res, rec, events, onset, _ = _sim_run(rig_config, tmp_path, "stuck", channel="front_lvdt")
    assert res.trip.reason == "stuck" and res.trip.channel == "front_lvdt"
    # The sim freezes the channel at its last healthy reading, so the run of
    # identical readings starts one cycle before the onset: find it in the data.
    x = rec["front_lvdt"]
    r0 = onset
    while r0 > 0 and x[r0 - 1] == x[onset]:
        r0 -= 1
    assert onset - 1 <= r0 <= onset
    threshold = r0 + rig_config.safety.stuck_samples - 1  # the stuck_samples-th identical
    assert threshold <= res.trip.cycle <= threshold + 2
    _check_stream(rig_config, res, rec)
    assert any(e["type"] == "trip" and e["reason"] == "stuck" for e in events)


def test_sim_stall_trips_on_tracking_error(rig_config, tmp_path):
    res, rec, events, onset, _ = _sim_run(rig_config, tmp_path, "stall", channel="middle")
    assert res.trip.reason == "tracking" and res.trip.channel == "middle_actuator"
    # Independent: the first cycle where the stalled post is further than the
    # threshold outside the span of the last tracking_lag_s of setpoints.
    sp = rec["middle_drive"]
    pos = rec["middle_actuator"]
    lag = round(rig_config.safety.tracking_lag_s * FS)
    err = np.array(
        [
            max(
                sp[max(0, c - lag) : c + 1].min() - pos[c],
                pos[c] - sp[max(0, c - lag) : c + 1].max(),
            )
            for c in range(len(sp))
        ]
    )
    first = onset + int(np.argmax(err[onset:] > rig_config.safety.tracking_error_m))
    assert first <= res.trip.cycle <= first + 2
    assert (err[:onset] < rig_config.safety.tracking_error_m).all()  # healthy before the stall
    _check_stream(rig_config, res, rec)
    assert any(e["type"] == "trip" and e["reason"] == "tracking" for e in events)


def test_sigterm_is_an_abort_too(rig_config):
    sup = Supervisor(rig_config)
    out = io.StringIO()
    with abort_on_signals(sup, stream=out):
        os.kill(os.getpid(), signal.SIGTERM)
    assert sup.abort_requested and "SIGTERM" in out.getvalue()
