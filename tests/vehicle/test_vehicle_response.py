"""Frequency responses: the physical solve against the paper's modal route
(a second, independent computation), analytic limits, and the qualitative
facts of docs/model.md."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from rigctl.errors import ModelError
from rigctl.vehicle import (
    PitchPlaneModel,
    VehicleParameters,
    lab_response_modal,
    road_deflections_modal,
    road_wheel_inputs,
)
from rigctl.vehicle.response import (
    lab_response,
    road_deflections,
    shaker_transfer,
    shakers_from_deflections,
    wheel_to_deflection,
)

FREQ = np.array([0.0, 0.2, 0.8, 1.5, 1.82, 1.95, 2.08, 3.0, 6.0, 15.0, 40.0])
KMH = 1 / 3.6


@pytest.mark.parametrize("vehicle", ["table3", "inertia_check", "coupled"])
@pytest.mark.parametrize("speed_kmh", [85.0, 55.0, 20.0])
def test_road_deflections_match_the_modal_route(vehicle, speed_kmh, request):
    model = PitchPlaneModel(request.getfixturevalue(vehicle))
    physical = road_deflections(model, FREQ, speed_kmh * KMH)
    modal = road_deflections_modal(model, FREQ, speed_kmh * KMH)
    assert physical.shape == (3, FREQ.size)
    assert_allclose(physical, modal, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("vehicle", ["table3", "inertia_check", "coupled"])
def test_lab_response_matches_eq24(vehicle, request):
    model = PitchPlaneModel(request.getfixturevalue(vehicle))
    assert_allclose(
        lab_response(model, FREQ), lab_response_modal(model, FREQ), rtol=1e-9, atol=1e-9
    )


def test_modal_route_refuses_coincident_modes(table2):
    model = PitchPlaneModel(table2)
    with pytest.raises(ModelError, match="coincident modes"):
        road_deflections_modal(model, FREQ, 20.0)
    with pytest.raises(ModelError, match="coincident modes"):
        lab_response_modal(model, FREQ)
    # the physical route has no such trouble
    assert np.isfinite(road_deflections(model, FREQ, 20.0)).all()
    assert np.isfinite(shaker_transfer(model, FREQ, 20.0)).all()


def test_static_and_high_frequency_limits(model3):
    # at 0 Hz all wheels stand at the same height: pure heave, no deflection
    assert_allclose(road_deflections(model3, [0.0], 20.0), 0.0, atol=1e-12)
    # far above the body modes the body stands still: deflection = -input
    assert_allclose(lab_response(model3, [500.0])[..., 0], -np.eye(2), atol=2e-3)
    assert_allclose(
        road_deflections(model3, [500.0], 20.0)[:, 0],
        -road_wheel_inputs(model3, [500.0], 20.0)[:, 0],
        atol=2e-3,
    )


def test_undamped_resonance_is_infinite_response_direction(table3):
    # with lambda = 0 the lab response grows without bound at a natural frequency
    model = PitchPlaneModel(table3.with_values(damping_lambda_s=0.0))
    f = model.modes().frequencies_hz
    near = lab_response(model, f * (1 + 1e-7))
    assert np.abs(near).max() > 1e5


def test_shakers_from_deflections_inverts_lab_response(model3):
    f = FREQ[FREQ > 0]
    G = lab_response(model3, f)
    Ginv = shakers_from_deflections(model3, f)
    eye = np.einsum("ijf,jkf->ikf", G, Ginv)
    assert_allclose(eye, np.broadcast_to(np.eye(2)[:, :, None], eye.shape), atol=1e-9)


def test_lab_response_is_singular_at_dc_by_rigid_rotation(model3, table3):
    # rotating the body about the front stand deflects no spring
    rotation = np.array([table3.alpha + table3.beta, 1.0])
    G0 = lab_response(model3, [0.0])[..., 0]
    assert_allclose(G0 @ rotation, 0.0, atol=1e-12)
    # the pseudo-inverse used there adds no such rotation
    Ginv0 = shakers_from_deflections(model3, [0.0])[..., 0]
    assert np.isfinite(Ginv0).all()
    assert_allclose(rotation @ Ginv0, 0.0, atol=1e-9)


def test_x2x3_transfer_at_dc_is_the_continuous_limit(model3, table3):
    T = shaker_transfer(model3, [0.0, 1e-3, 1e-2], 85.0 * KMH)
    assert np.isreal(T[:, 0]).all()
    # at DC the drives rotate the body about the front stand
    assert T[1, 0].real / T[0, 0].real == pytest.approx(1 / (table3.alpha + table3.beta), rel=1e-6)
    # continuous: the real part varies as f^2, the imaginary part as f
    assert_allclose(T[:, 0].real, T[:, 1].real, rtol=1e-5)
    assert_allclose(T[:, 1].real, T[:, 2].real, rtol=2e-4)
    assert_allclose(T[:, 2].imag, 10 * T[:, 1].imag, rtol=1e-3)


@pytest.mark.parametrize("speed_kmh", [85.0, 55.0])
def test_x2x3_transfer_reproduces_the_road_deflections(model3, speed_kmh):
    v = speed_kmh * KMH
    T = shaker_transfer(model3, FREQ, v)  # (2, n_f)
    lab = np.einsum("ijf,jf->if", lab_response(model3, FREQ), T)
    # atol: the 0 Hz value is a limit evaluated at 1e-4 of the first mode
    assert_allclose(lab, road_deflections(model3, FREQ, v)[1:], rtol=1e-10, atol=1e-8)


@pytest.mark.parametrize("match", ["x1", "x2", "x3"])
def test_single_match_reproduces_one_deflection_with_delayed_rear(model3, match, table3):
    v = 85.0 * KMH
    T = shaker_transfer(model3, FREQ, v, match=match)
    lag = (table3.gamma - table3.beta) * table3.wheelbase_m / v
    assert_allclose(T[1], T[0] * np.exp(-2j * np.pi * FREQ * lag), rtol=1e-12)
    G = wheel_to_deflection(model3, FREQ)
    i = int(match[1]) - 1
    lab = G[i, 1] * T[0] + G[i, 2] * T[1]
    assert_allclose(lab, road_deflections(model3, FREQ, v)[i], rtol=1e-10, atol=1e-12)


def test_transfer_tends_to_one_above_the_body_modes(model3):
    f = np.linspace(15.0, 40.0, 26)
    for v in (85.0 * KMH, 55.0 * KMH):
        mag = np.abs(shaker_transfer(model3, f, v))
        assert_allclose(mag, 1.0, atol=0.02)


def test_transfer_differs_from_one_at_low_frequency(model3):
    # compensating for the front-axle input missing in the lab
    mag = np.abs(shaker_transfer(model3, [0.2, 0.5], 85.0 * KMH))
    assert (np.abs(mag - 1.0) > 0.05).all()


def test_transfer_depends_on_speed_near_the_modes(model3):
    f = np.linspace(1.6, 2.3, 15)
    t85 = shaker_transfer(model3, f, 85.0 * KMH)
    t55 = shaker_transfer(model3, f, 55.0 * KMH)
    rel = np.abs(np.abs(t85) - np.abs(t55)) / np.abs(t85)
    assert rel.max() > 0.5
    # while far above the modes the speed hardly matters in magnitude
    hi = np.array([25.0, 30.0])
    assert_allclose(
        np.abs(shaker_transfer(model3, hi, 85 * KMH)),
        np.abs(shaker_transfer(model3, hi, 55 * KMH)),
        atol=0.02,
    )


def test_speed_vector_equals_scalar_calls(model3):
    speeds = np.array([10.0, 15.0, 25.0])
    stacked = shaker_transfer(model3, FREQ, speeds)
    assert stacked.shape == (3, 2, FREQ.size)
    for s, v in enumerate(speeds):
        assert_allclose(stacked[s], shaker_transfer(model3, FREQ, v))
    road = road_deflections(model3, FREQ, speeds)
    assert road.shape == (3, 3, FREQ.size)
    assert_allclose(road[1], road_deflections(model3, FREQ, 15.0))
    single = shaker_transfer(model3, FREQ, speeds, match="x2")
    assert_allclose(single[2], shaker_transfer(model3, FREQ, 25.0, match="x2"))


def test_wheelbase_phases(model3, table3):
    v = 20.0
    u = road_wheel_inputs(model3, [1.0], v)[:, 0]
    w = 2 * np.pi
    L = table3.wheelbase_m
    assert_allclose(np.angle(u[1]), np.angle(np.exp(-1j * w * 0.753 * L / v)))
    assert_allclose(np.angle(u[2]), np.angle(np.exp(-1j * w * L / v)))
    assert_allclose(np.abs(u), 1.0)


def test_scalar_frequency_gives_one_column(model3):
    assert lab_response(model3, 2.0).shape == (2, 2, 1)
    assert shaker_transfer(model3, 2.0, 20.0).shape == (2, 1)


@pytest.mark.parametrize(
    ("freq", "match"),
    [
        ([], r"frequency vector is empty"),
        ([1.0, -2.0], r"frequencies must be >= 0 Hz, got -2"),
        ([1.0, np.nan], r"frequencies must be finite"),
        ([[1.0, 2.0]], r"1-D vector"),
        ("fast", r"frequencies must be numbers"),
    ],
)
def test_bad_frequencies(model3, freq, match):
    with pytest.raises(ModelError, match=match):
        lab_response(model3, freq)


@pytest.mark.parametrize(
    ("speed", "match"),
    [
        (0.0, r"speed must be finite and > 0 m/s, got 0"),
        (-5.0, r"> 0 m/s, got -5"),
        (np.inf, r"speed must be finite"),
        ([], r"speed must be a scalar or a 1-D vector"),
        ("quick", r"speed must be a number"),
    ],
)
def test_bad_speeds(model3, speed, match):
    with pytest.raises(ModelError, match=match):
        shaker_transfer(model3, [1.0], speed)
    with pytest.raises(ModelError, match=match):
        road_deflections(model3, [1.0], speed)


def test_bad_match(model3):
    with pytest.raises(ModelError, match=r"match must be one of x2x3, x1, x2, x3, got 'x4'"):
        shaker_transfer(model3, [1.0], 20.0, match="x4")


# -- properties over random vehicles -----------------------------------------------------

vehicles = st.builds(
    lambda alpha, mid, ir, k, lam: VehicleParameters(
        alpha=alpha,
        beta=mid - alpha,
        gamma=1 - alpha,
        inertia_ratio=ir,
        stiffness_per_mass=k,
        damping_lambda_s=lam,
    ),
    alpha=st.floats(0.2, 0.8),
    mid=st.floats(0.55, 0.9),
    ir=st.floats(0.08, 0.3),
    k=st.tuples(*[st.floats(20.0, 80.0)] * 3),
    lam=st.floats(0.002, 0.03),
)


@settings(max_examples=40, deadline=None)
@given(vehicles, st.floats(5.0, 40.0))
def test_modal_route_agrees_for_random_vehicles(params, speed):
    model = PitchPlaneModel(params)
    modes = model.modes()
    if modes.p is None:  # coincident or uncoupled: the modal route does not apply
        return
    f = np.array([0.3, 1.0, 2.0, 4.0, 10.0])
    physical = road_deflections(model, f, speed)
    modal = road_deflections_modal(model, f, speed)
    assert_allclose(physical, modal, rtol=1e-7, atol=1e-9 * np.abs(physical).max())


@settings(max_examples=40, deadline=None)
@given(vehicles, st.floats(5.0, 40.0))
def test_x2x3_transfer_reproduces_road_for_random_vehicles(params, speed):
    model = PitchPlaneModel(params)
    f = np.array([0.3, 1.0, 2.0, 4.0, 10.0])
    T = shaker_transfer(model, f, speed)
    lab = np.einsum("ijf,jf->if", lab_response(model, f), T)
    assert_allclose(lab, road_deflections(model, f, speed)[1:], rtol=1e-8, atol=1e-12)


def test_undamped_response_at_resonance_is_refused():
    # chosen so that w^2 = 36 is an exact eigenvalue: det(K - 36 M) = 18 * 1.125 - 4.5^2 = 0
    from rigctl.vehicle.response import _deflection_per_wheel

    params = VehicleParameters(
        alpha=0.5,
        beta=0.25,
        gamma=0.5,
        inertia_ratio=0.25,
        stiffness_per_mass=(18.0, 18.0, 18.0),
        damping_lambda_s=0.0,
    )
    model = PitchPlaneModel(params)
    with pytest.raises(ModelError, match=r"infinite response at its natural frequency 0.95493"):
        _deflection_per_wheel(model, np.array([1.0, 6.0]))
