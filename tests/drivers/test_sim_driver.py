"""SimDriver: registry, lifecycle (held when INACTIVE), determinism, the
per-sample and block paths agreeing bit for bit, settings validation."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.base import Capabilities, State, Status, create_driver
from drivers.sim import SimDriver, SimulatedRig
from rigctl.config import load_rig_config
from rigctl.errors import ConfigError, DriverError, DriverStateError


@pytest.fixture
def rig():
    return load_rig_config(env={})


def drive(n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.cumsum(rng.standard_normal((n, 2)), axis=0)
    x -= np.linspace(0, 1, n)[:, None] * x[-1]
    return 0.003 * x / np.abs(x).max()


def per_sample(d: SimDriver, sp: np.ndarray):
    values = np.empty((sp.shape[0], len(d.channels)))
    times = np.empty(sp.shape[0])
    status = Status.OK
    for i in range(sp.shape[0]):
        f = d.exchange(sp[i])
        values[i], times[i] = f.values, f.timestamp
        status |= f.status
    return values, times, status


def col(rig, name: str) -> int:
    return [c.name for c in rig.channels].index(name)


def test_registered_as_sim(rig):
    d = create_driver(rig)
    assert isinstance(d, SimDriver)
    assert d.describe()["driver"] == "sim"
    d.close()


def test_held_when_inactive_and_after_deactivate(rig):
    with SimDriver(rig, {"noise": False}) as d:
        d.configure()
        sp = np.full((200, 2), 0.004)
        values, _, status = per_sample(d, sp)
        assert Status.HELD in status
        assert np.abs(values[:, col(rig, "middle_actuator")]).max() < 1e-9
        d.activate()
        values, _, status = per_sample(d, sp)
        assert Status.HELD not in status
        assert values[-1, col(rig, "middle_actuator")] == pytest.approx(0.004, rel=1e-3)
        d.deactivate()
        values, _, _ = per_sample(d, np.zeros((200, 2)))  # commands home: ignored
        assert values[:, col(rig, "middle_actuator")] == pytest.approx(0.004, rel=2e-3)


def test_fault_state_holds(rig):
    with SimDriver(rig, {"noise": False}) as d:
        d.configure()
        d.activate()
        per_sample(d, np.full((300, 2), 0.002))
        d.fault("test")
        values, _, status = per_sample(d, np.full((100, 2), -0.004))
        assert Status.FAULT in status
        assert values[:, col(rig, "rear_actuator")] == pytest.approx(0.002, rel=2e-3)


def test_timestamps_follow_plant_time(rig):
    with SimDriver(rig) as d:
        d.configure()
        _, times, _ = per_sample(d, np.zeros((5, 2)))
        np.testing.assert_allclose(times, np.arange(5) / rig.sample_rate_hz)
        values = np.empty((5, 9))
        stamps = np.empty(5)
        d.exchange_block(np.zeros((5, 2)), values, stamps)
        np.testing.assert_allclose(stamps, np.arange(5, 10) / rig.sample_rate_hz)
        assert d.frame.timestamp == stamps[-1]


def test_same_seed_bit_identical_other_seed_differs(rig):
    sp = drive(500)
    runs = []
    for seed in (7, 7, 8):
        with SimDriver(rig, {"seed": seed}) as d:
            d.configure()
            d.activate()
            runs.append(per_sample(d, sp)[0])
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])


@pytest.mark.parametrize("rate", [100.0, 1000.0, 2048.0])
def test_block_and_per_sample_bit_identical(rig, rate):
    r = rig.model_copy(update={"sample_rate_hz": rate})
    sp = drive(700)
    with SimDriver(r) as a, SimDriver(r) as b:
        for d in (a, b):
            d.configure()
            d.activate()
        ref, ref_t, ref_status = per_sample(a, sp)
        values = np.empty_like(ref)
        stamps = np.empty(sp.shape[0])
        status = Status.OK
        for lo, hi in ((0, 1), (1, 300), (300, 333), (333, 700)):  # uneven blocks
            status |= b.exchange_block(sp[lo:hi], values[lo:hi], stamps[lo:hi])
    assert np.array_equal(ref, values)
    assert np.array_equal(ref_t, stamps)
    assert status == ref_status


def test_plant_step_measure_interface(rig):
    """The interface the CAN emulator and the simulated DAQ use."""
    plant = SimulatedRig(rig, {"seed": 1})
    out = np.empty(plant.n_channels)
    readings = []
    for i in range(20):
        plant.step(np.array([0.001 * i / 20, 0.0]), True)
        assert plant.measure(out) == Status.OK
        readings.append(out.copy())
    assert plant.time_s == pytest.approx(20 / rig.sample_rate_hz)
    with SimDriver(rig, {"seed": 1}) as d:
        d.configure()
        d.activate()
        sp = np.column_stack([0.001 * np.arange(20) / 20, np.zeros(20)])
        np.testing.assert_array_equal(per_sample(d, sp)[0], np.array(readings))


def test_reset_refused_while_the_rig_reports_a_fault(rig):
    with SimDriver(rig) as d:
        d.configure()
        d.inject_fault("comm_loss", duration_s=0.01)
        frame = d.exchange(np.zeros(2))
        assert Status.COMM_LOST in frame.status
        d.fault("heartbeat lost")
        with pytest.raises(DriverStateError, match="still reports COMM_LOST"):
            d.reset()
        per_sample(d, np.zeros((20, 2)))  # the 10 ms loss ends
        d.reset()
        assert d.state is State.INACTIVE


def test_inject_fault_needs_a_configured_driver(rig):
    d = SimDriver(rig)
    with pytest.raises(DriverStateError, match="not configured"):
        d.inject_fault("nan")


def test_bad_block_shapes_fault_the_driver(rig):
    with SimDriver(rig) as d:
        d.configure()
        status = d.exchange_block(np.zeros((4, 3)), np.empty((4, 9)), np.empty(4))
        assert Status.FAULT in status
        assert d.state is State.FAULT
        assert "exchange_block needs setpoints (4, 2)" in d.fault_reason
    with SimDriver(rig) as d:
        values = np.zeros((2, 9))
        assert d.exchange_block(np.zeros((2, 2)), values, np.empty(2)) == Status.FAULT
        assert np.all(np.isnan(values))


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"seeed": 1}, r"driver.settings \(sim\): seeed: Extra inputs are not permitted"),
        ({"nonlinear": "maybe"}, r"nonlinear: Input should be a valid boolean"),
        ({"noise": -1.0}, "noise scale must be 0 <= value <= 1000, got -1.0"),
        ({"actuator": {"bandwidth_hz": 70}}, r"bandwidth_hz \(70.0\) must be below 0.8 x valve_hz"),
        ({"actuator": {"valve_damping": 0.05}}, "resonates"),
        ({"actuator": {"force_capacity_n": 5e4}}, "cannot carry the static wheel loads"),
        ({"suspension": {"friction_n": 5e4}}, "too abrupt for a 1 ms step"),
        (
            {"sensors": {"middle_lvdtt": {"noise_std": 1e-5}}},
            r"unknown channels \['middle_lvdtt'\]",
        ),
        ({"sensors": {"middle_lvdt": {"bits": 40}}}, r"sensors.middle_lvdt.bits"),
    ],
)
def test_bad_settings(rig, settings, match):
    with pytest.raises(ConfigError, match=match):
        SimDriver(rig, settings)


def test_rig_the_sim_cannot_represent(rig):
    three = rig.model_dump()
    three["actuators"].append(
        {**three["actuators"][1], "name": "extra", "drive_channel": "extra_drive"}
    )
    from rigctl.config import RigConfig

    r = RigConfig.model_validate(three)
    with pytest.raises(ConfigError, match="the simulated rig has two posts"):
        SimulatedRig(r)
    no_tyres = rig.model_copy(
        update={"vehicle": rig.vehicle.model_copy(update={"tyre_stiffness_n_m": None})}
    )
    with pytest.raises(ConfigError, match="needs unsprung_mass_kg and tyre_stiffness_n_m"):
        SimulatedRig(no_tyres)


def test_reconfigure_after_cleanup_starts_from_rest(rig):
    with SimDriver(rig, {"noise": False}) as d:
        d.configure()
        d.activate()
        per_sample(d, np.full((500, 2), 0.003))
        d.deactivate()
        d.cleanup()
        d.configure()
        v, t, _ = per_sample(d, np.zeros((2, 2)))
        assert t[0] == 0.0
        assert v[0, col(rig, "middle_actuator")] == 0.0


def test_sensor_settings_apply(rig):
    settings = {"noise": False, "sensors": {"front_lvdt": {"offset": 0.001, "bits": 8}}}
    with SimDriver(rig, settings) as d:
        d.configure()
        v, _, _ = per_sample(d, np.zeros((3, 2)))
    lsb = 0.4 / 2**8
    assert v[:, col(rig, "front_lvdt")] == pytest.approx(np.round((0.001 + 0.2) / lsb) * lsb - 0.2)
    assert v[0, col(rig, "rear_lvdt")] == 0.0


def test_noise_scale(rig):
    stds = []
    for scale in (1.0, 4.0):
        with SimDriver(rig, {"noise": scale, "default_bits": 0}) as d:
            d.configure()
            v, _, _ = per_sample(d, np.zeros((3000, 2)))
            stds.append(v[:, col(rig, "middle_load")].std())
    assert stds[0] == pytest.approx(50.0, rel=0.1)
    assert stds[1] / stds[0] == pytest.approx(4.0, rel=1e-6)


@pytest.mark.parametrize("block", [False, True])
def test_non_finite_setpoint_faults_without_touching_the_plant(rig, block):
    with SimDriver(rig) as d:
        d.configure()
        d.activate()
        per_sample(d, np.zeros((10, 2)))
        before = d.plant.state
        sp = np.array([[0.0, np.nan]])
        if block:
            status = d.exchange_block(sp, np.empty((1, 9)), np.empty(1))
        else:
            status = d.exchange(sp[0]).status
        assert Status.FAULT in status
        assert d.state is State.FAULT
        assert "non-finite setpoint nan for actuator 'rear'" in d.fault_reason
        np.testing.assert_array_equal(d.plant.state, before)
        d.reset()
        v, _, _ = per_sample(d, np.zeros((3, 2)))
        assert np.all(np.isfinite(v))


def test_declares_the_capabilities_of_a_simulation(rig):
    caps = SimDriver(rig).capabilities
    assert caps == Capabilities(virtual_time=True, rewind=True, state_snapshot=True)


def test_state_snapshot_restores_the_run_bit_for_bit(rig):
    """The saved state holds everything that shapes later readings (state
    vector, delay line, noise generator, faults): after a restore the same
    setpoints give the same readings, noise included, as after the snapshot."""
    sp = drive(600)
    d = SimDriver(rig)
    d.configure()
    d.activate()
    per_sample(d, sp[:300])
    d.inject_fault("dropout", "rear_lvdt", at_s=0.45)
    saved = d.snapshot_state()
    assert isinstance(saved, bytes)
    first, t1, s1 = per_sample(d, sp[300:])
    d.restore_state(saved)
    again, t2, s2 = per_sample(d, sp[300:])
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(t1, t2)
    assert s1 == s2 and Status.SENSOR_FAULT in s1  # the fault came back with the state
    other = SimDriver(rig)  # a fresh rig does not give these readings: the test can fail
    other.configure()
    other.activate()
    fresh, _, _ = per_sample(other, sp[300:])
    assert not np.array_equal(fresh, first)
    d.close()
    other.close()


def test_restore_state_refuses_what_is_not_a_saved_sim(rig):
    import pickle

    d = SimDriver(rig)
    with pytest.raises(DriverStateError, match="not configured"):
        d.restore_state(b"")
    d.configure()
    with pytest.raises(DriverError, match="cannot read the saved rig state"):
        d.restore_state(b"not a pickle")
    with pytest.raises(DriverError, match="holds a dict, not a simulated rig"):
        d.restore_state(pickle.dumps({"x": 1}))
    d.close()
