"""Modes against the Cg position (figures 2 and 3)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from rigctl.errors import ModelError
from rigctl.vehicle import PitchPlaneModel, sweep_cg
from rigctl.vehicle.sweep import critical_alpha


def test_sweep_at_the_vehicles_own_cg_equals_its_modes(table3):
    sweep = sweep_cg(table3, [table3.alpha])
    modes = PitchPlaneModel(table3).modes()
    assert_allclose(sweep.frequencies_hz[0], modes.frequencies_hz)
    assert_allclose(sweep.p[0], modes.p)


def test_critical_alpha_makes_k2_zero_and_modes_pure(table3):
    a = critical_alpha(table3)
    d = table3.alpha + table3.beta
    moved = table3.with_values(alpha=a, beta=d - a, gamma=1 - a)
    model = PitchPlaneModel(moved)
    assert abs(model.stiffness_sums[1]) < 1e-12
    modes = model.modes()
    assert "uncoupled" in modes.p_undefined_reason


def test_frequencies_closest_and_p_through_zero_at_critical_alpha(table3):
    alpha = np.linspace(0.3, 0.8, 201)
    sweep = sweep_cg(table3, alpha)
    gap = np.diff(sweep.frequencies_hz, axis=1)[:, 0]
    assert alpha[np.argmin(gap)] == pytest.approx(sweep.critical_alpha, abs=0.005)
    # the higher mode's p changes sign at the critical alpha (pure pitch there)
    p_hi = sweep.p[:, 1]
    flips = np.flatnonzero(np.sign(p_hi[1:]) != np.sign(p_hi[:-1]))
    assert flips.size == 1
    assert alpha[flips[0]] <= sweep.critical_alpha <= alpha[flips[0] + 1]
    # I_r = -1/(p_1 p_2) everywhere it is defined
    ok = np.isfinite(sweep.p).all(axis=1)
    assert_allclose(-1 / (sweep.p[ok, 0] * sweep.p[ok, 1]), table3.inertia_ratio, rtol=1e-9)


def test_rows_are_json_ready(table3):
    rows = sweep_cg(table3, [0.4, 0.5]).rows()
    assert rows[0]["alpha"] == 0.4 and len(rows[0]["frequencies_hz"]) == 2
    assert rows[1]["cg_from_front_m"] == pytest.approx(0.5 * 5.06)


@pytest.mark.parametrize(
    ("alpha", "match"),
    [([], "non-empty"), ([0.5, 1.2], "in \\(0, 1\\)"), ([np.nan], "in \\(0, 1\\)")],
)
def test_bad_alpha(table3, alpha, match):
    with pytest.raises(ModelError, match=match):
        sweep_cg(table3, alpha)
