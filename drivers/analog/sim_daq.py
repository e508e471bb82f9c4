"""Simulated DAQ backend of the analog driver: the simulated rig
(:class:`drivers.sim.plant.SimulatedRig`) wired to a pretend card, so the
whole calibration path runs end to end:

``setpoint (m) -> driver: volts -> DAC (quantised, railed) -> servo
controller: volts -> m -> plant -> sensor: m, N ... -> volts -> ADC
(quantised, clipped at the rails) -> driver: volts -> units``

The "wiring" uses the same calibrations as the driver (a correctly
calibrated rig), so the round trip is exact up to the converters'
quantisation. A reading the plant cannot give (NaN: a broken sensor wire)
reads at the positive rail, as an open input with a pull-up does.

The plant's status word (pressure switch, servo-controller fault relay,
sensor dropouts) is passed through as if wired to the card's digital
inputs; the NI-DAQmx backend has no such inputs yet.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from drivers.analog.calibration import Calibration, CalibrationSet
from drivers.base import Status
from rigctl.config import RigConfig

__all__ = ["SimDaqBackend", "quantise"]


def quantise(volts: np.ndarray, volts_range, bits: int) -> np.ndarray:
    """Converter model: clip to the range and round to ``2**bits`` levels (in place).

    ``volts_range`` is ``(low, high)`` in V, scalars or arrays that broadcast
    against ``volts`` (one range per channel row). ``bits = 0`` only clips.
    """
    lo, hi = volts_range
    np.clip(volts, lo, hi, out=volts)
    if bits > 0:
        step = (np.asarray(hi) - lo) / ((1 << bits) - 1)
        volts -= lo
        volts /= step
        np.round(volts, out=volts)
        volts *= step
        volts += lo
    return volts


class SimDaqBackend:
    """A DAQ card connected to the simulated rig.

    Parameters
    ----------
    rig : RigConfig
        The rig the plant simulates.
    ai_calibrations, ao_calibrations : sequence of Calibration
        The sensors' and the servo inputs' calibrations, in driver order.
    adc_bits, dac_bits : int
        Converter resolutions (bits over each channel's volts range).
    plant_settings : mapping, optional
        Settings of the SimulatedRig. Its own sensor quantisation is off
        unless they set ``default_bits``: the ADC here quantises.
    plant : object, optional
        A plant with the SimulatedRig interface (tests).
    """

    #: The plant advances only when exchanged: the driver may run in virtual time.
    virtual_time = True
    hardware_timed = False
    name = "sim"

    def __init__(
        self,
        rig: RigConfig,
        ai_calibrations: Sequence[Calibration],
        ao_calibrations: Sequence[Calibration],
        *,
        adc_bits: int = 16,
        dac_bits: int = 16,
        plant_settings: Mapping[str, Any] | None = None,
        plant: Any = None,
    ) -> None:
        self.rig = rig
        self.ai = CalibrationSet(ai_calibrations)
        self.ao = CalibrationSet(ao_calibrations)
        self._ai_increasing = self.ai.increasing
        self.adc_bits = int(adc_bits)
        self.dac_bits = int(dac_bits)
        settings = dict(plant_settings or {})
        settings.setdefault("default_bits", 0)
        self.plant_settings = settings
        self.plant = plant
        self._values = np.zeros((0, len(rig.channels)))
        self._setpoints = np.zeros((0, len(rig.actuators)))
        self._times = np.zeros(0)

    def open(self) -> None:
        if self.plant is None:
            from drivers.sim.plant import SimulatedRig

            self.plant = SimulatedRig(self.rig, self.plant_settings)

    def read_now(self) -> None:
        """The plant starts at rest at home: no pre-read needed (the driver holds home)."""
        return None

    def start(self, hold_volts: np.ndarray) -> None:
        """Nothing to prime: the simulated card has no output buffer."""

    def _sensor_volts(self, values: np.ndarray) -> np.ndarray:
        """Sensor output voltages (V) of ``values`` (n_ai, n), before the ADC."""
        ai = self.ai
        volts, clamped = ai.to_volts(values)
        missing = np.isnan(values)
        if clamped.any() or missing.any():
            # Beyond its calibrated range the sensor keeps going (the ADC clips
            # it); NaN is an open input pulled to the positive rail.
            span = ai.volts_high - ai.volts_low
            rail_high = ai.volts_high + 0.01 * span
            rail_low = ai.volts_low - 0.01 * span
            beyond = np.where((values > ai.units_high) == self._ai_increasing, rail_high, rail_low)
            volts = np.where(clamped, beyond, volts)
            volts = np.where(missing, rail_high, volts)
        return volts

    def exchange(self, ao_volts: np.ndarray, ai_volts: np.ndarray, active: bool) -> Status:
        """One block: ``ao_volts`` (n_ao, n) out, ``ai_volts`` (n_ai, n) in."""
        n = ao_volts.shape[1]
        if self._values.shape[0] != n:
            self._values = np.zeros((n, len(self.rig.channels)))
            self._setpoints = np.zeros((n, len(self.rig.actuators)))
            self._times = np.zeros(n)
        dac = quantise(ao_volts.copy(), (self.ao.volts_low, self.ao.volts_high), self.dac_bits)
        self._setpoints[:] = self.ao.to_units(dac).T
        status = Status(
            int(self.plant.run_block(self._setpoints, active, self._values, self._times))
        )
        ai_volts[:] = quantise(
            self._sensor_volts(self._values.T),
            (self.ai.volts_low, self.ai.volts_high),
            self.adc_bits,
        )
        return status

    def stop(self) -> None:
        """Nothing runs between exchanges."""

    def close(self) -> None:
        self.plant = None
