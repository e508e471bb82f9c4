"""The analog driver: the whole calibration path on the simulated DAQ, range
flags, lifecycle, and the NI-DAQmx backend against mocks specced from the
real ``nidaqmx`` classes."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from drivers.analog import AnalogDriver
from drivers.analog.sim_daq import SimDaqBackend, quantise
from drivers.base import Capabilities, Status, create_driver
from drivers.sim.plant import SimulatedRig
from rigctl.config import CalibrationConfig
from rigctl.errors import ConfigError, DriverDependencyError

QUIET = {"noise": False, "seed": 3}


@pytest.fixture
def rig(analog_rig):
    return analog_rig


def ramp(n, target=(0.01, -0.01)):
    frac = np.minimum(np.arange(1, n + 1) / n, 1.0)[:, None]
    return frac * np.asarray(target)[None, :]


def test_registry_builds_the_analog_driver_on_the_sim_daq(rig):
    drv = create_driver(rig)
    assert isinstance(drv, AnalogDriver) and isinstance(drv.backend, SimDaqBackend)
    # the simulated DAQ is a simulation: virtual time, not clocked by hardware
    assert drv.capabilities == Capabilities(virtual_time=True)
    assert drv.describe()["capabilities"]["virtual_time"]
    drv.close()


def test_calibration_path_reproduces_the_plant_to_one_adc_step(rig):
    """units -> volts -> (DAC off) -> plant -> volts -> ADC -> units equals the
    plant's own reading to half an ADC step in engineering units."""
    n = 300
    setpoints = ramp(n)
    plant = SimulatedRig(rig, {**QUIET, "default_bits": 0})
    expected = np.zeros((n, len(rig.channels)))
    plant.run_block(setpoints, True, expected, np.zeros(n))
    with AnalogDriver(rig, {"plant": QUIET, "dac_bits": 0, "adc_bits": 16}) as drv:
        drv.configure()
        drv.activate()
        got = np.zeros_like(expected)
        for k in range(n):
            frame = drv.exchange(setpoints[k])
            assert frame.status == Status.OK, drv.status_reason
            got[k] = frame.values
    # Each channel's range spans 20 V over 2^16 - 1 codes.
    lo = np.array([c.range[0] for c in rig.channels])
    hi = np.array([c.range[1] for c in rig.channels])
    half_step = 0.5 * (hi - lo) / 65535
    assert np.all(np.abs(got - expected) <= half_step * (1 + 1e-6))
    assert got[-1, 5] == pytest.approx(0.01, abs=5e-4)


def test_dac_quantisation_reaches_the_plant(rig):
    # 4 bits over +/-10 V for +/-0.15 m: 0.02 m steps; 0.013 m is output as 0.01 m.
    with AnalogDriver(rig, {"plant": QUIET, "dac_bits": 4}) as drv:
        drv.configure()
        drv.activate()
        sp = np.tile([0.013, 0.0], (1500, 1))
        values = np.zeros((1500, len(rig.channels)))
        drv.exchange_block(sp, values, np.zeros(1500))
    levels = -0.15 + np.arange(16) * 0.3 / 15
    nearest = levels[np.argmin(np.abs(levels - 0.013))]
    assert nearest == pytest.approx(0.01)
    assert values[-1, 5] == pytest.approx(nearest, abs=2e-4)


def test_block_exchange_equals_sample_exchange(rig):
    sp = ramp(64, (0.004, 0.006))
    with AnalogDriver(rig, {"plant": QUIET}) as one:
        one.configure()
        one.activate()
        a = np.array([one.exchange(s).values.copy() for s in sp])
    with AnalogDriver(rig, {"plant": QUIET}) as blk:
        blk.configure()
        blk.activate()
        b = np.zeros_like(a)
        ts = np.zeros(64)
        assert blk.exchange_block(sp, b, ts) == Status.OK
    np.testing.assert_array_equal(a, b)
    np.testing.assert_allclose(ts, np.arange(64) / 1000.0)


