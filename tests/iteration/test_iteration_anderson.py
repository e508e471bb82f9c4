"""The Anderson-mixed describing update (rigctl/iteration/updates/anderson.py) on
linear plants whose error contracts by a known complex factor per step."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.dsp.filtering import apply_frequency_response
from rigctl.errors import SignalError
from rigctl.iteration.update import DriveIterator, IterationSettings
from rigctl.iteration.updates.anderson import anderson_update, mixing_weights
from rigctl.signals import Channel, TimeHistory
from tests.iteration_support import DRIVES, LVDTS, band_limited_target, second_order_frf

FS = 200.0
#: The rig's response per unit model response on each LVDT (a level-dependent
#: stiffness moves a mode): what the describing fit has to find.
TRUE_FACTORS = np.array([0.6, 1.5 * np.exp(-1j * np.radians(20.0))])
#: What is left of the error after each step on the contracting plant: the
#: slow, lagging convergence of the body band on the nonlinear sim.
CONTRACTION = 0.6 * np.exp(-1j * np.radians(35.0))


def _play(frf, drive: np.ndarray) -> np.ndarray:
    H = TRUE_FACTORS[:, None, None] * frf.H
    return apply_frequency_response(drive, FS, H, freq_hz=frf.freq_hz)


def _scale(x: np.ndarray, factor: complex) -> np.ndarray:
    # A constant complex factor per channel as a filter (a phase shift).
    m = x.shape[1]
    f = np.linspace(0, FS / 2, 64)
    H = np.zeros((m, m, f.size), dtype=complex)
    for i in range(m):
        H[i, i] = factor
    return apply_frequency_response(x, FS, H, freq_hz=f)


def _rms_pct(t: np.ndarray, r: np.ndarray) -> np.ndarray:
    t, r = t - t.mean(0), r - r.mean(0)
    return 100 * np.sqrt(((t - r) ** 2).mean(0) / (t**2).mean(0))


def _contracting_pair(frf, target):
    """Two drives whose errors contract by CONTRACTION, and the exact drive."""
    s = IterationSettings(band_hz=(0.3, 12.0))
    exact = DriveIterator(frf, target, s, list(DRIVES)).frf_initial_drive().samples
    # The true rig inverted: d* reproduces its own response exactly.
    t = _play(frf, exact)
    d_prev = 0.5 * exact
    d_now = exact - _scale(exact - d_prev, CONTRACTION)
    return t, exact, d_prev, d_now


def test_weights_are_the_anderson_coefficients_of_a_known_contraction():
    e_prev = band_limited_target(FS).samples
    e_now = _scale(e_prev, CONTRACTION)
    f, theta = mixing_weights(e_prev, e_now, FS, (0.5, 8.0))
    inner = (f > 1.0) & (f < 7.0)
    expected = CONTRACTION / (CONTRACTION - 1)  # e_now - theta (e_now - e_prev) = 0
    assert abs(expected) < 2.0  # inside the cap
    assert np.median(np.abs(theta[inner] - expected)) < 0.02 * abs(expected)
    assert np.all(theta[(f < 0.5) | (f > 8.0)] == 0)  # outside the band: the plain step


def test_the_mixed_step_reaches_the_target_where_the_errors_contract():
    frf = second_order_frf(FS)
    target = band_limited_target(FS)
    t, _exact, d_prev, d_now = _contracting_pair(frf, target)
    r_prev, r_now = _play(frf, d_prev), _play(frf, d_now)
    opts = {
        "method": "tikhonov",
        "regularisation": 1e-3,
        "condition_limit": 1e3,
        "band_hz": (0.3, 12.0),
    }
    # An almost-zero gain leaves the mixed drive itself: the secant along the
    # last step finds the exact drive from two plays, whatever the contraction.
    d_mix = anderson_update(
        frf, d_now, t, r_now, FS, previous=(d_prev, r_prev), gain=1e-9, inverse_options=opts
    )
    before = _rms_pct(t, r_now).max()
    assert before > 25.0  # |CONTRACTION| x 50 %
    assert _rms_pct(t, _play(frf, d_mix)).max() < 0.05 * before
    d_next = anderson_update(
        frf, d_now, t, r_now, FS, previous=(d_prev, r_prev), gain=1.0, inverse_options=opts
    )
    assert _rms_pct(t, _play(frf, d_next)).max() < 0.05 * before


def test_the_iterator_takes_the_anderson_update_and_resumes_identically():
    frf = second_order_frf(FS)
    target = band_limited_target(FS)
    s = IterationSettings(update="anderson", band_hz=(0.3, 12.0), tolerance_pct=0.01)

    def run(stop_after: int | None = None):
        it = DriveIterator(frf, target, s, list(DRIVES))
        d = it.frf_initial_drive()
        errs = []
        for k in range(1, 4):
            r = TimeHistory(FS, [Channel(n, "m", "lvdt") for n in LVDTS], _play(frf, d.samples))
            step = it.step(k, d, r)
            errs.append(step.worst_rms_error_pct)
            if step.next_drive is None:
                break
            d = step.next_drive
        return errs, d.samples

    errs, last = run()
    assert len(errs) == 3 and errs[2] < 0.2 * errs[0]
    errs2, last2 = run()
    assert errs2 == errs and np.array_equal(last, last2)  # replayed pairs, same drive


def test_bad_inputs_are_refused():
    frf = second_order_frf(FS)
    e = band_limited_target(FS).samples
    with pytest.raises(SignalError, match=r"the two errors differ in shape"):
        mixing_weights(e, e[:-1], FS, (0.5, 8.0))
    opts = {"method": "tikhonov", "band_hz": (0.3, 12.0)}
    with pytest.raises(SignalError, match=r"the previous drive differs in shape"):
        anderson_update(frf, e, e, e, FS, previous=(e[:-1], e[:-1]), gain=1.0, inverse_options=opts)
