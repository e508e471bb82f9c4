"""Parameter estimation from axle loads and modal tests (Appendix B, EQs 9-10)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from rigctl.errors import ModelError
from rigctl.vehicle import (
    AxleGeometry,
    MeasuredMode,
    PitchPlaneModel,
    geometry_from_axle_loads,
    parameters_from_coincident_mode,
    parameters_from_modes,
)
from rigctl.vehicle.estimate import STANDARD_GRAVITY


def _table1_sprung_loads() -> np.ndarray:
    # moment balance about the Cg for Table 1 with equal tandem loads
    m2 = 19535.0 / (2 + 0.593 / 0.58)
    return np.array([m2 * 0.593 / 0.58, m2, m2])


POSITIONS = [0.0, 0.753 * 5.06, 5.06]
UNSPRUNG = [700.0, 800.0, 800.0]


def _geometry_of(params) -> AxleGeometry:
    return AxleGeometry(
        params.mass_kg,
        params.wheelbase_m,
        params.alpha * params.wheelbase_m,
        params.alpha,
        params.beta,
        params.gamma,
        (0.0, 0.0, 0.0),
    )


def _measured(params) -> list[MeasuredMode]:
    modes = PitchPlaneModel(params).modes()
    ends = modes.axle_mode_shapes[[0, 2]]
    return [
        MeasuredMode(modes.frequencies_hz[i], modes.damping_ratios[i], (ends[0, i], ends[1, i]))
        for i in range(2)
    ]


def test_geometry_from_table1_loads():
    loads = _table1_sprung_loads() + UNSPRUNG
    g = geometry_from_axle_loads(loads, POSITIONS, unsprung_mass_kg=UNSPRUNG)
    assert g.mass_kg == pytest.approx(19535.0)
    assert g.wheelbase_m == pytest.approx(5.06)
    assert (g.alpha, g.beta, g.gamma) == pytest.approx((0.58, 0.173, 0.42), abs=1e-12)
    assert g.cg_from_front_m == pytest.approx(0.58 * 5.06)
    assert g.alpha + g.gamma == pytest.approx(1.0, abs=1e-15)


def test_geometry_in_newton_and_with_another_origin():
    loads_kg = _table1_sprung_loads()
    a = geometry_from_axle_loads(loads_kg, POSITIONS)
    b = geometry_from_axle_loads(loads_kg * STANDARD_GRAVITY, np.add(POSITIONS, 12.5), unit="N")
    assert (b.mass_kg, b.alpha, b.beta) == pytest.approx((a.mass_kg, a.alpha, a.beta))


def test_unsprung_mass_moves_the_cg():
    loads = [8000.0, 6000.0, 6000.0]
    plain = geometry_from_axle_loads(loads, POSITIONS)
    # a heavier front unsprung mass takes sprung load off the front: Cg moves back
    sprung = geometry_from_axle_loads(loads, POSITIONS, unsprung_mass_kg=[1500.0, 0.0, 0.0])
    assert sprung.mass_kg == pytest.approx(18500.0)
    assert sprung.alpha > plain.alpha
    assert sprung.sprung_axle_loads_kg == (6500.0, 6000.0, 6000.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"axle_loads": [1.0, 2.0]}, r"axle_loads must be three numbers"),
        ({"axle_loads": [7000.0, -1.0, 7000.0]}, r"middle axle load must be > 0"),
        ({"axle_positions_m": [0.0, 6.0, 5.06]}, r"must increase from front to rear"),
        ({"axle_positions_m": [0.0, np.nan, 5.06]}, r"axle_positions_m must be finite"),
        ({"unit": "lb"}, r"unit must be 'kg' or 'N', got 'lb'"),
        ({"unsprung_mass_kg": [700.0, 9000.0, 800.0]}, r"middle unsprung mass \(9000.0 kg\)"),
        ({"unsprung_mass_kg": [-1.0, 0.0, 0.0]}, r"unsprung_mass_kg must be >= 0"),
    ],
)
def test_bad_weighing(kwargs, match):
    args = {"axle_loads": [7000.0, 7000.0, 7000.0], "axle_positions_m": POSITIONS, **kwargs}
    with pytest.raises(ModelError, match=match):
        geometry_from_axle_loads(**args)


def test_table1_and_1_73_hz_give_table2():
    g = geometry_from_axle_loads(_table1_sprung_loads(), POSITIONS)
    # Table 2's lambda 0.011 s is zeta = lambda w / 2 = 0.0598 at 1.73 Hz
    e = parameters_from_coincident_mode(g, MeasuredMode(1.73, 0.011 * np.pi * 1.73))
    k = e.parameters.stiffness_per_mass
    assert_allclose(k, [39.97, 39.09, 39.09], atol=0.005)  # checked numbers (paper: 39.95)
    assert e.parameters.inertia_ratio == pytest.approx(0.182, abs=5e-4)
    assert e.parameters.damping_lambda_s == pytest.approx(0.011, rel=1e-9)
    # EQ 9: k_1 = 1.0224 k_2 (paper: 1.02)
    assert k[0] / k[1] == pytest.approx(1.0224, abs=5e-5)
    assert e.method == "coincident" and e.p is None
    # and the estimated vehicle does have two coincident modes at 1.73 Hz
    modes = PitchPlaneModel(e.parameters).modes()
    assert_allclose(modes.frequencies_hz, 1.73, atol=1e-9)
    assert modes.coincident


@pytest.mark.parametrize("vehicle", ["table3", "inertia_check", "coupled"])
def test_round_trip_model_modes_estimate(vehicle, request):
    truth = request.getfixturevalue(vehicle)
    e = parameters_from_modes(_geometry_of(truth), _measured(truth))
    p = e.parameters
    assert p.inertia_ratio == pytest.approx(truth.inertia_ratio, rel=1e-7)
    assert_allclose(p.stiffness_per_mass, truth.stiffness_per_mass, rtol=1e-6)
    assert p.damping_lambda_s == pytest.approx(truth.damping_lambda_s, rel=1e-9)
    assert_allclose(e.p, PitchPlaneModel(truth).modes().p, rtol=1e-6)
    # EQ A9 sums as the model computes them
    assert_allclose(e.stiffness_sums, PitchPlaneModel(truth).stiffness_sums, rtol=1e-6, atol=1e-9)


def test_mode_order_shape_scale_and_sign_do_not_matter(coupled):
    modes = _measured(coupled)
    flipped = [
        MeasuredMode(m.frequency_hz, m.damping_ratio, (-3 * m.shape[0], -3 * m.shape[1]))
        for m in modes[::-1]
    ]
    a = parameters_from_modes(_geometry_of(coupled), modes).parameters
    b = parameters_from_modes(_geometry_of(coupled), flipped).parameters
    assert_allclose(b.stiffness_per_mass, a.stiffness_per_mass, rtol=1e-12)
    assert b.inertia_ratio == pytest.approx(a.inertia_ratio, rel=1e-12)


def test_conditioning_is_reported(table3, coupled):
    near_critical = parameters_from_modes(_geometry_of(table3), _measured(table3))
    benign = parameters_from_modes(_geometry_of(coupled), _measured(coupled))
    assert near_critical.error_gain > 1000
    assert any("ill-conditioned" in w for w in near_critical.warnings)
    assert any("nearly pure pitch" in w for w in near_critical.warnings)
    assert benign.error_gain < 20
    assert benign.warnings == []
    # the gain is what it claims: a 1e-4 relative shape error, amplified
    modes = _measured(coupled)
    x1, x3 = modes[1].shape
    modes[1] = MeasuredMode(modes[1].frequency_hz, modes[1].damping_ratio, (x1, x3 * 1.0001))
    moved = parameters_from_modes(_geometry_of(coupled), modes).parameters
    change = np.abs(np.array(moved.stiffness_per_mass) / coupled.stiffness_per_mass - 1).max()
    assert change <= 1.1 * benign.error_gain * 1e-4


def test_damping_is_a_least_squares_lambda(coupled):
    modes = _measured(coupled)
    # zeta proportional to w exactly for lambda = 0.012; perturb one mode's damping
    modes[0] = MeasuredMode(modes[0].frequency_hz, modes[0].damping_ratio * 1.1, modes[0].shape)
    e = parameters_from_modes(_geometry_of(coupled), modes)
    w = 2 * np.pi * np.array([m.frequency_hz for m in modes])
    z = np.array([m.damping_ratio for m in modes])
    lam = e.parameters.damping_lambda_s
    # the residual zeta - lambda w / 2 is orthogonal to w
    assert np.dot(z - lam * w / 2, w) == pytest.approx(0.0, abs=1e-12)
    assert_allclose(e.lambda_per_mode_s, 2 * z / w)


def test_estimate_errors(coupled):
    g = _geometry_of(coupled)
    modes = _measured(coupled)
    with pytest.raises(ModelError, match="exactly 2 modes, got 1"):
        parameters_from_modes(g, modes[:1])
    with pytest.raises(ModelError, match=r"mode 2 .* has no shape"):
        parameters_from_modes(g, [modes[0], MeasuredMode(2.0, 0.05)])
    pitch = (1.0, -g.gamma / g.alpha)  # gamma X_1 + alpha X_3 = 0
    with pytest.raises(ModelError, match=r"mode 1 .* is pure pitch"):
        parameters_from_modes(g, [MeasuredMode(1.5, 0.05, pitch), modes[1]])
    with pytest.raises(ModelError, match=r"the two mode shapes are the same"):
        parameters_from_modes(g, [modes[0], MeasuredMode(2.2, 0.05, modes[0].shape)])
    with pytest.raises(ModelError, match=r"p_1 p_2 = .* >= 0"):
        parameters_from_modes(
            g, [MeasuredMode(1.5, 0.05, (1.0, 1.2)), MeasuredMode(2.2, 0.05, (1.0, 1.1))]
        )


def test_inconsistent_modes_give_negative_stiffness_error(coupled):
    g = _geometry_of(coupled)
    modes = _measured(coupled)
    # far-apart frequencies with these shapes need a negative spring
    bad = [MeasuredMode(0.2, 0.01, modes[0].shape), MeasuredMode(9.0, 0.05, modes[1].shape)]
    with pytest.raises(ModelError, match=r"non-positive .* stiffness"):
        parameters_from_modes(g, bad)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((0.0, 0.05), r"frequency_hz must be finite and > 0"),
        ((1.7, 1.5), r"damping_ratio must be in \[0, 1\)"),
        ((1.7, 0.05, (1.0,)), r"mode shape must be two finite numbers"),
        ((1.7, 0.05, (0.0, 0.0)), r"mode shape is all zero"),
    ],
)
def test_bad_measured_mode(args, match):
    with pytest.raises(ModelError, match=match):
        MeasuredMode(*args)
