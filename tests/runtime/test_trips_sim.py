"""The supervisor's motion, heartbeat and range trips on the simulated rig,
through the drive loop in virtual time: no false trip from position noise
near the limits, run-aways that trip within 10 cycles, stale frames that trip
the heartbeat and raw out-of-range readings that trip the range check."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sim import SimDriver
from rigctl.runtime.loop import PRE_MOTION_S, DriveLoop, VirtualClock
from rigctl.runtime.safety import VELOCITY_TRIP_MARGIN

FS = 1000.0
NOISE_M = 1e-4  # 0.1 mm RMS on both position transducers
W = 60.0  # rad/s: the drive's peak acceleration / peak velocity = 60 m/s^2 / 1 m/s
PRE = round(PRE_MOTION_S * FS)  # plant steps before cycle 0


def _rig(rig_config, noise=NOISE_M, seed=0):
    rig = rig_config.model_copy(deep=True)
    rig.driver.settings = {
        "seed": seed,
        "sensors": {a.position_channel: {"noise_std": noise} for a in rig.actuators},
    }
    return rig


def _play(rig, drive, faults=(), settings=None):
    drv = SimDriver(rig, settings)
    drv.configure()
    for f in faults:
        drv.inject_fault(**f)
    try:
        return DriveLoop(rig, drv, clock=VirtualClock()).run(drive)
    finally:
        drv.close()


def _near_limits(scale=1.0):
    """A 9.5 Hz sine on both posts (opposite phase) with 0.2 s fades, 1.2 s."""
    t = np.arange(1200) / FS
    fade = np.clip(np.minimum(t, t[-1] - t) / 0.2, 0.0, 1.0)
    x = scale * 0.85 / W * np.sin(W * t) * np.sin(np.pi / 2 * fade) ** 2
    return np.c_[x, -x]


def _gentle():
    """A 1 Hz, 10 mm swing (0.063 m/s peak) that starts and ends at rest."""
    t = np.arange(1501) / FS
    x = 0.01 * np.sin(np.pi / 1.5 * t) ** 2 * np.sin(2 * np.pi * 1.0 * t)
    return np.c_[x, 0.5 * x]


@pytest.fixture(scope="module")
def drive_85(request):
    """The near-limit drive scaled so that the posts' true peak velocity (the
    noise-free run, 16-bit transducers) is 85 % of the 1 m/s limit."""
    from rigctl.config import load_rig_config

    rig = _rig(load_rig_config(env={}), noise=0.0)
    quiet = {"noise": False, "default_bits": 0}  # the true motion: no noise, no ADC
    probe = _play(rig, _near_limits(), settings=quiet)
    pos = probe.response[:, [5, 6]]
    drive = _near_limits(0.85 / (np.abs(np.diff(pos, axis=0)).max() * FS))
    res = _play(rig, drive, settings=quiet)
    assert res.trip is None
    return drive, res.response[:, [5, 6]], res.ramp_in_samples


def test_the_drive_is_at_85_percent_of_the_limits(drive_85):
    _, true_pos, _ = drive_85
    lsb = 0.3 / 2**16
    v = np.abs(np.diff(true_pos, axis=0)).max() * FS
    a = np.abs(np.diff(true_pos, 2, axis=0)).max() * FS**2
    assert v == pytest.approx(0.85, abs=lsb * FS)
    assert 0.8 * 60 < a < 1.0 * 60  # near the acceleration limit, within it


def test_position_noise_gives_no_false_trip_in_20_plays(rig_config, drive_85):
    drive, true_pos, _ = drive_85
    old_rule_trips = 0
    for seed in range(20):
        res = _play(_rig(rig_config, seed=seed), drive)
        assert res.trip is None, f"seed {seed}: {res.trip}"
        measured = res.response[:, [5, 6]]
        noise = measured - true_pos
        assert np.std(noise) == pytest.approx(NOISE_M, rel=0.05)
        # the first difference the supervisor used to check
        old_rule_trips += np.abs(np.diff(measured, axis=0)).max() * FS > VELOCITY_TRIP_MARGIN
    assert old_rule_trips >= 10  # the old check tripped most plays (15 in the drive alone)


def _onset_cycle(at_s):
    return round(at_s * FS) - PRE


def test_sudden_runaway_trips_on_acceleration_within_10_cycles(rig_config):
    at_s = 1.5
    res = _play(
        _rig(rig_config), _gentle(), [{"kind": "runaway", "channel": "middle", "at_s": at_s}]
    )
    onset = _onset_cycle(at_s)
    assert res.trip.reason == "acceleration" and res.trip.channel == "middle_actuator"
    assert onset < res.trip.cycle <= onset + 10
    assert res.trip.value > res.trip.limit == 90.0


def test_runaway_at_speed_trips_on_velocity_within_10_cycles(rig_config, drive_85):
    """A valve that sticks open when the post already moves at 0.85 m/s: the
    jump to 1.5 m/s is too small for the acceleration trip, the velocity trips."""
    drive, true_pos, ramp_in = drive_85
    peak = int(np.argmax(np.diff(true_pos[:, 1])))  # the rear post's fastest rise
    at_s = (PRE + ramp_in + peak + 3) / FS
    res = _play(_rig(rig_config), drive, [{"kind": "runaway", "channel": "rear", "at_s": at_s}])
    onset = _onset_cycle(at_s)
    assert res.trip.reason == "velocity" and res.trip.channel == "rear_actuator"
    assert onset < res.trip.cycle <= onset + 10
    assert res.trip.limit == pytest.approx(VELOCITY_TRIP_MARGIN)


def test_stale_frames_trip_the_heartbeat_at_its_timeout(rig_config):
    at_s = 1.4
    res = _play(_rig(rig_config), _gentle(), [{"kind": "stale", "at_s": at_s}])
    first_stale = _onset_cycle(at_s)  # repeats the frame of the cycle before
    timeout = rig_config.safety.heartbeat_timeout_s
    due = first_stale - 1 + round(timeout * FS)
    assert res.trip.reason == "heartbeat" and res.trip.limit == timeout
    assert due <= res.trip.cycle <= due + 2
    assert res.trip.value > timeout


@pytest.mark.parametrize(
    ("channel", "value", "limit"),
    [("rear_actuator", None, 0.15), ("middle_load", -6e5, -5e5), ("rear_accel", 800.0, 500.0)],
)
def test_raw_out_of_range_reading_trips_the_range_check(rig_config, channel, value, limit):
    at_s = 1.37
    fault = {"kind": "out_of_range", "channel": channel, "at_s": at_s}
    if value is not None:
        fault["value"] = value
    res = _play(_rig(rig_config), _gentle(), [fault])
    onset = _onset_cycle(at_s)
    assert res.trip.reason == "out_of_range" and res.trip.channel == channel
    assert onset <= res.trip.cycle <= onset + 2
    assert res.trip.value == (0.18 if value is None else value) and res.trip.limit == limit
