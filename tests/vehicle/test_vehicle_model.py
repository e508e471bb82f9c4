"""Matrices, natural modes and the paper's modal quantities, against the
numbers of docs/model.md."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from rigctl.vehicle import PitchPlaneModel


def test_table2_vehicle_has_coincident_modes_at_1_73_hz(table2):
    modes = PitchPlaneModel(table2).modes()
    assert_allclose(modes.frequencies_hz, [1.730, 1.730], atol=5e-4)
    assert_allclose(modes.damping_ratios, [0.060, 0.060], atol=5e-4)
    assert modes.coincident
    assert modes.p is None
    assert "undefined (coincident modes)" in modes.p_undefined_reason
    assert "K_2" in modes.p_undefined_reason
    # the eigen solution stays finite and M-orthogonal even here
    assert np.isfinite(modes.mode_shapes).all()
    m = PitchPlaneModel(table2)
    gram = modes.mode_shapes.T @ m.M @ modes.mode_shapes
    assert abs(gram[0, 1]) < 1e-12 * abs(gram).max()


def test_table2_k2_is_nearly_zero(table2):
    K = PitchPlaneModel(table2).stiffness_sums
    assert abs(K[1]) < 1e-3 * K[0]
    # EQ 10: K_3 = I_r K_1 for coincident modes
    assert K[2] == pytest.approx(table2.inertia_ratio * K[0], rel=1e-3)


def test_paper_inertia_check_separates_the_modes(inertia_check):
    modes = PitchPlaneModel(inertia_check).modes()
    assert_allclose(modes.frequencies_hz, [1.686, 1.782], atol=5e-4)
    assert not modes.coincident
    assert modes.p is not None


def test_table3_frequencies(table3):
    modes = PitchPlaneModel(table3).modes()
    assert_allclose(modes.frequencies_hz, [1.822, 2.078], atol=5e-4)
    assert_allclose(modes.damping_ratios, 0.010 * 2 * np.pi * modes.frequencies_hz / 2)


@pytest.mark.parametrize("vehicle", ["table3", "inertia_check", "coupled"])
def test_p_satisfies_the_papers_modal_equations(vehicle, request):
    params = request.getfixturevalue(vehicle)
    model = PitchPlaneModel(params)
    modes = model.modes()
    ir = params.inertia_ratio
    K1, K2, K3 = model.stiffness_sums
    p = modes.p
    # A15: p^2 I_r K_2 + p (K_3 - K_1 I_r) - K_2 = 0
    residual = (p**2 * ir * K2 + p * (K3 - K1 * ir) - K2) / (K1 * (1 + p**2))
    assert np.abs(residual).max() < 1e-9
    # B2 and the corrected EQ 7
    assert -1.0 / (p[0] * p[1]) == pytest.approx(ir, rel=1e-9)
    w = 2 * np.pi * modes.frequencies_hz
    assert_allclose(w**2, (K3 + p * ir * K2) / ir, rtol=1e-9)


def test_matrices_from_the_equations_of_motion(table3):
    m = PitchPlaneModel(table3)
    k = np.array(table3.stiffness_per_mass)
    a, b, g = table3.alpha, table3.beta, table3.gamma
    # A6/A7 divided by m (and by m L I_r... times I_r for the pitch row)
    assert_allclose(
        m.K,
        [
            [k.sum(), g * k[2] + b * k[1] - a * k[0]],
            [g * k[2] + b * k[1] - a * k[0], a * a * k[0] + b * b * k[1] + g * g * k[2]],
        ],
    )
    assert_allclose(m.C, 0.010 * m.K)
    assert_allclose(m.M, np.diag([1.0, 0.14]))
    assert_allclose(m.W, [k, [-a * k[0], b * k[1], g * k[2]]])


def test_pure_bounce_and_pitch_when_k2_is_exactly_zero(table3):
    # k_1 chosen so that K_2 = 0 exactly, with K_3 != I_r K_1: uncoupled modes
    k1 = (0.173 * 43.37 + 0.42 * 43.37) / 0.58
    modes = PitchPlaneModel(table3.with_values(stiffness_per_mass=(k1, 43.37, 43.37))).modes()
    assert not modes.coincident
    assert modes.p is None
    assert "uncoupled" in modes.p_undefined_reason
    # one mode is pure bounce [1, 0], the other pure pitch [0, 1]
    shapes = np.abs(modes.mode_shapes)
    assert_allclose(np.sort(shapes, axis=0), [[0, 0], [1, 1]], atol=1e-9)
    assert_allclose(shapes.sum(axis=1), [1, 1], atol=1e-9)


def test_modes_to_dict_is_ascending_and_complete(table3, table2):
    d = PitchPlaneModel(table3).modes().to_dict()
    assert d["frequencies_hz"] == sorted(d["frequencies_hz"])
    assert set(d) >= {
        "frequencies_hz",
        "damping_ratios",
        "mode_shapes",
        "K",
        "p",
        "p_undefined_reason",
    }
    assert len(d["p"]) == 2 and d["p_undefined_reason"] is None
    d2 = PitchPlaneModel(table2).modes().to_dict()
    assert d2["p"] is None and d2["p_undefined_reason"].startswith("undefined")
