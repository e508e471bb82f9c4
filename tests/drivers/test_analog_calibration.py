"""Channel calibrations: linear and polynomial, their inverses, clamping and
the monotonic check."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.analog.calibration import Calibration, default_calibration
from rigctl.config import CalibrationConfig
from rigctl.errors import ConfigError


def test_linear_both_ways():
    cal = Calibration(CalibrationConfig(gain=0.02, offset=0.001), "middle_lvdt")
    np.testing.assert_allclose(cal.to_units([-10.0, 0.0, 5.0]), [-0.199, 0.001, 0.101])
    volts, clamped = cal.to_volts(np.array([0.101, -0.199]))
    np.testing.assert_allclose(volts, [5.0, -10.0])
    assert not clamped.any()
    assert cal.units_range == pytest.approx((-0.199, 0.201))


def test_negative_gain_is_a_decreasing_calibration():
    cal = Calibration(CalibrationConfig(gain=-5e4, volts_range=(-10, 10)), "rear_load")
    assert not cal.increasing
    assert cal.units_range == (-5e5, 5e5)
    volts, _ = cal.to_volts(1e5)
    assert float(volts) == pytest.approx(-2.0)


def test_out_of_range_values_are_clamped_and_flagged():
    cal = Calibration(CalibrationConfig(gain=0.015, volts_range=(-10, 10)), "middle_drive")
    volts, clamped = cal.to_volts(np.array([0.2, -0.2, 0.1, np.nan]))
    np.testing.assert_allclose(volts[:3], [10.0, -10.0, 0.1 / 0.015])
    assert clamped.tolist() == [True, True, False, False]
    assert np.isnan(volts[3])


def test_cubic_inverse_matches_the_analytic_root():
    # u = v + 0.01 v^3 is strictly increasing; for u = 2 the real root of
    # 0.01 v^3 + v - 2 = 0 is found in closed form (Cardano).
    cal = Calibration(
        CalibrationConfig(type="polynomial", coefficients=(0.0, 1.0, 0.0, 0.01)), "accel"
    )
    p, q = 100.0, -200.0
    disc = np.sqrt((q / 2) ** 2 + (p / 3) ** 3)
    exact = np.cbrt(-q / 2 + disc) + np.cbrt(-q / 2 - disc)
    volts, clamped = cal.to_volts(2.0)
    assert float(volts) == pytest.approx(exact, abs=1e-12) and not clamped
    assert float(cal.to_units(volts)) == pytest.approx(2.0, abs=1e-12)


@settings(max_examples=80, deadline=None)
@given(st.floats(-9.99, 9.99))
def test_polynomial_round_trip(v):
    cal = Calibration(
        CalibrationConfig(type="polynomial", coefficients=(0.3, -2.0, 0.02, -0.003)), "x"
    )
    volts, clamped = cal.to_volts(cal.to_units(v))
    assert not clamped
    assert float(volts) == pytest.approx(v, abs=1e-9)


def test_non_monotonic_polynomial_is_refused():
    with pytest.raises(ConfigError, match=r"'middle_load'.*not strictly monotonic.*zero at 0 V"):
        Calibration(
            CalibrationConfig(type="polynomial", coefficients=(0.0, 0.0, 1.0)), "middle_load"
        )


def test_monotonic_within_a_narrow_range_is_accepted():
    # u = v^2 has its turning point at 0 V: fine over (1, 5) V.
    cal = Calibration(
        CalibrationConfig(type="polynomial", coefficients=(0.0, 0.0, 1.0), volts_range=(1.0, 5.0)),
        "x",
    )
    volts, _ = cal.to_volts(np.array([4.0, 9.0]))
    np.testing.assert_allclose(volts, [2.0, 3.0], atol=1e-12)


def test_constant_polynomial_is_refused():
    with pytest.raises(ConfigError, match=r"constant over volts_range"):
        Calibration(CalibrationConfig(type="polynomial", coefficients=(3.0, 0.0)), "x")


def test_polynomial_without_coefficients_is_refused():
    # The config model refuses this too; a config built without validation must not slip through.
    cfg = CalibrationConfig.model_construct(type="polynomial", coefficients=None)
    with pytest.raises(ConfigError, match=r"calibration of 'x': a polynomial needs coefficients"):
        Calibration(cfg, "x")


def test_config_rejects_a_linear_zero_gain():
    with pytest.raises(ValueError, match=r"non-zero 'gain'"):
        CalibrationConfig(gain=0.0)


def test_default_calibration_maps_the_range_on_the_volts():
    cal = default_calibration((-0.2, 0.2), name="front_lvdt")
    np.testing.assert_allclose(cal.to_units([-10.0, 10.0]), [-0.2, 0.2])
    cal = default_calibration((0.0, 5e5), (0.0, 10.0), name="load")
    assert float(cal.to_volts(2.5e5)[0]) == pytest.approx(5.0)


def test_calibration_set_converts_blocks_like_each_channel():
    from drivers.analog.calibration import CalibrationSet

    cals = [
        Calibration(CalibrationConfig(gain=0.02, offset=0.001), "lvdt"),
        Calibration(
            CalibrationConfig(type="polynomial", coefficients=(0.0, 1.0, 0.0, 0.01)), "cubic"
        ),
        Calibration(CalibrationConfig(gain=-5e4, volts_range=(-5.0, 5.0)), "load"),
    ]
    cs = CalibrationSet(cals)
    volts = np.array([np.linspace(-10, 10, 7), np.linspace(-10, 10, 7), np.linspace(-5, 5, 7)])
    units = cs.to_units(volts)
    for i, c in enumerate(cals):
        np.testing.assert_allclose(units[i], c.to_units(volts[i]))
    back, clamped = cs.to_volts(units)
    np.testing.assert_allclose(back, volts, atol=1e-9)
    assert not clamped.any()
    beyond = units.copy()
    beyond[:, 0] *= 2.0  # the first column beyond every range
    back, clamped = cs.to_volts(beyond)
    assert clamped[:, 0].all() and not clamped[:, 1:].any()
    # The load channel is decreasing: +5e5 N clamps to its top, 2.5e5 N at -5 V.
    np.testing.assert_allclose(back[:, 0], [-10.0, -10.0, -5.0])
