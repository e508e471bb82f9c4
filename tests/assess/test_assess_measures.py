"""Road-friendliness measures on synthetic wheel forces whose statistics are
known in closed form, and against an independent computation on the same samples."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from rigctl.assess import WheelForces, assess_wheel_forces, axle_measures
from rigctl.errors import InputError

FS = 1000.0


def _sine(mean: float, amp: float, hz: float = 2.0, seconds: float = 50.0) -> np.ndarray:
    # whole periods, so the sample moments equal the analytic ones
    t = np.arange(round(seconds * FS)) / FS
    return mean + amp * np.sin(2 * np.pi * hz * t + 0.3)


@pytest.mark.parametrize(("mean", "amp"), [(60e3, 6e3), (70e3, 20e3), (50e3, 35e3)])
def test_sinusoidal_force_measures_match_closed_forms(mean, amp):
    m = axle_measures(_sine(mean, amp), mean, FS, liftoff_fraction=0.05)
    assert m.dlc == pytest.approx(amp / math.sqrt(2) / mean, rel=1e-6)
    # E[(mu + A sin)^4] = mu^4 + 3 mu^2 A^2 + 3 A^4 / 8
    fourth = (mean**4 + 3 * mean**2 * amp**2 + 3 * amp**4 / 8) ** 0.25 / mean
    assert m.fourth_power == pytest.approx(fourth, rel=1e-6)
    assert m.peak == pytest.approx(1 + amp / mean, rel=1e-6)
    # the q-quantile of sin at a uniform phase is sin(pi (q - 1/2)), within
    # one sample's phase step (500 samples a period, the same phases each period)
    for q, got in ((0.95, m.p95), (0.99, m.p99)):
        assert got == pytest.approx(
            1 + amp / mean * math.sin(math.pi * (q - 0.5)), abs=amp / mean * 2 * math.pi / 500
        )
    assert m.off_post_s == 0.0


def test_gaussian_force_against_an_independent_computation():
    rng = np.random.default_rng(4)
    static = 65e3
    f = static + 9e3 * rng.standard_normal(200_000)
    m = axle_measures(f, static, FS)
    # independent: scipy's standard deviation, and the moment about zero from
    # scipy's central moments (the binomial expansion about the mean)
    assert m.dlc == pytest.approx(stats.tstd(f, ddof=0) / static, rel=1e-3)
    mu = float(np.mean(f))
    c2, c3, c4 = (float(stats.moment(f, k)) for k in (2, 3, 4))
    raw4 = c4 + 4 * mu * c3 + 6 * mu**2 * c2 + mu**4
    assert m.fourth_power == pytest.approx(raw4**0.25 / static, rel=1e-3)
    # and the analytic value of a normal force: mu^4 + 6 mu^2 s^2 + 3 s^4
    analytic = (static**4 + 6 * static**2 * 9e3**2 + 3 * 9e3**4) ** 0.25 / static
    assert m.fourth_power == pytest.approx(analytic, rel=2e-3)
    assert m.p99 == pytest.approx(1 + 9e3 / static * stats.norm.ppf(0.99), rel=2e-3)


def test_time_off_the_post_and_the_fourth_power_counts_it_as_zero_force():
    mean, amp = 40e3, 80e3
    f = _sine(mean, amp)
    m = axle_measures(f, mean, FS, liftoff_fraction=0.05)
    expected = 0.5 + math.asin((0.05 * mean - mean) / amp) / math.pi
    assert m.off_post_fraction == pytest.approx(expected, abs=1e-3)
    assert m.off_post_s == pytest.approx(expected * f.size / FS, abs=0.05)
    carried = np.clip(f, 0, None)
    assert m.fourth_power == pytest.approx(np.mean(carried**4) ** 0.25 / mean, rel=1e-12)
    assert axle_measures(f, mean, FS, liftoff_fraction=0.0).off_post_fraction == (
        pytest.approx(0.5 + math.asin(-mean / amp) / math.pi, abs=1e-3)
    )


def test_spectrum_names_the_body_and_wheel_hop_peaks_and_load_sharing():
    t = np.arange(round(64 * FS)) / FS
    mid = 60e3 + 5e3 * np.sin(2 * np.pi * 1.75 * t) + 2e3 * np.sin(2 * np.pi * 11.5 * t)
    rear = 66e3 + 5e3 * np.sin(2 * np.pi * 1.75 * t) + 3e3 * np.sin(2 * np.pi * 12.5 * t + 1)
    forces = WheelForces(
        FS, ("middle", "rear"), np.column_stack([mid, rear]), np.array([60e3, 66e3]), np.zeros(2)
    )
    a = assess_wheel_forces(forces)
    mid_m, rear_m = a.axles
    assert mid_m.body_peak_hz == pytest.approx(1.75, abs=0.13)
    assert mid_m.wheel_hop_peak_hz == pytest.approx(11.5, abs=0.13)
    assert rear_m.wheel_hop_peak_hz == pytest.approx(12.5, abs=0.13)
    # band RMS of a sine: amplitude / sqrt 2 (Hann leakage stays in the band)
    assert mid_m.wheel_hop_rms_n == pytest.approx(2e3 / math.sqrt(2), rel=0.02)
    assert mid_m.lsc_mean == pytest.approx(60 / 63, rel=1e-6)
    assert rear_m.lsc_mean == pytest.approx(66 / 63, rel=1e-6)
    inst = mid / ((mid + rear) / 2)
    assert mid_m.lsc_dynamic == pytest.approx(np.std(inst), rel=1e-9)
    d = a.to_dict()
    assert set(d["axles"]) == {"middle", "rear"} and d["axles"]["rear"]["dlc"] == rear_m.dlc


def test_bad_forces_are_refused():
    with pytest.raises(InputError, match="static load"):
        axle_measures(np.ones(10), 0.0, FS)
    with pytest.raises(InputError, match="non-finite"):
        axle_measures(np.array([1.0, np.nan, 1.0]), 1.0, FS)
