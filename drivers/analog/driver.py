"""The analog driver: actuator setpoints out as voltages, sensors in as
voltages, through per-channel calibrations, on a DAQ backend.

Backends (``[driver.settings] backend``):

``sim`` (default)
    :class:`drivers.analog.sim_daq.SimDaqBackend`, the simulated rig behind a
    pretend card with quantising converters; virtual time.
``nidaqmx``
    :class:`drivers.analog.nidaqmx_backend.NidaqmxBackend`, hardware-timed
    NI-DAQmx tasks (optional dependency ``rigctl[nidaqmx]``).

A backend declares ``virtual_time`` and ``hardware_timed`` (class
attributes); the driver's :class:`~drivers.base.Capabilities` are those.

Calibrations: each measured channel's ``calibration`` (volts -> units) from
the rig file, each actuator's from ``ao_calibration`` (volts -> m). For the
``sim`` backend a missing calibration maps the channel's range (actuators:
their position channel's range, else home +/- 1.5 stroke) onto +/-10 V; for
real hardware every calibration must be given, since a guessed one would
move a real actuator.

Status per cycle: ``OUT_OF_RANGE`` when a setpoint had to be clamped to what
its output can produce, when an input sits at a rail of its converter
(saturated), or when a reading leaves the channel's configured ``range``;
backend errors (a DAQmx underflow, a lost device) become FAULT through the
base class.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from drivers.analog.calibration import Calibration, CalibrationSet, default_calibration
from drivers.base import Capabilities, Frame, RigDriver, State, Status
from rigctl.config import CalibrationConfig, RigConfig, format_validation_error
from rigctl.errors import ConfigError

__all__ = ["ANALOG_BACKENDS", "AnalogDriver", "AnalogSettings"]

ANALOG_BACKENDS = ("sim", "nidaqmx")


class AnalogSettings(BaseModel):
    """``[driver.settings]`` of an analog rig (times in s, voltages in V)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    backend: Literal["sim", "nidaqmx"] = "sim"
    device: str = Field("Dev1", min_length=1, description="DAQ device name")
    ao: dict[str, str] = Field(
        default_factory=dict, description="actuator name -> AO terminal (default <device>/aoN)"
    )
    ao_calibration: dict[str, CalibrationConfig] = Field(
        default_factory=dict, description="actuator name -> volts-to-metres calibration"
    )
    terminal_config: Literal["default", "rse", "nrse", "diff", "pseudo_diff"] = "default"
    buffer_samples: int = Field(
        10000, ge=2, le=10_000_000, description="DAQmx task buffer per channel"
    )
    prefill_samples: int = Field(4, ge=1, le=10_000, description="AO samples primed before start")
    timeout_s: float = Field(1.0, gt=0, le=60.0, description="DAQmx read/write timeout")
    adc_bits: int = Field(16, ge=0, le=32, description="input resolution (rail detection, sim)")
    dac_bits: int = Field(16, ge=0, le=32, description="output resolution (sim)")
    plant: dict[str, Any] = Field(default_factory=dict, description="sim: SimulatedRig settings")


def _parse(settings: Mapping[str, Any]) -> AnalogSettings:
    try:
        return AnalogSettings.model_validate(dict(settings))
    except ValidationError as exc:
        raise ConfigError(
            format_validation_error(exc, "driver.settings (analog driver)", model=AnalogSettings)
        ) from None


