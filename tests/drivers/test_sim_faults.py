"""Fault injection of the simulated rig: every kind, from inject_fault and
from the settings, with its timing, its status bits and its bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.base import Status
from drivers.sim.plant import SimulatedRig
from rigctl.config import load_rig_config
from rigctl.errors import ConfigError


@pytest.fixture
def rig():
    return load_rig_config(env={})


def col(rig, name: str) -> int:
    return [c.name for c in rig.channels].index(name)


def run(plant: SimulatedRig, setpoints: np.ndarray, active: bool = True):
    n = setpoints.shape[0]
    values, times = np.empty((n, plant.n_channels)), np.empty(n)
    total = plant.run_block(np.asarray(setpoints, float), active, values, times)
    return values, times, plant.last_status.copy(), total


def sine(n: int, fs: float = 1000.0, amp: float = 0.003, f: float = 2.0) -> np.ndarray:
    t = np.arange(n) / fs
    sp = np.zeros((n, 2))
    sp[:, 0] = amp * np.sin(2 * np.pi * f * t)
    sp[:, 1] = amp * np.sin(2 * np.pi * 1.3 * f * t)
    return sp


def bits(status: np.ndarray, bit: Status) -> np.ndarray:
    return (status & int(bit)) != 0


def test_nan_fault_from_its_start(rig):
    plant = SimulatedRig(rig)
    plant.inject_fault("nan", "middle_lvdt", at_s=0.1)
    values, _, _status, total = run(plant, sine(300))
    c = col(rig, "middle_lvdt")
    assert np.all(np.isfinite(values[:100, c]))
    assert np.all(np.isnan(values[100:, c]))
    others = np.delete(values, c, axis=1)
    assert np.all(np.isfinite(others))
    assert total == Status.OK  # no bit: the supervisor's sanity check must catch it


def test_stuck_fault_freezes_the_last_reading(rig):
    plant = SimulatedRig(rig)
    plant.inject_fault("stuck", "rear_load", at_s=0.1, duration_s=0.1)
    values, _, _, total = run(plant, sine(300))
    c = col(rig, "rear_load")
    assert np.all(values[100:200, c] == values[99, c])
    assert np.unique(values[:100, c]).size > 50  # noisy and moving before
    assert np.unique(values[200:, c]).size > 50  # and after it ends
    assert total == Status.OK


def test_stuck_fault_spanning_blocks(rig):
    plant = SimulatedRig(rig)
    run(plant, sine(50))
    plant.inject_fault("stuck", "middle_accel")  # now: freezes the reading at sample 49
    last = plant._last_values[col(rig, "middle_accel")]
    a, _, _, _ = run(plant, sine(30))
    b, _, _, _ = run(plant, sine(30))
    assert np.all(a[:, col(rig, "middle_accel")] == last)
    assert np.all(b[:, col(rig, "middle_accel")] == last)


def test_dropout_reads_zero_and_flags_sensor_fault(rig):
    plant = SimulatedRig(rig)
    plant.inject_fault("dropout", "middle_load", at_s=0.05)
    values, _, status, total = run(plant, sine(100))
    c = col(rig, "middle_load")
    assert np.all(values[50:, c] == 0.0)
    assert np.all(values[:50, c] > 6e4)
    assert Status.SENSOR_FAULT in total
    np.testing.assert_array_equal(bits(status, Status.SENSOR_FAULT), np.arange(100) >= 50)


def test_stall_stops_the_actuator_without_a_bit(rig):
    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig, {"noise": False})
    plant.inject_fault("stall", "rear", at_s=0.2)
    sp = sine(1000)
    values, _, _status, total = run(plant, sp)
    pos = values[:, col(rig, "rear_actuator")]
    assert np.ptp(pos[200:]) < 1e-5  # frozen (to the position quantum)
    assert np.ptp(pos[:200]) > 1e-3
    tracking = np.abs(sp[:, 1] - pos)
    assert tracking[200:].max() > 2e-3  # what the supervisor sees
    assert Status.ACTUATOR_FAULT not in total
    # the other post keeps following
    mid = values[int(0.3 * fs) :, col(rig, "middle_actuator")]
    assert np.ptp(mid) > 4e-3


def test_flagged_stall_sets_actuator_fault(rig):
    plant = SimulatedRig(rig)
    plant.inject_fault("stall", "middle_drive", at_s=0.01, flagged=True)
    _, _, status, total = run(plant, sine(50))
    assert Status.ACTUATOR_FAULT in total
    np.testing.assert_array_equal(bits(status, Status.ACTUATOR_FAULT), np.arange(50) >= 10)


def test_comm_loss_freezes_readings_and_time_and_holds(rig):
    plant = SimulatedRig(rig)
    plant.inject_fault("comm_loss", at_s=0.1, duration_s=0.05)
    sp = sine(300, amp=0.005, f=3.0)
    values, times, status, total = run(plant, sp)
    assert Status.COMM_LOST in total
    lost = bits(status, Status.COMM_LOST)
    np.testing.assert_array_equal(lost, (np.arange(300) >= 100) & (np.arange(300) < 150))
    assert np.all(values[100:150] == values[99])
    assert np.all(times[100:150] == times[99])
    assert times[150] == pytest.approx(0.150)
    # the rig ignored the setpoints while silent: it held where it was
    true_hold = values[150, col(rig, "middle_actuator")]
    assert true_hold == pytest.approx(values[99, col(rig, "middle_actuator")], abs=3e-4)
    assert abs(sp[149, 0] - true_hold) > 1e-3


def test_pressure_drop_slows_and_flags(rig):
    fs = rig.sample_rate_hz
    n = int(0.5 * fs)
    sp = np.zeros((n, 2))
    sp[:, 0] = np.minimum(np.arange(n) / fs / 0.05, 1.0) * 0.004  # 4 mm rise in 50 ms
    nominal = SimulatedRig(rig, {"noise": False})
    base, *_ = run(nominal, sp)
    weak = SimulatedRig(rig, {"noise": False})
    weak.inject_fault("pressure_drop", "middle", fraction=0.2)  # 60 kN < the 69 kN it carries
    low, _, status, total = run(weak, sp)
    c = col(rig, "middle_actuator")
    assert base[-1, c] == pytest.approx(0.004, rel=0.01)
    assert low[:, c].max() < 5e-4  # cannot lift the axle load
    assert Status.PRESSURE_LOW in total and bits(status, Status.PRESSURE_LOW).all()
    partial = SimulatedRig(rig, {"noise": False})
    partial.inject_fault("pressure_drop", "middle", fraction=0.5)
    mid, *_ = run(partial, sp)
    rise = [np.argmax(x[:, c] > 0.0036) for x in (base, mid)]
    assert rise[1] > rise[0]  # slower, still gets there
    assert mid[-1, c] == pytest.approx(0.004, rel=0.02)


def test_runaway_moves_the_post_past_its_limit_to_the_end_stop(rig):
    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig, {"noise": False})
    plant.inject_fault("runaway", "middle", at_s=0.1)  # default: 1.5 x the 1 m/s limit
    sp = sine(300)
    values, _, status, _ = run(plant, sp)
    pos = values[:, col(rig, "middle_actuator")]
    lsb = 0.3 / 2**16  # 16-bit over the channel's +/-0.15 m
    speed = np.diff(pos) * fs
    # from the first reading after the onset, 1.5 mm per cycle whatever the command
    np.testing.assert_allclose(speed[101:165], 1.5, atol=lsb * fs)
    stop = rig.actuators[0].stroke_m + plant.settings.actuator.end_stop_margin_m
    on_stop = np.abs(plant.actuator_positions[0]) >= stop - 1e-12
    assert on_stop and abs(pos[-1] - stop) <= lsb
    # no bit until the end stop: the supervisor must see it by its estimates
    flagged = bits(status, Status.ACTUATOR_FAULT)
    first_flag = int(np.argmax(flagged))
    assert not flagged[:first_flag].any() and flagged[first_flag:].all()
    assert abs(pos[first_flag] - stop) <= 2e-3
    assert status[:first_flag].max() == 0
    # the other post follows its command
    rear = values[:, col(rig, "rear_actuator")]
    assert np.abs(rear[100:] - sp[100:, 1]).max() < 1e-3


def test_runaway_at_a_given_velocity_for_a_while(rig):
    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig, {"noise": False})
    plant.inject_fault("runaway", "rear_actuator", at_s=0.05, duration_s=0.02, velocity_m_s=-0.8)
    values, *_ = run(plant, np.zeros((200, 2)))
    pos = values[:, col(rig, "rear_actuator")]
    np.testing.assert_allclose(np.diff(pos)[51:69] * fs, -0.8, atol=0.3 / 2**16 * fs)
    assert pos[70] == pytest.approx(-0.016, abs=2e-4)  # 20 ms at 0.8 m/s
    assert abs(pos[-1]) < 0.5 * abs(pos[70])  # the loop brings it back afterwards


def test_stale_repeats_the_last_frame_while_the_rig_moves_on(rig):
    plant = SimulatedRig(rig)
    plant.inject_fault("stale", at_s=0.1, duration_s=0.05)
    sp = sine(300, amp=0.005, f=3.0)
    values, times, status, total = run(plant, sp)
    assert np.all(values[100:150] == values[99])
    assert np.all(times[100:150] == times[99])
    assert times[150] == pytest.approx(0.150)
    assert total == Status.OK and not status.any()  # no bit: only the heartbeat sees it
    # unlike comm_loss, the rig kept following its setpoints meanwhile
    reference = SimulatedRig(rig)
    ref, *_ = run(reference, sp)
    np.testing.assert_array_equal(values[150:], ref[150:])


def test_out_of_range_reads_past_the_range_unclamped(rig):
    plant = SimulatedRig(rig)
    plant.inject_fault("out_of_range", "rear_actuator", at_s=0.05)
    plant.inject_fault("out_of_range", "middle_load", at_s=0.07, duration_s=0.01, value=-7e5)
    values, _, status, total = run(plant, sine(100))
    c, f = col(rig, "rear_actuator"), col(rig, "middle_load")
    assert np.all(values[50:, c] == 0.15 + 0.1 * 0.3) and np.all(np.abs(values[:50, c]) < 0.01)
    assert np.all(values[70:80, f] == -7e5)
    assert np.all(values[:70, f] > 6e4) and np.all(values[80:, f] > 6e4)
    assert total == Status.OK and not status.any()  # no OUT_OF_RANGE bit, no clamp


def test_out_of_range_needs_a_range(rig):
    rig = rig.model_copy(deep=True)
    rig.channels[0].range = None
    with pytest.raises(ConfigError, match="channel 'front_lvdt' has no range to be out of"):
        SimulatedRig(rig).inject_fault("out_of_range", "front_lvdt")


def test_new_faults_from_settings(rig):
    settings = {
        "noise": False,
        "faults": [
            {"kind": "runaway", "channel": "middle", "at_s": 0.02, "velocity_m_s": 1.2},
            {"kind": "out_of_range", "channel": "rear_accel", "at_s": 0.01, "value": 501.0},
            {"kind": "stale", "at_s": 0.03},
        ],
    }
    plant = SimulatedRig(rig, settings)
    values, times, status, _ = run(plant, np.zeros((40, 2)))
    pos = values[:, col(rig, "middle_actuator")]
    assert pos[29] - pos[21] == pytest.approx(8 * 1.2e-3, abs=1e-5)
    assert np.all(values[10:, col(rig, "rear_accel")] == 501.0)
    assert np.all(times[30:] == times[29]) and not status.any()


def test_faults_from_settings_and_reset_rearms(rig):
    settings = {"faults": [{"kind": "dropout", "channel": "rear_lvdt", "at_s": 0.02}]}
    plant = SimulatedRig(rig, settings)
    _, _, status, _ = run(plant, sine(40))
    flagged = bits(status, Status.SENSOR_FAULT)
    assert flagged[20:].all() and not flagged[:20].any()
    plant.reset()
    _, _, status2, _ = run(plant, sine(40))
    np.testing.assert_array_equal(status, status2)


def test_clear_faults_recovers(rig):
    plant = SimulatedRig(rig)
    plant.inject_fault("nan")
    values, *_ = run(plant, sine(5))
    assert np.all(np.isnan(values))
    plant.clear_faults()
    values, _, _, total = run(plant, sine(5))
    assert np.all(np.isfinite(values)) and total == Status.OK


@pytest.mark.parametrize(
    ("kind", "channel", "params", "match"),
    [
        ("melt", None, {}, "unknown fault kind 'melt'; kinds are nan, stuck"),
        ("nan", "middle_drive", {}, "names channel 'middle_drive', which is not measured"),
        ("stall", "front", {}, "names 'front', which is no actuator"),
        ("comm_loss", "middle_lvdt", {}, "affects the whole rig"),
        ("nan", None, {"fraction": 0.5}, "fault 'nan' takes no parameter fraction"),
        ("pressure_drop", None, {"fraction": 1.5}, "0 <= fraction < 1, got 1.5"),
        ("dropout", None, {"duration_s": -1.0}, "duration_s must be > 0 s, got -1.0"),
        ("runaway", "middle", {"velocity_m_s": 0.0}, "finite and not 0 m/s, got 0.0"),
        ("runaway", None, {"velocity_m_s": float("inf")}, "finite and not 0 m/s, got inf"),
        ("runaway", "middle_lvdt", {}, "names 'middle_lvdt', which is no actuator"),
        ("stale", "rear_load", {}, "fault 'stale' affects the whole rig"),
        ("stale", None, {"value": 1.0}, "fault 'stale' takes no parameter value"),
        (
            "out_of_range",
            "middle_load",
            {"value": 1e5},
            r"value 100000 is inside the range \[-500000, 500000\] of channel 'middle_load'",
        ),
        ("out_of_range", "middle_load", {"value": float("nan")}, "value must be a finite reading"),
    ],
)
def test_bad_fault_requests(rig, kind, channel, params, match):
    plant = SimulatedRig(rig)
    with pytest.raises(ConfigError, match=match):
        plant.inject_fault(kind, channel, **params)


def test_bad_fault_time(rig):
    with pytest.raises(ConfigError, match="at_s must be a time >= 0 s, got nan"):
        SimulatedRig(rig).inject_fault("nan", at_s=float("nan"))


def test_bad_fault_in_settings(rig):
    with pytest.raises(ConfigError, match=r"driver.settings \(sim\): faults.0.kind"):
        SimulatedRig(rig, {"faults": [{"kind": "melt"}]})
