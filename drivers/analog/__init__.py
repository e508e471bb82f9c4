"""Analog I/O driver of the rig: calibrations (:mod:`drivers.analog.calibration`),
the driver (:mod:`drivers.analog.driver`) and its DAQ backends (simulated:
:mod:`drivers.analog.sim_daq`; NI-DAQmx: :mod:`drivers.analog.nidaqmx_backend`,
imported only when used)."""

from drivers.analog.calibration import Calibration, default_calibration
from drivers.analog.driver import ANALOG_BACKENDS, AnalogDriver, AnalogSettings

__all__ = [
    "ANALOG_BACKENDS",
    "AnalogDriver",
    "AnalogSettings",
    "Calibration",
    "default_calibration",
]
