"""Tests of rigctl.road: profiles, ISO 8608 synthesis, distance to time, wheel
inputs, and road-to-target/drive computation through the pitch-plane model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import signal

from rigctl.config import VehicleConfig
from rigctl.dsp.filtering import apply_frequency_response
from rigctl.errors import InputError, SignalError
from rigctl.road import (
    ISO8608_BAND,
    ISO8608_CLASSES,
    band_pass,
    iso8608_gd,
    iso8608_profile,
    iso8608_rms,
    make_profile,
    profile_to_time,
    remove_parabola,
    settling_time,
    target_from_road,
    wheel_inputs,
)
from rigctl.signals import TimeHistory
from rigctl.vehicle.response import lab_response, shakers_from_deflections, wheel_to_deflection

V85 = 85 / 3.6  # m/s
PAPER_SPACING = 0.0496465  # m, the paper's profilometer


# --------------------------------------------------------------------------- ISO 8608


def test_iso8608_class_means():
    assert iso8608_gd("A") == pytest.approx(16e-6)
    assert iso8608_gd("c") == pytest.approx(256e-6)
    assert iso8608_gd("H") == pytest.approx(16e-6 * 4**7)
    assert list(ISO8608_CLASSES) == list("ABCDEFGH")


def test_iso8608_rms_over_the_band():
    # sigma^2 = Gd(n0) n0^2 (1/n1 - 1/n2): class C over the ISO band is 15.2 mm;
    # the "about 16 mm" of the literature is the band 0.01-10 cycles/m
    assert iso8608_rms("C") == pytest.approx(math.sqrt(256e-6 * 0.01 * (1 / 0.011 - 1 / 2.83)))
    assert iso8608_rms("C") == pytest.approx(0.01523, abs=2e-5)
    assert iso8608_rms("C", (0.01, 10.0)) == pytest.approx(0.0160, abs=1e-4)
    assert iso8608_rms("D") == pytest.approx(2 * iso8608_rms("C"))  # x4 in PSD, x2 in RMS


def test_one_km_class_c_profile_rms():
    p = iso8608_profile("C", 1000.0, seed=3, band=(0.01, 10.0))
    z = p.samples[:, 0]
    # fixed amplitudes, random phases: the mean square is exactly sum(Gd dn)
    assert np.sqrt(np.mean(z**2)) == pytest.approx(p.metadata["rms_m"], rel=1e-10)
    # ... the Riemann sum (dn = 1 mm^-1) of the integral: close to 16 mm
    assert p.metadata["rms_m"] == pytest.approx(iso8608_rms("C", (0.01, 10.0)), rel=0.05)
    assert abs(z.mean()) < 1e-12
    assert p.metadata["axis"] == "distance" and p.sample_rate == pytest.approx(20.0)


def test_welch_psd_level_and_slope():
    p = iso8608_profile("C", 10_000.0, seed=11)
    n_s, psd = signal.welch(p.samples[:, 0], fs=p.sample_rate, nperseg=4096)  # m^3
    band = (n_s >= 0.05) & (n_s <= 2.0)  # inside ISO8608_BAND, clear of its edges
    x, y = np.log10(n_s[band] / 0.1), np.log10(psd[band])
    slope, level = np.polyfit(x, y, 1)
    assert slope == pytest.approx(-2.0, abs=0.1)
    # Tolerance from the estimator's variance: Welch with 50 % overlapping Hann
    # segments has a relative variance ~1.06/K per bin for a Gaussian process
    # (K segments; our fixed amplitudes scatter less, so this is conservative),
    # and adjacent Hann bins are correlated (~half as many independent points).
    k = 2 * p.n_samples // 4096 - 1
    sigma_log10 = math.sqrt(1.06 / k) / math.log(10)
    design = np.column_stack([x, np.ones_like(x)])
    cov = sigma_log10**2 * np.linalg.inv(design.T @ design) * 2.0
    se_level = math.sqrt(cov[1, 1])
    assert abs(level - math.log10(256e-6)) < 4 * se_level
    assert 4 * se_level < math.log10(2.0)  # tight enough to tell class C from B and D
    resid = y - (slope * x + level)
    assert np.std(resid) < 1.2 * sigma_log10


def test_same_seed_same_profile():
    a = iso8608_profile("B", 200.0, seed=42)
    b = iso8608_profile("B", 200.0, seed=42)
    c = iso8608_profile("B", 200.0, seed=43)
    assert np.array_equal(a.samples, b.samples)
    assert not np.allclose(a.samples, c.samples)
    assert a.metadata["seed"] == 42 and a.metadata["source"] == "iso8608:B"


def test_iso8608_band_is_recorded_and_cut_below_nyquist():
    p = iso8608_profile("A", 100.0, spacing_m=0.25)  # Nyquist 2 cycles/m
    lo, hi = p.metadata["band_cycles_per_m"]
    assert lo == pytest.approx(0.02)  # first harmonic of 100 m above 0.011
    assert hi <= 0.9 * 2.0
    assert ISO8608_BAND == (0.011, 2.83)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"road_class": "Z", "length_m": 100.0}, "road_class must be one of"),
        ({"road_class": "C", "length_m": 0.0}, "length_m must be finite and > 0"),
        ({"road_class": "C", "length_m": 0.1}, "shorter than 4 spacings"),
        ({"road_class": "C", "length_m": 100.0, "spacing_m": -1}, "spacing_m must be"),
        ({"road_class": "C", "length_m": 100.0, "band": (2.0, 1.0)}, "band must be"),
        ({"road_class": "C", "length_m": 10.0, "band": (0.011, 0.05)}, "no harmonic"),
    ],
)
def test_iso8608_bad_arguments(kwargs, match):
    with pytest.raises(InputError, match=match):
        iso8608_profile(**kwargs)


# --------------------------------------------------------------------------- profiles


def test_remove_parabola_recovers_the_road_and_the_coefficients():
    s = np.arange(0, 500.0, PAPER_SPACING)
    wave = 0.01 * np.sin(2 * np.pi * s / 3.7)
    road = wave - np.polyval(np.polyfit(s, wave, 2), s)  # no quadratic part of its own
    a, b, c = 0.3, -2e-3, 4e-5
    p = make_profile(road + a + b * s + c * s**2, PAPER_SPACING)
    out = remove_parabola(p)
    assert_allclose(out.samples[:, 0], road, atol=1e-9)
    mid = 0.5 * (s[0] + s[-1])
    c0, c1, c2 = out.metadata["parabola"]["elevation"]  # about the mid-point
    assert c2 == pytest.approx(c, rel=1e-6)
    assert c1 == pytest.approx(b + 2 * c * mid, rel=1e-6)
    assert c0 == pytest.approx(a + b * mid + c * mid**2, rel=1e-6)
    exact = remove_parabola(make_profile(a + b * s + c * s**2, PAPER_SPACING))
    assert np.abs(exact.samples).max() < 1e-10


def test_band_pass_keeps_the_band():
    s = np.arange(0, 2000.0, 0.05)
    inside = np.sin(2 * np.pi * s / 10.0)
    too_long = np.sin(2 * np.pi * s / 500.0)
    too_short = np.sin(2 * np.pi * s / 0.25)
    p = make_profile(inside + too_long + too_short, 0.05)
    out = band_pass(p, (1.0, 100.0)).samples[:, 0]
    core = slice(4000, -4000)  # away from the ends
    assert_allclose(out[core], inside[core], atol=0.01)
    with pytest.raises(InputError, match="wavelength band must be"):
        band_pass(p, (100.0, 1.0))
    with pytest.raises(InputError, match="below twice the profile spacing"):
        band_pass(p, (0.05, None))


def test_profile_to_time_upsamples_and_downsamples_a_wave():
    wavelength = 8.0  # m
    s = np.arange(0, 400.0, PAPER_SPACING)
    p = make_profile(0.02 * np.sin(2 * np.pi * s / wavelength), PAPER_SPACING)
    for speed, rate in ((V85, 1000.0), (50 / 3.6, 100.0)):  # 0.024 m and 0.139 m steps
        th = profile_to_time(p, speed, rate)
        t = th.time
        expected = 0.02 * np.sin(2 * np.pi * speed * t / wavelength)
        core = slice(int(2 * rate), -int(2 * rate))
        assert_allclose(th.samples[core, 0], expected[core], atol=1e-5)
        assert th.metadata["axis"] == "time" and th.sample_rate == rate
        assert th.n_samples == math.floor(s[-1] / (speed / rate) + 1e-9) + 1


def test_profile_to_time_suppresses_aliasing():
    # 0.2 m waves at 13.9 m/s are 69 Hz: above the 50 Hz Nyquist of 100 Hz
    s = np.arange(0, 400.0, PAPER_SPACING)
    p = make_profile(0.01 * np.sin(2 * np.pi * s / 0.2), PAPER_SPACING)
    th = profile_to_time(p, 50 / 3.6, 100.0)
    assert np.sqrt(np.mean(th.samples[300:-300] ** 2)) < 0.03 * 0.01 / math.sqrt(2)


def test_profile_errors():
    p = make_profile(np.zeros(100), 0.05)
    with pytest.raises(InputError, match="speed_m_s must be finite and > 0"):
        profile_to_time(p, 0.0, 1000.0)
    with pytest.raises(InputError, match="speed_m_s"):
        profile_to_time(p, float("nan"), 1000.0)
    with pytest.raises(InputError, match="sample_rate_hz"):
        profile_to_time(p, 10.0, -1.0)
    with pytest.raises(SignalError, match="profile is empty"):
        profile_to_time(make_profile(np.zeros(1), 0.05), 10.0, 1000.0)
    timed = TimeHistory(100.0, ["x"], np.zeros(10))
    with pytest.raises(SignalError, match="distance axis"):
        remove_parabola(timed)
    with pytest.raises(SignalError, match="must be a TimeHistory"):
        remove_parabola(np.zeros(10))


def test_wheel_inputs_carry_the_wheelbase_delays():
    vehicle = VehicleConfig()
    s = np.arange(0, 200.0, 0.05)

    def bump(x):
        return 0.03 * np.exp(-(((x - 60.0) / 1.5) ** 2))

    p = make_profile(bump(s), 0.05)
    th = wheel_inputs(p, vehicle, V85, 1000.0)
    assert th.names == ("front_road", "middle_road", "rear_road")
    t = th.time
    tau_mid = (vehicle.alpha + vehicle.beta) * vehicle.wheelbase_m / V85
    tau_rear = (vehicle.alpha + vehicle.gamma) * vehicle.wheelbase_m / V85
    assert th.metadata["wheel_delays_s"] == pytest.approx([0.0, tau_mid, tau_rear])
    assert_allclose(th["front_road"], bump(V85 * t), atol=1e-6)
    assert_allclose(th["middle_road"], bump(V85 * (t - tau_mid)), atol=1e-6)
    assert_allclose(th["rear_road"], bump(V85 * (t - tau_rear)), atol=1e-6)


def test_several_tracks_are_averaged_unless_one_is_named():
    p = make_profile(np.column_stack([np.ones(50), 3 * np.ones(50)]), 0.1, names=("left", "right"))
    th = wheel_inputs(p, VehicleConfig(), 10.0, 100.0)
    assert_allclose(th["front_road"], 2.0)
    th = wheel_inputs(p, VehicleConfig(), 10.0, 100.0, channel="right")
    assert_allclose(th["front_road"], 3.0)
    with pytest.raises(SignalError, match="no channel 'middle'"):
        wheel_inputs(p, VehicleConfig(), 10.0, 100.0, channel="middle")


# --------------------------------------------------------------------------- targets


@pytest.fixture(scope="module")
def model():
    from rigctl.vehicle.model import PitchPlaneModel

    return PitchPlaneModel.from_config(VehicleConfig())


@pytest.fixture(scope="module")
def road_case(model):
    profile = iso8608_profile("C", 600.0, seed=5)
    target, drive = target_from_road(profile, VehicleConfig(), V85, 200.0)
    return profile, target, drive


def test_target_and_drive_channels_and_time_base(road_case):
    profile, target, drive = road_case
    assert target.names == ("middle_lvdt", "rear_lvdt")
    assert drive.names == ("middle_drive", "rear_drive")
    assert {c.kind for c in target.channels} == {"lvdt"}
    assert {c.kind for c in drive.channels} == {"setpoint"}
    assert target.sample_rate == drive.sample_rate == 200.0
    meta = drive.metadata
    road_s = meta["road_duration_s"]
    assert road_s == pytest.approx(profile.duration / V85, abs=0.01)  # 600 m at 85 km/h
    assert drive.duration == pytest.approx(
        road_s + meta["lead_in_s"] + meta["lead_out_s"], abs=0.01
    )
    assert meta["source"] == "iso8608:C" and meta["seed"] == 5 and meta["speed_kmh"] == 85.0


def test_drive_starts_and_ends_at_rest(road_case, model):
    _, target, drive = road_case
    for th in (target, drive):
        assert np.all(th.samples[0] == 0.0) and np.all(th.samples[-1] == 0.0)
        step = np.abs(np.diff(th.samples, axis=0))
        # the first and last steps are far below the typical step: no jump
        assert step[0].max() < 1e-4 * step.mean() and step[-1].max() < 1e-4 * step.mean()
    # the lead-in lets the body settle to 0.1 %: the residual the fade removes is tiny
    assert drive.metadata["end_residual_m"] < 1e-3 * np.abs(drive.samples).max()
    lead = drive.metadata["lead_in_s"]
    assert lead >= settling_time(model, V85) + drive.metadata["fade_s"]


def test_drive_reproduces_the_target_through_the_lab_response(road_case, model):
    """Playing the model-based drive on the model of the rig (front axle on the
    stand) gives the on-road deflections: the consistency of EQ 24."""
    _, target, drive = road_case
    lab = apply_frequency_response(
        drive.samples, drive.sample_rate, lambda f: lab_response(model, f)
    )
    err = lab - target.samples
    rms = np.sqrt(np.mean(target.samples**2, axis=0))
    assert np.all(np.sqrt(np.mean(err**2, axis=0)) < 1e-3 * rms)
    assert np.all(np.abs(err).max(axis=0) < 1e-2 * rms)


def test_drive_reproduces_the_target_in_the_time_domain_simulation(road_case, model):
    """The same check through C's time-domain simulation of the rig (front
    axle fixed, first-order-hold recursions): an independent discretisation."""
    from rigctl.vehicle.simulate import simulate_time_history

    _, target, drive = road_case
    sim = simulate_time_history(model, drive)
    for ch in target.names:
        err = sim[ch] - target[ch]
        assert np.sqrt(np.mean(err**2)) < 1e-3 * np.sqrt(np.mean(target[ch] ** 2))


def test_delays_in_distance_agree_with_delays_in_frequency(model):
    """Independent route: the three wheel inputs interpolated at each axle's
    position (:func:`wheel_inputs`) through delay-free responses must give the
    targets and drives that target_from_road gets from the front wheel alone."""
    fs, settle = 200.0, 15.0
    core = iso8608_profile("C", 400.0, seed=9).samples[:, 0].copy()
    ramp = 0.5 * (1 - np.cos(np.pi * np.arange(400) / 399))  # 20 m fade at 0.05 m
    core[:400] *= ramp
    core[-400:] *= ramp[::-1]
    # level road beyond the wheelbase at the end: every wheel leaves the profile
    # before the front wheel's time base ends
    profile = make_profile(np.concatenate([core, np.zeros(200)]), 0.05)
    target, drive = target_from_road(
        profile, model, V85, fs, detrend="none", taper_s=0.0, settle_s=settle, fade_s=0.5
    )
    wheels = wheel_inputs(profile, model, V85, fs).samples
    lead = np.zeros((round(settle * fs), 3))
    x = np.vstack([lead, wheels, lead])

    def deflection_per_wheel(f):
        return wheel_to_deflection(model, f)[1:3]  # (2, 3, n_f): X_2, X_3 per X_F, Y_F, Z_F

    def drive_per_wheel(f):
        # The lab response is singular at 0 Hz (tilting the trailer about the
        # front stand deflects no spring), so its inverse there is the limit
        # f -> 0, taken at 1e-4 Hz (below the grid's first line of 5e-3 Hz).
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


def test_overlap_add_and_padded_targets_agree_on_a_long_road(model):
    """The long-record path (overlap-add of the windowed impulse response,
    bounded memory) gives the single padded FFT's result on 10 km of road."""
    p = iso8608_profile("C", 10_000.0, seed=2)
    padded = target_from_road(p, model, V85, 200.0, method="padded")
    ola = target_from_road(p, model, V85, 200.0, method="overlap-add")
    for a, b in zip(padded, ola, strict=True):
        scale = np.sqrt(np.mean(a.samples**2, axis=0))
        assert np.all(np.sqrt(np.mean((a.samples - b.samples) ** 2, axis=0)) < 1e-6 * scale)


