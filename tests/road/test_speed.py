"""A speed that varies along the road: the time-distance maps of speed tables
against their integrals, the targets at a constant speed against the
constant-speed path, at a varying speed against an independent route
(the three wheel inputs read from the profile at each axle), and
``rigctl target from-road --speed-table``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import integrate

from rigctl.cli import main
from rigctl.config import VehicleConfig
from rigctl.dsp.filtering import apply_frequency_response
from rigctl.errors import InputError
from rigctl.road import (
    SpeedProfile,
    iso8608_profile,
    make_profile,
    read_speed_table,
    target_from_road,
    wheel_inputs,
)
from rigctl.vehicle.response import lab_response, shakers_from_deflections, wheel_to_deflection


@pytest.fixture(scope="module")
def model():
    from rigctl.vehicle.model import PitchPlaneModel

    return PitchPlaneModel.from_config(VehicleConfig())


def test_a_linear_speed_ramp_in_time_maps_time_to_distance_as_the_integral():
    v0, v1, T = 15.0, 27.0, 20.0
    a = (v1 - v0) / T
    sp = SpeedProfile("time", np.array([0.0, T]), np.array([v0, v1]))
    t = np.linspace(-2.0, 30.0, 997)
    s = sp.distance_at(t)
    expected = np.where(
        t < 0,
        v0 * t,
        np.where(t <= T, v0 * t + 0.5 * a * t**2, v0 * T + 0.5 * a * T**2 + v1 * (t - T)),
    )
    np.testing.assert_allclose(s, expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(sp.time_at(s), t, rtol=1e-10, atol=1e-9)  # and back


def test_a_speed_ramp_in_distance_integrates_dt_ds_equals_1_over_v():
    v0, v1, L = 60 / 3.6, 100 / 3.6, 300.0
    k = (v1 - v0) / L  # dv/ds (1/s)
    sp = SpeedProfile("distance", np.array([0.0, L]), np.array([v0, v1]))
    s = np.linspace(0.0, L, 301)
    t = sp.time_at(s)
    # t(s) = integral of ds / v(s), numerically, and in closed form ln(v/v0) / k
    numeric = integrate.cumulative_trapezoid(1.0 / (v0 + k * s), s, initial=0.0)
    np.testing.assert_allclose(t, numeric, rtol=1e-5)
    np.testing.assert_allclose(t, np.log((v0 + k * s) / v0) / k, rtol=1e-12)
    np.testing.assert_allclose(sp.distance_at(t), s, rtol=1e-10, atol=1e-9)
    # ds/dt = v(s): the speed the distance map implies is the table's
    tt = np.linspace(0.5, t[-1] - 0.5, 50)
    h = 1e-4
    dsdt = (sp.distance_at(tt + h) - sp.distance_at(tt - h)) / (2 * h)
    np.testing.assert_allclose(dsdt, v0 + k * sp.distance_at(tt), rtol=1e-6)


def test_a_table_of_several_segments_against_a_numerical_integral():
    x = np.array([0.0, 5.0, 12.0, 20.0])
    v = np.array([20.0, 25.0, 18.0, 18.0])
    sp = SpeedProfile("time", x, v)
    t = np.linspace(0.0, 25.0, 2501)
    numeric = integrate.cumulative_trapezoid(np.interp(t, x, v), t, initial=0.0)
    # the trapezoid rule is exact on a piecewise-linear speed whose knots are grid points
    np.testing.assert_allclose(sp.distance_at(t), numeric, rtol=1e-10, atol=1e-9)


def test_a_constant_speed_table_equals_the_constant_speed_path(model):
    profile = iso8608_profile("C", 300.0, seed=1)
    kw = {"wavelength_m": (1.5, 100.0), "settle_s": 3.0}
    t0, d0 = target_from_road(profile, model, 80 / 3.6, 1000.0, **kw)
    t1, d1 = target_from_road(profile, model, SpeedProfile.constant(80 / 3.6), 1000.0, **kw)
    assert t1.n_samples == t0.n_samples
    assert t1.metadata["speed_kmh"] == pytest.approx(80.0, rel=1e-4)
    for a, b in ((t0, t1), (d0, d1)):
        rms = np.sqrt(np.mean(a.samples**2, axis=0))
        err = np.sqrt(np.mean((a.samples - b.samples) ** 2, axis=0))
        assert np.all(err < 1e-5 * rms)
    # a table in distance with one speed is the same road too
    t2, _ = target_from_road(
        profile, model, SpeedProfile("distance", np.array([0.0]), np.array([80 / 3.6])), 1000.0,
        **kw,
    )  # fmt: skip
    assert np.abs(t2.samples - t0.samples).max() < 1e-5 * np.abs(t0.samples).max()


def test_wheel_inputs_at_a_varying_speed_read_the_road_at_each_axle():
    lam = 7.0  # m: a sine road, so each wheel's input is known in closed form
    s = np.arange(0, 400.0, 0.05)
    profile = make_profile(0.01 * np.sin(2 * np.pi * s / lam), 0.05)
    sp = SpeedProfile("time", np.array([0.0, 10.0]), np.array([15.0, 25.0]))
    vc = VehicleConfig()
    w = wheel_inputs(profile, vc, sp, 1000.0)  # finer than the profile: no anti-alias filter
    t = np.arange(w.n_samples) / 1000.0
    front = 15.0 * t + 0.5 * 1.0 * np.minimum(t, 10.0) ** 2 + 10.0 * np.maximum(t - 10.0, 0.0)
    assert 399.95 - 25.0 / 1000.0 < front[-1] <= 399.95 + 1e-9  # ends on the last sample
    for j, b in enumerate((0.0, (vc.alpha + vc.beta) * vc.wheelbase_m, vc.wheelbase_m)):
        x = front - b
        # on the road, away from its ends (the spline's boundary condition there
        # is the resampler's, the same at a constant speed)
        on = (x > 1.0) & (x < 398.0)
        np.testing.assert_allclose(
            w.samples[on, j], 0.01 * np.sin(2 * np.pi * x[on] / lam), atol=2e-6
        )


def test_a_varying_speed_target_agrees_with_the_wheel_inputs_route(model):
    """The target's inputs (the front's tapered road read at each axle's
    varying delay) against the wheel inputs read from the profile at each
    axle through delay-free responses; and the drive reproduces the target
    through the laboratory response (EQ 24)."""
    fs, settle = 200.0, 15.0
    core = iso8608_profile("C", 400.0, seed=9).samples[:, 0].copy()
    ramp = 0.5 * (1 - np.cos(np.pi * np.arange(400) / 399))
    core[:400] *= ramp
    core[-400:] *= ramp[::-1]
    profile = make_profile(np.concatenate([core, np.zeros(200)]), 0.05)
    sp = SpeedProfile("distance", np.array([0.0, 150.0, 410.0]), np.array([14.0, 26.0, 20.0]))
    target, drive = target_from_road(
        profile, model, sp, fs, detrend="none", taper_s=0.0, settle_s=settle, fade_s=0.5
    )
    assert target.metadata["speed_table"]["axis"] == "distance"
    assert target.metadata["road_duration_s"] == pytest.approx(
        float(sp.time_at(np.array([410.0]))[0]), abs=1 / fs
    )
    wheels = wheel_inputs(profile, model, sp, fs).samples
    lead = np.zeros((round(settle * fs), 3))
    x = np.vstack([lead, wheels, lead])

    def deflection_per_wheel(f):
        return wheel_to_deflection(model, f)[1:3]

    def drive_per_wheel(f):
        f = np.where(f == 0.0, 1e-4, f)
        return np.einsum(
            "ijf,jkf->ikf", shakers_from_deflections(model, f), deflection_per_wheel(f)
        )

    for ours, response in ((target, deflection_per_wheel), (drive, drive_per_wheel)):
        other = apply_frequency_response(x, fs, response)
        n = min(other.shape[0], ours.n_samples)
        diff = ours.samples[:n] - other[:n]
        scale = np.sqrt(np.mean(ours.samples**2, axis=0))
        assert np.all(np.sqrt(np.mean(diff**2, axis=0)) < 2e-3 * scale)
    lab = apply_frequency_response(drive.samples, fs, lambda f: lab_response(model, f))
    err = np.sqrt(np.mean((lab - target.samples) ** 2, axis=0))
    assert np.all(err < 1e-3 * np.sqrt(np.mean(target.samples**2, axis=0)))
    # and not the constant-speed road: the speed table changed the target
    t_const, _ = target_from_road(
        profile, model, 20.0, fs, detrend="none", taper_s=0.0, settle_s=settle, fade_s=0.5
    )
    assert t_const.n_samples != target.n_samples


def test_speed_tables_from_csv_and_toml(tmp_path):
    c = tmp_path / "speed.csv"
    c.write_text("time_s,speed_kmh\n0,60\n20,90\n")
    sp = read_speed_table(c)
    assert sp.axis == "time"
    np.testing.assert_allclose(sp.speed_m_s, [60 / 3.6, 90 / 3.6])
    t = tmp_path / "speed.toml"
    t.write_text('axis = "distance"\npoints = [[0, 60], [500, 80]]\n')
    sp = read_speed_table(t)
    assert sp.axis == "distance" and sp.points.tolist() == [0.0, 500.0]


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("s.csv", "time,kmh\n0,60\n", "header must be time_s,speed_kmh or distance_m,speed_kmh"),
        ("s.csv", "time_s,speed_kmh\n0,60\n10,-5\n", r"every speed must be > 0"),
        ("s.csv", "time_s,speed_kmh\n5,60\n2,70\n", "must start at >= 0 and increase strictly"),
        ("s.csv", "time_s,speed_kmh\n0,fast\n", "every row must be two numbers"),
        ("s.toml", 'axis = "lap"\npoints = [[0, 60]]\n', 'expected axis = "time" or "distance"'),
        ("s.csv", "time_s,speed_kmh\n", "no rows"),
    ],
)
def test_bad_speed_tables_are_refused_by_name(tmp_path, name, text, match):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError, match=match):
        read_speed_table(p)


def test_cli_speed_table(tmp_path, capsys):
    table = tmp_path / "speed.csv"
    table.write_text("distance_m,speed_kmh\n0,60\n200,90\n")
    out = tmp_path / "t.mcap"
    base = ["target", "from-road", "iso8608:C", "--length-m", "200", "--seed", "2"]
    assert main([*base, "--speed-table", str(table), "-o", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    k = (90 - 60) / 3.6 / 200
    road_s = math.log(90 / 60) / k  # t(s) = ln(v / v0) / k
    assert s["road_duration_s"] == pytest.approx(road_s, abs=2e-3)
    assert s["speed_table"] == {
        "axis": "distance",
        "points": [0.0, 200.0],
        "speed_kmh": [60.0, 90.0],
    }
    assert main([*base, "--speed-table", str(tmp_path / "none.csv"), "-o", str(out)]) == 2
    assert "speed table" in capsys.readouterr().err
    assert main([*base, "-o", str(out)]) == 2
    assert "give --speed-kmh or --speed-table" in capsys.readouterr().err
    both = [*base, "--speed-kmh", "60", "--speed-table", str(table), "-o", str(out)]
    with pytest.raises(SystemExit) as exc:  # argparse: not both
        main(both)
    assert exc.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