def test_setpoint_beyond_the_output_is_clamped_and_flagged(rig):
    with AnalogDriver(rig, {"plant": QUIET}) as drv:
        drv.configure()
        drv.activate()
        frame = drv.exchange(np.array([0.2, 0.0]))
        assert Status.OUT_OF_RANGE in frame.status
        assert "clamped" in drv.status_reason and "middle" in drv.status_reason
        frame = drv.exchange(np.array([np.nan, 0.0]))
        assert Status.OUT_OF_RANGE in frame.status


def test_saturated_input_is_out_of_range(rig):
    # 10 V = 50 kN: the static load on the middle post (~69 kN) saturates the ADC.
    rig.channels[3].calibration = CalibrationConfig(gain=5e3)
    with AnalogDriver(rig, {"plant": QUIET}) as drv:
        drv.configure()
        frame = drv.exchange(np.zeros(2))
        assert Status.OUT_OF_RANGE in frame.status
        assert "middle_load" in drv.status_reason
        assert frame.values[3] == pytest.approx(5e4, rel=1e-3)


def test_broken_sensor_reads_at_the_rail(rig):
    with AnalogDriver(rig, {"plant": QUIET}) as drv:
        drv.configure()
        drv.backend.plant.inject_fault("nan", channel="rear_lvdt")
        frame = drv.exchange(np.zeros(2))
        assert Status.OUT_OF_RANGE in frame.status and "rear_lvdt" in drv.status_reason
        assert frame.values[2] == pytest.approx(0.2, rel=1e-3)


def test_inactive_holds_and_deactivate_keeps_the_last_command(rig):
    with AnalogDriver(rig, {"plant": QUIET}) as drv:
        drv.configure()
        v = np.zeros((400, len(rig.channels)))
        assert drv.exchange_block(np.full((400, 2), 0.05), v, np.zeros(400)) == Status.HELD
        assert abs(v[-1, 5]) < 1e-4
        drv.activate()
        drv.exchange_block(ramp(400, (0.01, 0.0)), v, np.zeros(400))
        drv.deactivate()
        drv.exchange_block(np.full((400, 2), -0.05), v, np.zeros(400))
        assert v[-1, 5] == pytest.approx(0.01, abs=3e-4)


def test_unconfigured_exchange_is_a_fault_frame(rig):
    drv = AnalogDriver(rig, {"plant": QUIET})
    v = np.zeros((3, len(rig.channels)))
    assert drv.exchange_block(np.zeros((3, 2)), v, np.zeros(3)) == Status.FAULT
    assert np.isnan(v).all()
    drv.close()


def test_bad_settings(rig):
    with pytest.raises(ConfigError, match=r"analog driver\): backend: Input should be 'sim'"):
        AnalogDriver(rig, {"backend": "labjack"})
    with pytest.raises(ConfigError, match=r"ao: unknown actuator\(s\) \['front'\]"):
        AnalogDriver(rig, {"ao": {"front": "Dev1/ao3"}})


HW_SETTINGS = {
    "backend": "nidaqmx",
    "ao_calibration": {"middle": {"gain": 0.01}, "rear": {"gain": 0.01}},
}


def test_missing_nidaqmx_names_driver_module_and_cause(hw_rig, monkeypatch):
    monkeypatch.setitem(sys.modules, "nidaqmx", None)
    with pytest.raises(
        DriverDependencyError, match=r"driver 'analog'.*drivers\.analog\.nidaqmx_backend.*'nidaqmx'"
    ):
        AnalogDriver(hw_rig, HW_SETTINGS)


def test_quantise_clips_and_rounds():
    v = quantise(np.array([-12.0, 0.3, 12.0]), (-10.0, 10.0), 2)  # levels -10, -3.33, 3.33, 10
    np.testing.assert_allclose(v, [-10.0, 10 / 3, 10.0])
