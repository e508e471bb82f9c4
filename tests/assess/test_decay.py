"""Free-decay analysis on synthetic decays with noise, whose frequency and
damping are known; the Annex's formula against the exact ratio; friction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rigctl.assess.decay import analyse_decay, annex_damping, exact_damping
from rigctl.errors import InputError

FS = 1000.0


def _decay(
    fn: float,
    zeta: float,
    *,
    amp: float = 0.05,
    offset: float = 0.002,
    noise: float = 0.0,
    seconds: float = 12.0,
    seed: int = 0,
    phase: float = 0.4,
):
    t = np.arange(0, seconds, 1 / FS)
    wn = 2 * np.pi * fn
    wd = wn * math.sqrt(1 - zeta**2)
    x = offset + amp * np.exp(-zeta * wn * t) * np.cos(wd * t + phase)
    return x + noise * np.random.default_rng(seed).standard_normal(t.size), wd / (2 * np.pi)


def test_the_annex_formula_reads_0204_where_the_ratio_is_0200():
    delta = 2 * math.pi * 0.2 / math.sqrt(1 - 0.2**2)  # the decrement of zeta = 0.2
    assert annex_damping(delta) == pytest.approx(0.2041, abs=1e-4)
    assert exact_damping(delta) == pytest.approx(0.2, rel=1e-12)


@pytest.mark.parametrize("zeta", [0.03, 0.1, 0.2, 0.3])
@pytest.mark.parametrize("fn", [1.2, 1.9])
@pytest.mark.parametrize(("noise", "seed"), [(0.0, 0), (2e-4, 1), (5e-4, 2)])
def test_frequency_and_damping_of_noisy_decays(zeta, fn, noise, seed):
    x, fd = _decay(fn, zeta, noise=noise, seed=seed)
    d = analyse_decay(x, FS)
    # noise of up to 1 % of the first amplitude; at zeta = 0.3 three peaks
    # above 5 % of the first are all there is, one pair for the damping
    tol = 0.03 if zeta < 0.25 or noise == 0 else 0.06
    assert d.annex.frequency_hz == pytest.approx(fd, rel=0.01)
    assert d.annex.damping_ratio == pytest.approx(zeta, rel=tol)
    delta = 2 * math.pi * zeta / math.sqrt(1 - zeta**2)
    assert d.annex.damping_annex == pytest.approx(annex_damping(delta), rel=tol)
    # the fit sees the same stretch (a cycle and a half at zeta = 0.3)
    assert d.fit.frequency_hz == pytest.approx(fd, rel=0.005 if tol < 0.05 else 0.015)
    assert d.fit.damping_ratio == pytest.approx(zeta, rel=tol)
    assert d.fit.offset == pytest.approx(0.002, abs=1e-4)
    # the cycles timed and the peaks used are the decay's own
    assert len(d.annex.peak_index) >= 3
    assert all(
        abs(abs(d.signal[i]) - abs(a)) < 0.05 * 0.05
        for i, a in zip(d.annex.peak_index, d.annex.peak_amplitude, strict=True)
    )
    assert d.annex.cycles >= 1.0
    # no friction (nan: too few pairs to separate it)
    assert math.isnan(d.annex.friction_fraction) or d.annex.friction_fraction < 0.1


def test_two_close_modes_the_fit_reports_the_dominant_one():
    # a bounce mode with a smaller pitch mode near it (as the trailer on the rig)
    x1, fd1 = _decay(1.67, 0.044, amp=0.05)
    x2, _ = _decay(2.02, 0.062, amp=0.008, offset=0.0, phase=2.0)
    x = x1 + x2 + 2e-4 * np.random.default_rng(3).standard_normal(x1.size)
    d = analyse_decay(x, FS)
    assert d.fit.frequency_hz == pytest.approx(fd1, rel=0.002)
    assert d.fit.damping_ratio == pytest.approx(0.044, rel=0.03)
    assert sorted(m["frequency_hz"] for m in d.fit.modes) == pytest.approx([fd1, 2.02], rel=0.01)
    # the Annex's method sees the sum: close, not exact
    assert d.annex.frequency_hz == pytest.approx(fd1, rel=0.02)
    assert d.annex.damping_ratio == pytest.approx(0.044, rel=0.15)


@pytest.mark.parametrize(("zeta", "friction"), [(0.05, 0.2), (0.02, 0.5)])
def test_coulomb_friction_takes_a_constant_amplitude_per_cycle(zeta, friction):
    # m x'' + c x' + k x + F sign(x') = 0 (per unit mass); F / k as a deflection
    wn = 2 * np.pi * 1.5
    f_over_k = friction * 1e-3  # m
    eps = 1e-3

    def rhs(_t, s):
        x, v = s
        return [v, -2 * zeta * wn * v - wn**2 * x - wn**2 * f_over_k * np.tanh(v / eps)]

    t = np.arange(0, 12, 1 / FS)
    sol = solve_ivp(rhs, (0, 12), [0.05, 0.0], t_eval=t, rtol=1e-9, atol=1e-12, max_step=1e-3)
    d = analyse_decay(sol.y[0], FS, modes=1)
    # half a cycle about the offset -+F/k: A_(k+1) = q^2 A_k - (1 + q)^2 F/k,
    # q the viscous ratio of a half cycle (4 F / k without viscous damping)
    q = math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert d.annex.friction_loss == pytest.approx((1 + q) ** 2 * f_over_k, rel=0.05)
    assert 0.05 < d.annex.friction_fraction < 0.95


def test_too_short_a_decay_is_refused():
    x, _ = _decay(1.5, 0.05, seconds=0.5)  # less than one cycle
    with pytest.raises(InputError, match="too short"):
        analyse_decay(x, FS)
    x, _ = _decay(1.5, 0.6, seconds=6.0)  # overdamped enough that one peak follows
    with pytest.raises(InputError, match="too short"):
        analyse_decay(x, FS)
    with pytest.raises(InputError, match="nothing oscillates"):
        analyse_decay(np.zeros(1000), FS)
    with pytest.raises(InputError, match="finite"):
        analyse_decay(np.array([0.0, np.nan] * 100), FS)
