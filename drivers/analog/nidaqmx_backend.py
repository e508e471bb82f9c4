"""NI-DAQmx backend of the analog driver (the optional ``nidaqmx`` package,
``pip install rigctl[nidaqmx]``; the NI-DAQmx runtime for real hardware).

Two hardware-timed continuous tasks on one device:

- an AI task clocked by the device's sample clock at the rig's rate;
- an AO task clocked by the AI task's sample clock (``/<device>/ai/SampleClock``),
  started first so that it waits for that clock: input and output samples
  are simultaneous by construction.

AO regeneration is off (``DONT_ALLOW_REGENERATION``): the card never
replays old setpoints if the controller falls behind, it stops with an
underflow error, which the driver turns into a FAULT. The AO buffer is
primed with ``prefill_samples`` of the hold voltage, which is also the
latency of a setpoint (in samples) through the card.

Only the API surface below is used (nidaqmx >= 1.0): ``nidaqmx.Task``,
``ai_channels.add_ai_voltage_chan``, ``ao_channels.add_ao_voltage_chan``,
``timing.cfg_samp_clk_timing``, ``out_stream.regen_mode``, ``start``,
``stop``, ``close``, ``read``, ``stream_writers.AnalogMultiChannelWriter``,
``stream_readers.AnalogMultiChannelReader``, ``constants`` and
``errors.DaqError``.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Sequence
from typing import Any

import numpy as np

from drivers.base import Status
from rigctl.errors import DriverDependencyError

__all__ = ["NidaqmxBackend", "import_nidaqmx"]


def import_nidaqmx() -> Any:
    """Import ``nidaqmx`` or raise DriverDependencyError naming driver, module and cause."""
    try:
        return importlib.import_module("nidaqmx")
    except ImportError as exc:
        raise DriverDependencyError(
            f"driver 'analog' with backend 'nidaqmx' (module drivers.analog.nidaqmx_backend) "
            f"needs the package 'nidaqmx': {exc}; install it with "
            f"`pip install rigctl[nidaqmx]` (and the NI-DAQmx runtime for hardware)"
        ) from exc


class NidaqmxBackend:
    """Hardware-timed AI and AO tasks on one NI device.

    Parameters
    ----------
    device : str
        Device name (``Dev1``), for the shared sample clock terminal.
    ai_terminals, ao_terminals : sequence of str
        Physical channels (``Dev1/ai0``, ``Dev1/ao0``) in driver order.
    ai_ranges, ao_ranges : sequence of (float, float)
        Voltage range (V) of each channel.
    sample_rate_hz : float
        Sample clock (Hz).
    terminal_config : str
        AI terminal configuration: ``default``, ``rse``, ``nrse``, ``diff``,
        ``pseudo_diff``.
    buffer_samples : int
        Task buffer size per channel (samples).
    prefill_samples : int
        Hold-voltage samples written before start (the AO latency).
    timeout_s : float
        Read and write timeout (s).
    """

    #: The card's sample clock paces the exchange (the loop must not sleep).
    hardware_timed = True
    virtual_time = False
    name = "nidaqmx"

    def __init__(
        self,
        device: str,
        ai_terminals: Sequence[str],
        ai_ranges: Sequence[tuple[float, float]],
        *,
        ao_terminals: Sequence[str],
        ao_ranges: Sequence[tuple[float, float]],
        sample_rate_hz: float,
        terminal_config: str = "default",
        buffer_samples: int = 10000,
        prefill_samples: int = 4,
        timeout_s: float = 1.0,
    ) -> None:
        self.nidaqmx = import_nidaqmx()
        self.device = device
        self.ai_terminals = list(ai_terminals)
        self.ao_terminals = list(ao_terminals)
        self.ai_ranges = list(ai_ranges)
        self.ao_ranges = list(ao_ranges)
        self.sample_rate_hz = float(sample_rate_hz)
        self.terminal_config = terminal_config
        self.buffer_samples = int(buffer_samples)
        self.prefill_samples = int(prefill_samples)
        self.timeout_s = float(timeout_s)
        self.ai_task: Any = None
        self.ao_task: Any = None
        self._writer: Any = None
        self._reader: Any = None

    def _terminal_config(self) -> Any:
        tc = self.nidaqmx.constants.TerminalConfiguration
        return {
            "default": tc.DEFAULT,
            "rse": tc.RSE,
            "nrse": tc.NRSE,
            "diff": tc.DIFF,
            "pseudo_diff": tc.PSEUDO_DIFF,
        }[self.terminal_config]

    def _add_ai(self, task: Any) -> None:
        tc = self._terminal_config()
        for term, (lo, hi) in zip(self.ai_terminals, self.ai_ranges, strict=True):
            task.ai_channels.add_ai_voltage_chan(term, terminal_config=tc, min_val=lo, max_val=hi)

    def read_now(self) -> np.ndarray:
        """One on-demand (untimed) AI sample per channel (V), before the timed
        tasks start: where the actuators are, so the output starts there."""
        with self.nidaqmx.Task("rigctl-ai-initial") as task:
            self._add_ai(task)
            data = task.read()
        return np.atleast_1d(np.asarray(data, dtype=float)).reshape(len(self.ai_terminals))

    def open(self) -> None:
        """Create and configure both tasks (nothing moves yet)."""
        nd = self.nidaqmx
        const = nd.constants
        try:
            self.ai_task = nd.Task("rigctl-ai")
            self._add_ai(self.ai_task)
            self.ai_task.timing.cfg_samp_clk_timing(
                self.sample_rate_hz,
                sample_mode=const.AcquisitionType.CONTINUOUS,
                samps_per_chan=self.buffer_samples,
            )
            self.ao_task = nd.Task("rigctl-ao")
            for term, (lo, hi) in zip(self.ao_terminals, self.ao_ranges, strict=True):
                self.ao_task.ao_channels.add_ao_voltage_chan(term, min_val=lo, max_val=hi)
            self.ao_task.timing.cfg_samp_clk_timing(
                self.sample_rate_hz,
                source=f"/{self.device}/ai/SampleClock",
                sample_mode=const.AcquisitionType.CONTINUOUS,
                samps_per_chan=self.buffer_samples,
            )
            # Never replay old setpoints: an underrun must stop the card, not repeat a drive.
            self.ao_task.out_stream.regen_mode = const.RegenerationMode.DONT_ALLOW_REGENERATION
            self._writer = nd.stream_writers.AnalogMultiChannelWriter(
                self.ao_task.out_stream, auto_start=False
            )
            self._reader = nd.stream_readers.AnalogMultiChannelReader(self.ai_task.in_stream)
        except BaseException:
            self.close()
            raise

    def start(self, hold_volts: np.ndarray) -> None:
        """Prime the AO buffer with the hold voltage (V) and start: AO first
        (it waits for the AI sample clock), then AI."""
        prefill = np.ascontiguousarray(
            np.repeat(np.asarray(hold_volts, dtype=float)[:, None], self.prefill_samples, axis=1)
        )
        self._writer.write_many_sample(prefill, timeout=self.timeout_s)
        self.ao_task.start()
        self.ai_task.start()

    def exchange(self, ao_volts: np.ndarray, ai_volts: np.ndarray, active: bool) -> Status:
        """Write ``ao_volts`` (n_ao, n) and read ``ai_volts`` (n_ai, n), blocking
        on the card's clock. DAQmx errors propagate (the driver makes them a FAULT)."""
        self._writer.write_many_sample(ao_volts, timeout=self.timeout_s)
        self._reader.read_many_sample(
            ai_volts, number_of_samples_per_channel=ai_volts.shape[1], timeout=self.timeout_s
        )
        return Status.OK

    def stop(self) -> None:
        for task in (self.ai_task, self.ao_task):
            if task is not None:
                with contextlib.suppress(Exception):
                    task.stop()

    def close(self) -> None:
        """Stop and release both tasks. Safe to call more than once."""
        self.stop()
        for attr in ("ai_task", "ao_task"):
            task = getattr(self, attr)
            setattr(self, attr, None)
            if task is not None:
                with contextlib.suppress(Exception):
                    task.close()
        self._writer = self._reader = None
