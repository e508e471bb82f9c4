"""The NI-DAQmx backend of the analog driver against mocks specced from the
real ``nidaqmx`` classes (``pip install nidaqmx``: it installs without the NI
runtime). Skipped when the package is missing."""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest

from drivers.analog import AnalogDriver
from drivers.base import Capabilities, State, Status
from rigctl.errors import ConfigError

nidaqmx = pytest.importorskip("nidaqmx", reason="nidaqmx not installed (pip install nidaqmx)")
from nidaqmx.stream_readers import AnalogMultiChannelReader  # noqa: E402
from nidaqmx.stream_writers import AnalogMultiChannelWriter  # noqa: E402
from nidaqmx.task import InStream, OutStream, Timing  # noqa: E402
from nidaqmx.task.collections import AIChannelCollection, AOChannelCollection  # noqa: E402

#: The real class, kept before any test patches ``nidaqmx.Task``.
REAL_TASK = nidaqmx.Task


@pytest.fixture
def rig(analog_rig):
    return analog_rig


HW = {
    "backend": "nidaqmx",
    "device": "Dev2",
    "ao_calibration": {"middle": {"gain": 0.01}, "rear": {"gain": 0.01}},
}


class FakeCard:
    """Mocks specced from the real nidaqmx classes, recording what the backend does."""

    def __init__(self, ai_volts: float = 1.0) -> None:
        self.tasks: list = []
        self.events: list[str] = []
        self.ai_volts = ai_volts
        self.writer = mock.create_autospec(AnalogMultiChannelWriter, instance=True)
        self.reader = mock.create_autospec(AnalogMultiChannelReader, instance=True)
        self.written: list[np.ndarray] = []
        self.writer.write_many_sample.side_effect = self._write
        self.reader.read_many_sample.side_effect = self._read

    def _write(self, data, timeout=10.0):
        self.written.append(np.array(data))
        return data.shape[1]

    def _read(self, data, number_of_samples_per_channel=-1, timeout=10.0):
        data[:] = self.ai_volts
        return number_of_samples_per_channel

    def task(self, new_task_name=""):
        t = mock.create_autospec(REAL_TASK, instance=True)
        t.name = new_task_name
        t.ai_channels = mock.create_autospec(AIChannelCollection, instance=True)
        t.ao_channels = mock.create_autospec(AOChannelCollection, instance=True)
        t.timing = mock.create_autospec(Timing, instance=True)
        t.out_stream = mock.create_autospec(OutStream, instance=True)
        t.in_stream = mock.create_autospec(InStream, instance=True)
        t.__enter__.return_value = t
        t.read.return_value = [self.ai_volts] * 9
        t.start.side_effect = lambda: self.events.append(f"start {new_task_name}")
        self.tasks.append(t)
        return t

    def named(self, name):
        return next(t for t in self.tasks if t.name == name)

    def patches(self):
        return (
            mock.patch("nidaqmx.Task", side_effect=self.task),
            mock.patch("nidaqmx.stream_writers.AnalogMultiChannelWriter", return_value=self.writer),
            mock.patch("nidaqmx.stream_readers.AnalogMultiChannelReader", return_value=self.reader),
        )


@pytest.fixture
def card():
    c = FakeCard()
    p1, p2, p3 = c.patches()
    with p1, p2, p3:
        yield c


def test_nidaqmx_tasks_are_hardware_timed_without_regeneration(hw_rig, card):
    with AnalogDriver(hw_rig, HW) as drv:
        assert drv.capabilities == Capabilities(hardware_timed=True)  # the card's clock
        drv.configure()
        ai, ao = card.named("rigctl-ai"), card.named("rigctl-ao")
        const = nidaqmx.constants
        terms = [c.args[0] for c in ai.ai_channels.add_ai_voltage_chan.call_args_list]
        assert terms == [f"Dev2/ai{i}" for i in range(9)]
        assert [c.args[0] for c in ao.ao_channels.add_ao_voltage_chan.call_args_list] == [
            "Dev2/ao0",
            "Dev2/ao1",
        ]
        ai.timing.cfg_samp_clk_timing.assert_called_once_with(
            1000.0, sample_mode=const.AcquisitionType.CONTINUOUS, samps_per_chan=10000
        )
        ao.timing.cfg_samp_clk_timing.assert_called_once_with(
            1000.0,
            source="/Dev2/ai/SampleClock",
            sample_mode=const.AcquisitionType.CONTINUOUS,
            samps_per_chan=10000,
        )
        assert ao.out_stream.regen_mode == const.RegenerationMode.DONT_ALLOW_REGENERATION
        assert card.events == ["start rigctl-ao", "start rigctl-ai"]
        # Primed with the hold voltage: the actuators read 1 V = 0.015 m -> 1.5 V at 0.01 m/V.
        prefill = card.written[0]
        assert prefill.shape == (2, 4)
        np.testing.assert_allclose(prefill, 1.5)


def test_nidaqmx_block_exchange_converts_both_ways(hw_rig, card):
    with AnalogDriver(hw_rig, HW) as drv:
        drv.configure()
        drv.activate()
        sp = np.column_stack([np.linspace(0.0, 0.05, 8), np.full(8, -0.02)])
        values = np.zeros((8, 9))
        status = drv.exchange_block(sp, values, np.zeros(8))
        assert status == Status.OK, drv.status_reason
        np.testing.assert_allclose(card.written[-1], sp.T / 0.01)
        # 1 V on every input: lvdt 0.02 m, load 50 kN, actuator 0.015 m, accel 50 m/s^2.
        np.testing.assert_allclose(values[0], [0.02] * 3 + [5e4] * 2 + [0.015] * 2 + [50.0] * 2)


def test_nidaqmx_error_is_a_fault_not_an_exception(hw_rig, card):
    with AnalogDriver(hw_rig, HW) as drv:
        drv.configure()
        drv.activate()
        card.reader.read_many_sample.side_effect = nidaqmx.errors.DaqError(
            "Onboard device memory underflow", -200290
        )
        frame = drv.exchange(np.zeros(2))
        assert Status.FAULT in frame.status and drv.state is State.FAULT
        assert "underflow" in drv.fault_reason
    for name in ("rigctl-ai", "rigctl-ao"):
        card.named(name).close.assert_called_once()
    card.named("rigctl-ai-initial").__exit__.assert_called_once()


def test_nidaqmx_needs_every_calibration(rig, card):
    with pytest.raises(ConfigError, match=r"channel 'front_lvdt' has no calibration"):
        AnalogDriver(rig, HW)


def test_nidaqmx_needs_output_calibrations(hw_rig, card):
    with pytest.raises(ConfigError, match=r"actuator 'middle' has no ao_calibration"):
        AnalogDriver(hw_rig, {"backend": "nidaqmx"})
