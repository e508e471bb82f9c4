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
