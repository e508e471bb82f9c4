"""Fixtures shared by the driver tests."""

from __future__ import annotations

import pytest

from rigctl.config import CalibrationConfig, load_rig_config


@pytest.fixture
def analog_rig():
    """The default rig with the analog driver selected."""
    return load_rig_config(env={}, overrides={"driver.name": "analog"})


@pytest.fixture
def hw_rig(analog_rig):
    """The analog rig with an explicit calibration on every channel (+/-10 V
    spanning the channel's range), as the NI-DAQmx backend requires."""
    for c in analog_rig.channels:
        lo, hi = c.range
        c.calibration = CalibrationConfig(gain=(hi - lo) / 20.0, offset=(hi + lo) / 2)
    return analog_rig
