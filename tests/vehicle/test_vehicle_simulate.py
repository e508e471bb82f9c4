"""Time-domain simulation against the frequency response: a multisine on the
shakers (lab case) and a multisine road met by the three wheels in turn
(road case); amplitude and phase at each tone."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from rigctl.errors import ModelError
from rigctl.signals import TimeHistory
from rigctl.vehicle import PitchPlaneModel, simulate, simulate_time_history
from rigctl.vehicle.response import lab_response, road_deflections, wheel_to_deflection

FS = 1000.0
TONES = np.array([0.25, 0.7, 1.5, 1.8, 1.95, 2.1, 3.05, 5.0, 9.0])  # Hz, multiples of 0.05
SETTLE_S, WINDOW_S = 30.0, 20.0  # the window holds an integer number of every tone's periods


def _multisine(t: np.ndarray, phases: np.ndarray, amplitude: float = 0.005) -> np.ndarray:
    return (amplitude * np.sin(2 * np.pi * TONES[:, None] * t[None, :] + phases[:, None])).sum(0)


def _tone_phasors(x: np.ndarray) -> np.ndarray:
    seg = x[int(SETTLE_S * FS) :]
    spectrum = np.fft.rfft(seg) / seg.size
    return spectrum[np.round(TONES * WINDOW_S).astype(int)]


@pytest.fixture(scope="module")
def time_axis() -> np.ndarray:
    return np.arange(int((SETTLE_S + WINDOW_S) * FS)) / FS


@pytest.mark.parametrize("vehicle", ["table3", "table2", "coupled"])
def test_lab_multisine_matches_lab_response(vehicle, request, time_axis):
    model = PitchPlaneModel(request.getfixturevalue(vehicle))
    rng = np.random.default_rng(7)
    y = _multisine(time_axis, rng.uniform(0, 2 * np.pi, TONES.size))
    z = _multisine(time_axis, rng.uniform(0, 2 * np.pi, TONES.size))
    result = simulate(model, np.column_stack([np.zeros_like(y), y, z]), FS)
    Y, Z = _tone_phasors(y), _tone_phasors(z)
    G = lab_response(model, TONES)
    for row, col in ((0, 1), (1, 2)):
        measured = _tone_phasors(result.deflections[:, col])
        expected = G[row, 0] * Y + G[row, 1] * Z
        assert_allclose(np.abs(measured), np.abs(expected), rtol=1e-3)
        assert_allclose(np.angle(measured / expected), 0.0, atol=1e-3)  # rad
    # the front deflection of the lab case: X_1 = body motion at the front axle
    G_all = wheel_to_deflection(model, TONES)
    x1 = _tone_phasors(result.deflections[:, 0])
    assert_allclose(x1, G_all[0, 1] * Y + G_all[0, 2] * Z, rtol=1e-3, atol=1e-9)


@pytest.mark.parametrize("speed_m_s", [85 / 3.6, 55 / 3.6])
def test_road_multisine_matches_road_deflections(model3, table3, speed_m_s, time_axis):
    phases = np.random.default_rng(11).uniform(0, 2 * np.pi, TONES.size)
    L = table3.wheelbase_m
    delays = np.array([0.0, (table3.alpha + table3.beta) * L, L]) / speed_m_s
    # the road profile met by each wheel in turn (exact delays)
    wheels = np.column_stack([_multisine(time_axis - d, phases) for d in delays])
    result = simulate(model3, wheels, FS)
    XF = _tone_phasors(wheels[:, 0])
    H = road_deflections(model3, TONES, speed_m_s)
    for i in range(3):
        measured = _tone_phasors(result.deflections[:, i])
        assert_allclose(np.abs(measured), np.abs(H[i] * XF), rtol=2e-3)
        assert_allclose(np.angle(measured / (H[i] * XF)), 0.0, atol=2e-3)


def test_body_coordinates_and_deflections_are_consistent(model3):
    rng = np.random.default_rng(2)
    u = np.cumsum(rng.standard_normal((2000, 3)), axis=0) * 1e-4
    r = simulate(model3, u, 200.0)
    assert_allclose(r.deflections, r.body @ model3.S.T - u)
    assert r.time_s[-1] == pytest.approx(1999 / 200.0)


def test_static_step_settles_to_the_static_solution(model3):
    # a slow ramp to 10 mm on the middle shaker, then held: the statics K q = W u
    n = 60_000
    u = np.zeros((n, 3))
    u[:, 1] = np.clip(np.arange(n) / 10_000, 0, 1) * 0.01
    r = simulate(model3, u, FS)
    q_static = np.linalg.solve(model3.K, model3.W @ u[-1])
    assert_allclose(r.body[-1], q_static, atol=1e-8)


def test_simulate_time_history_maps_channels(model3):
    n = 500
    drive = TimeHistory(
        100.0,
        ["middle_drive", "rear_drive"],
        np.column_stack([np.linspace(0, 0.01, n), np.zeros(n)]),
        start_time=2.0,
    )
    out = simulate_time_history(model3, drive)
    assert out.names == ("bounce", "pitch", "front_lvdt", "middle_lvdt", "rear_lvdt")
    assert out.start_time == 2.0 and out.sample_rate == 100.0
    direct = simulate(model3, np.column_stack([np.zeros(n), drive.samples]), 100.0)
    assert_allclose(out["middle_lvdt"], direct.deflections[:, 1])
    with pytest.raises(ModelError, match="no channel 'front_drive'"):
        simulate_time_history(model3, drive, wheels=("front_drive", "middle_drive", None))
    with pytest.raises(ModelError, match="wheels must name 3 channels"):
        simulate_time_history(model3, drive, wheels=("middle_drive",))


@pytest.mark.parametrize(
    ("inputs", "rate", "match"),
    [
        (np.zeros((10, 2)), 100.0, r"shape \(n_samples, 3\)"),
        (np.zeros((0, 3)), 100.0, r"no samples"),
        (np.array([[0.0, np.nan, 0.0]] * 4), 100.0, r"non-finite sample at t = 0 s"),
        (np.zeros((10, 3)), 0.0, r"sample_rate_hz must be finite and > 0"),
        (np.zeros((10, 3)), "fast", r"sample_rate_hz must be a number"),
    ],
)
def test_bad_simulation_inputs(model3, inputs, rate, match):
    with pytest.raises(ModelError, match=match):
        simulate(model3, inputs, rate)
