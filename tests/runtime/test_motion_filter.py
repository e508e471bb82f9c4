"""The velocity and acceleration estimator of the supervisor (rigctl/runtime/motion.py)
against its documented transfer functions, noise gains, delays and step
response, computed independently (scipy filters, closed forms, Monte Carlo)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from rigctl.runtime.motion import MotionFilter

FS = 1000.0


def _estimates(mf, z, x0=None):
    """Run the estimator one reading at a time (the per-cycle recursion),
    keeping every estimate."""
    x, v, a = (z[0] if x0 is None else x0), 0.0, 0.0
    vs, as_ = [], []
    for zk in z:
        x, v, a = mf.run([float(zk)], (x, v, a), math.inf, math.inf)
        vs.append(v)
        as_.append(a)
    return np.array(vs), np.array(as_)


@pytest.mark.parametrize("fc", [20.0, 60.0, 150.0])
def test_estimates_are_the_documented_filters(fc):
    """v = (1-p)^2/(1-p z^-1)^2 applied to first differences / T, and a =
    (1-p)^3/(1-p z^-1)^3 applied to second differences / T^2."""
    mf = MotionFilter(fc, FS)
    p = mf.pole
    rng = np.random.default_rng(3)
    z = np.r_[np.zeros(5), np.cumsum(rng.normal(0, 1e-3, 2000))]  # at rest, then moving
    v, a = _estimates(mf, z)
    d1 = np.diff(z, prepend=z[0]) * FS
    d2 = np.diff(d1, prepend=0.0) * FS
    v_ref = lfilter([(1 - p) ** 2], np.convolve([1, -p], [1, -p]), d1)
    a_ref = lfilter([(1 - p) ** 3], np.convolve(np.convolve([1, -p], [1, -p]), [1, -p]), d2)
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-9 * np.abs(v_ref).max())
    np.testing.assert_allclose(a, a_ref, rtol=0, atol=1e-9 * np.abs(a_ref).max())


def test_noise_gains_match_monte_carlo_and_beat_differences():
    mf = MotionFilter(60.0, FS)
    sigma = 1e-4  # 0.1 mm RMS, white
    z = np.random.default_rng(7).normal(0.0, sigma, 200_000)
    v, a = _estimates(mf, z, x0=0.0)
    v, a = v[1000:], a[1000:]  # past the start
    assert np.std(v) == pytest.approx(mf.velocity_noise_gain() * sigma, rel=0.02)
    assert np.std(a) == pytest.approx(mf.acceleration_noise_gain() * sigma, rel=0.02)
    # the figures of the module docstring, and how much less than the differences
    assert mf.velocity_noise_gain() == pytest.approx(114, abs=1)
    assert mf.acceleration_noise_gain() == pytest.approx(36_700, rel=0.005)
    assert np.std(np.diff(z)) * FS == pytest.approx(math.sqrt(2) * FS * sigma, rel=0.01)
    assert mf.velocity_noise_gain() < math.sqrt(2) * FS / 12
    assert mf.acceleration_noise_gain() < math.sqrt(6) * FS**2 / 60


def test_no_overshoot_beyond_the_largest_difference():
    """Positive weights summing to one: without noise the estimate stays within
    the largest first (second) difference of the motion, whatever the motion."""
    mf = MotionFilter(60.0, FS)
    rng = np.random.default_rng(11)
    for _ in range(20):
        # steps, ramps and bursts of velocity: the cases that make filters ring
        dv = np.repeat(rng.normal(0, 0.5, 40), rng.integers(1, 60, 40))
        z = np.cumsum(dv) / FS
        v, a = _estimates(mf, z, x0=0.0)
        d1 = np.diff(z, prepend=0.0) * FS
        d2 = np.diff(d1, prepend=0.0) * FS
        assert np.abs(v).max() <= np.abs(d1).max() * (1 + 1e-12)
        assert np.abs(a).max() <= np.abs(d2).max() * (1 + 1e-12)


def test_velocity_step_response_and_cycles_to_trip():
    """A run-away from rest at v_r: the estimate follows the closed form, and
    crosses a fraction of v_r after cycles_to_reach(fraction) moving cycles."""
    mf = MotionFilter(60.0, FS)
    vr = 1.5
    z = np.r_[np.zeros(10), vr / FS * np.arange(1, 41)]  # first moving reading: index 10
    v, _ = _estimates(mf, z, x0=0.0)
    p = mf.pole
    k = np.arange(1, 41)
    np.testing.assert_allclose(v[10:] / vr, 1 - p**k * (1 + k * (1 - p)), rtol=1e-12)
    assert mf.velocity_step_fraction(3) == pytest.approx(v[12] / vr, rel=1e-12)
    n = mf.cycles_to_reach(1.2 / vr)
    assert v[10 + n - 1] > 1.2 > v[10 + n - 2]
    assert (mf.cycles_to_reach(0.8), mf.cycles_to_reach(0.6)) == (8, 5)  # the docstring's
    with pytest.raises(ValueError, match=r"fraction must be in \[0, 1\)"):
        mf.cycles_to_reach(1.0)


def test_delays_at_constant_acceleration():
    """Under a constant acceleration c the velocity estimate settles at
    c * (t - velocity delay) and the acceleration estimate at c: the
    documented low-frequency delays."""
    mf = MotionFilter(60.0, FS)
    c = 20.0
    t = np.arange(3000) / FS
    v, a = _estimates(mf, 0.5 * c * t**2, x0=0.0)
    assert a[-1] == pytest.approx(c, rel=1e-9)
    assert t[-1] - v[-1] / c == pytest.approx(mf.velocity_delay_s, rel=1e-6)
    # the acceleration delay: a ramp of acceleration (constant jerk j)
    j = 500.0
    _, a = _estimates(mf, j * t**3 / 6, x0=0.0)
    assert t[-1] - a[-1] / j == pytest.approx(mf.acceleration_delay_s, rel=1e-6)
    assert mf.velocity_delay_s == pytest.approx(4.87e-3, abs=0.01e-3)
    assert mf.acceleration_delay_s == pytest.approx(7.55e-3, abs=0.01e-3)


def test_block_run_stops_at_a_trip_level():
    mf = MotionFilter(60.0, FS)
    z = [1e-3 * k for k in range(50)]  # 1 m/s from rest
    rest = (0.0, 0.0, 0.0)
    assert mf.run(z, rest, 2.0, 1e6) is not None
    assert mf.run(z, rest, 0.9, 1e6) is None
    assert mf.run(z, rest, 2.0, 50.0) is None  # the step's acceleration


@pytest.mark.parametrize("fc", [0.0, -5.0, 500.0, 800.0])
def test_corner_must_be_below_nyquist(fc):
    with pytest.raises(ValueError, match="below the Nyquist frequency 500 Hz"):
        MotionFilter(fc, FS)