class AnalogDriver(RigDriver):
    """Rig driver over analog I/O (see the module docstring).

    Raises
    ------
    ConfigError
        Bad settings, an unknown actuator in ``ao``/``ao_calibration``, a
        missing calibration on real hardware, or a calibration without an inverse.
    DriverDependencyError
        Backend ``nidaqmx`` without the ``nidaqmx`` package.
    """

    driver_name = "analog"

    def __init__(
        self, rig: RigConfig, settings: Mapping[str, Any] | None = None, *, backend: Any = None
    ) -> None:
        super().__init__(rig, settings)
        self.analog_settings = s = _parse(self.settings)
        names = [a.name for a in rig.actuators]
        for what in ("ao", "ao_calibration"):
            unknown = sorted(set(getattr(s, what)) - set(names))
            if unknown:
                raise ConfigError(
                    f"driver.settings (analog driver): {what}: unknown actuator(s) {unknown}; "
                    f"actuators are {', '.join(names)}"
                )
        self.ai_calibrations = CalibrationSet(self._input_calibration(c) for c in rig.channels)
        self.ao_calibrations = CalibrationSet(self._output_calibration(a) for a in rig.actuators)
        self.ai_terminals = [c.address or f"{s.device}/ai{i}" for i, c in enumerate(rig.channels)]
        self.ao_terminals = [
            s.ao.get(a.name, f"{s.device}/ao{i}") for i, a in enumerate(rig.actuators)
        ]
        self._ranges = np.array([c.range if c.range else (-np.inf, np.inf) for c in rig.channels])
        ai_ranges = np.array([cal.volts_range for cal in self.ai_calibrations])
        lsb = (ai_ranges[:, 1] - ai_ranges[:, 0]) / max((1 << s.adc_bits) - 1, 1)
        # At or beyond half a code of a rail the input is saturated.
        self._rail_lo = ai_ranges[:, 0] + 0.5 * lsb
        self._rail_hi = ai_ranges[:, 1] - 0.5 * lsb
        self.backend = backend if backend is not None else self._make_backend()
        # The backend says how it is clocked (a backend that declares neither
        # is taken for software-timed hardware: paced by the loop's wall clock).
        self.capabilities = Capabilities(
            virtual_time=bool(getattr(self.backend, "virtual_time", False)),
            hardware_timed=bool(getattr(self.backend, "hardware_timed", False)),
        )
        self._hold = np.array([a.home_m for a in rig.actuators], dtype=float)
        self._last_setpoints = self._hold.copy()
        self._alloc(1)
        self._one_sp = np.zeros((1, len(self.ao_calibrations)))
        self._one_val = np.zeros((1, len(self.ai_calibrations)))
        self._one_ts = np.zeros(1)
        self._sample_index = 0
        #: Explanation of the non-OK bits of the last exchange ("" when OK).
        self.status_reason = ""

    # -- configuration -------------------------------------------------------------------

    def _input_calibration(self, channel) -> Calibration:
        if channel.calibration is not None:
            return Calibration(channel.calibration, channel.name)
        if self.analog_settings.backend == "sim" and channel.range is not None:
            return default_calibration(channel.range, name=channel.name)
        raise ConfigError(
            f"analog driver: channel {channel.name!r} has no calibration (add "
            f"[channels.calibration] with gain/offset or coefficients in the rig file)"
        )

    def _output_calibration(self, actuator) -> Calibration:
        cfg = self.analog_settings.ao_calibration.get(actuator.name)
        if cfg is not None:
            return Calibration(cfg, actuator.drive_channel)
        if self.analog_settings.backend == "sim":
            pos = self.rig.channel(actuator.position_channel).range
            span = 1.5 * actuator.stroke_m
            rng = pos if pos is not None else (actuator.home_m - span, actuator.home_m + span)
            return default_calibration(rng, name=actuator.drive_channel)
        raise ConfigError(
            f"analog driver: actuator {actuator.name!r} has no ao_calibration (give "
            f"driver.settings.ao_calibration.{actuator.name} = {{gain = ..., offset = ...}} in "
            f"metres per volt: a guessed calibration would move a real actuator)"
        )

    def _make_backend(self):
        s = self.analog_settings
        if s.backend == "nidaqmx":
            from drivers.analog.nidaqmx_backend import NidaqmxBackend

            return NidaqmxBackend(
                s.device,
                self.ai_terminals,
                [c.volts_range for c in self.ai_calibrations],
                ao_terminals=self.ao_terminals,
                ao_ranges=[c.volts_range for c in self.ao_calibrations],
                sample_rate_hz=self.sample_rate,
                terminal_config=s.terminal_config,
                buffer_samples=s.buffer_samples,
                prefill_samples=s.prefill_samples,
                timeout_s=s.timeout_s,
            )
        from drivers.analog.sim_daq import SimDaqBackend

        return SimDaqBackend(
            self.rig,
            self.ai_calibrations,
            self.ao_calibrations,
            adc_bits=s.adc_bits,
            dac_bits=s.dac_bits,
            plant_settings=s.plant,
        )

    def _alloc(self, n: int) -> None:
        self._ai = np.zeros((len(self.ai_calibrations), n))

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d.update(backend=self.analog_settings.backend, ai=self.ai_terminals, ao=self.ao_terminals)
        return d

    # -- lifecycle -------------------------------------------------------------------------

    def _on_configure(self) -> None:
        self._sample_index = 0
        self.backend.open()
        try:
            self._hold[:] = [a.home_m for a in self.rig.actuators]
            volts = self.backend.read_now()
            if volts is not None:
                names = [c.name for c in self.rig.channels]
                for j, a in enumerate(self.rig.actuators):
                    i = names.index(a.position_channel)
                    pos = float(self.ai_calibrations[i].to_units(volts[i]))
                    if np.isfinite(pos):
                        self._hold[j] = pos
            self._last_setpoints[:] = self._hold
            self.backend.start(self._volts(self._hold[None, :])[0][:, 0].copy())
        except BaseException:
            self.backend.close()
            raise

    def _on_deactivate(self) -> None:
        # Hold where the last command put the actuators: no step on deactivation.
        self._hold[:] = self._last_setpoints

    def _on_error(self, reason: str) -> None:
        self._hold[:] = self._last_setpoints

    def _on_cleanup(self) -> None:
        self.backend.stop()
        self.backend.close()

    def _on_close(self) -> None:
        self.backend.close()

    # -- conversions -------------------------------------------------------------------------

    def _volts(self, setpoints: np.ndarray) -> tuple[np.ndarray, int]:
        """(n_ao, n) voltages of (n, n_ao) setpoints (m), and a bit mask of the
        actuators whose setpoint was clamped (or not finite)."""
        sp = setpoints.T
        volts, clamped = self.ao_calibrations.to_volts(sp)
        finite = np.isfinite(sp)
        if not finite.all():
            # A non-finite command holds the previous output rather than jump.
            hold = self.ao_calibrations.to_volts(self._last_setpoints[:, None])[0]
            volts = np.where(finite, volts, hold)
        bad = (clamped | ~finite).any(axis=1)
        mask = 0
        if bad.any():
            for j in np.flatnonzero(bad):
                mask |= 1 << int(j)
        return np.ascontiguousarray(volts), mask

    # -- real time ---------------------------------------------------------------------------

    def _exchange(self, setpoints: np.ndarray, frame: Frame, active: bool) -> Status:
        self._one_sp[0] = setpoints
        status = self._exchange_block(self._one_sp, self._one_val, self._one_ts, active)
        frame.values[:] = self._one_val[0]
        frame.timestamp = float(self._one_ts[0])
        return status

    def exchange_block(
        self, setpoints: np.ndarray, values: np.ndarray, timestamps: np.ndarray
    ) -> Status:
        """Exchange ``n`` samples in one hardware transfer (see
        :meth:`RigDriver.exchange_block`). Called in the real-time loop; never
        raises for a backend failure (FAULT instead)."""
        state = self.state
        if state is State.UNCONFIGURED:
            values[:] = np.nan
            self.frame.status = Status.FAULT
            return Status.FAULT
        try:
            status = self._exchange_block(setpoints, values, timestamps, state is State.ACTIVE)
        except Exception as exc:
            self._enter_fault(f"exchange failed: {type(exc).__name__}: {exc}")
            values[:] = np.nan
            self.frame.status = Status.FAULT
            return Status.FAULT
        if self.state is State.FAULT:
            status |= Status.FAULT
        elif self.state is not State.ACTIVE:
            status |= Status.HELD
        self.frame.values[:] = values[-1]
        self.frame.timestamp = float(timestamps[-1])
        self.frame.status = status
        return status

    def _exchange_block(
        self, setpoints: np.ndarray, values: np.ndarray, timestamps: np.ndarray, active: bool
    ) -> Status:
        n = setpoints.shape[0]
        if self._ai.shape[1] != n:
            self._alloc(n)
        reasons = []
        status = Status.OK
        if active:
            ao, clamped = self._volts(setpoints)
            if clamped:
                status |= Status.OUT_OF_RANGE
                reasons.append(
                    "setpoint outside the output range (clamped): "
                    + ", ".join(
                        a.name for j, a in enumerate(self.rig.actuators) if clamped >> j & 1
                    )
                )
            last = setpoints[-1]
            ok = np.isfinite(last)
            self._last_setpoints[ok] = last[ok]
        else:
            ao, _ = self._volts(np.broadcast_to(self._hold, setpoints.shape))
        ai = self._ai
        status |= self.backend.exchange(ao, ai, active)
        railed = (ai <= self._rail_lo[:, None]) | (ai >= self._rail_hi[:, None])
        values[:] = self.ai_calibrations.to_units(ai).T
        lo, hi = self._ranges[:, 0], self._ranges[:, 1]
        outside = (values < lo) | (values > hi)
        if railed.any() or outside.any():
            status |= Status.OUT_OF_RANGE
            bad = railed.any(axis=1) | outside.any(axis=0)
            reasons.append(
                "input saturated or outside its range: "
                + ", ".join(c.name for i, c in enumerate(self.channels) if bad[i])
            )
        timestamps[:] = (self._sample_index + np.arange(n)) * self.period_s
        self._sample_index += n
        self.status_reason = "; ".join(reasons)
        return status