def test_parabola_detrend_of_a_profilometer_record(model):
    s = np.arange(0, 300.0, PAPER_SPACING)
    base = iso8608_profile("B", 300.0, spacing_m=PAPER_SPACING, seed=1)
    raw = make_profile(base.samples[:, 0] + 0.5 - 1e-3 * s + 2e-5 * s**2, PAPER_SPACING)
    t_raw, d_raw = target_from_road(raw, model, V85, 100.0, detrend="parabola")
    _, d_ref = target_from_road(base, model, V85, 100.0, detrend="parabola")
    assert_allclose(d_raw.samples, d_ref.samples, atol=1e-9)
    assert t_raw.metadata["detrend"] == "parabola"


def test_target_from_road_bad_arguments(model):
    p = iso8608_profile("C", 100.0, seed=0)
    with pytest.raises(InputError, match="speed_m_s must be finite and > 0"):
        target_from_road(p, model, 0.0, 1000.0)
    with pytest.raises(InputError, match="detrend must be"):
        target_from_road(p, model, V85, 1000.0, detrend="cubic")
    with pytest.raises(InputError, match=r"fade_s .* must not exceed settle_s"):
        target_from_road(p, model, V85, 1000.0, settle_s=1.0, fade_s=2.0)
    with pytest.raises(SignalError, match="profile is empty"):
        target_from_road(make_profile(np.zeros(1), 0.05), model, V85, 1000.0)
    with pytest.raises(InputError, match="vehicle must be"):
        wheel_inputs(p, "tanker", V85, 1000.0)
