"""Identification drives: spectra, levels, tapers, periodicity and the limit check."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import csd, welch

from rigctl.dsp.excitation import (
    check_excitation_limits,
    generate_excitation,
    predict_excitation_peaks,
)
from rigctl.errors import DriveLimitError, InputError
from rigctl.signals import TimeHistory

FS = 1000.0
DRIVES = ["middle_drive", "rear_drive"]


def _random(**kw):
    args = dict(sample_rate_hz=FS, duration_s=120.0, rms_m=0.004, band_hz=(0.5, 40.0), seed=0)
    args.update(kw)
    return generate_excitation(DRIVES, **args)


def test_random_has_the_requested_rms_and_starts_and_ends_at_zero():
    exc = _random(rms_m=[0.004, 0.002], taper_s=1.0)
    x = exc.drive.samples
    assert exc.drive.names == tuple(DRIVES)
    assert exc.drive.channels[0].kind == "setpoint" and exc.drive.channels[0].unit == "m"
    steady = x[1000:-1000]
    assert np.sqrt(np.mean(steady**2, axis=0)) == pytest.approx([0.004, 0.002], rel=0.03)
    assert np.all(x[0] == 0) and np.all(x[-1] == 0)
    # The taper is smooth: the first samples grow from zero without a step.
    assert np.max(np.abs(x[:5])) < 1e-3 * 0.004 * 10


def test_same_seed_same_drive_other_seed_other_drive():
    a, b, c = _random(seed=4), _random(seed=4), _random(seed=5)
    assert np.array_equal(a.drive.samples, b.drive.samples)
    assert not np.allclose(a.drive.samples, c.drive.samples)


def _band_psd(x, lo, hi):
    f, p = welch(x, fs=FS, nperseg=8192, axis=0)
    band = (f >= lo) & (f <= hi)
    return f, p, band


def test_white_spectrum_is_flat_in_band_and_small_outside():
    x = _random(spectrum="white").drive.samples
    f, p, band = _band_psd(x, 1.0, 38.0)
    flat = p[band]
    assert np.std(flat, axis=0).max() / np.mean(flat, axis=0).min() < 0.25
    # Beyond the quarter-octave roll-off (40 * 2**0.25 = 47.6 Hz) nothing is left.
    assert np.max(p[f > 60]) < 1e-4 * np.mean(flat)


def test_pink_spectrum_falls_as_one_over_f():
    x = _random(spectrum="pink").drive.samples
    f, p, _ = _band_psd(x, 1.0, 38.0)
    low = p[(f > 2) & (f < 4)].mean(axis=0)
    high = p[(f > 16) & (f < 32)].mean(axis=0)
    # PSD ~ 1/f: mean over [2, 4] vs [16, 32] is ln-averaged ratio 8.
    assert low / high == pytest.approx(8.0, rel=0.15)


def test_channels_are_uncorrelated():
    x = _random().drive.samples
    f, pxy = csd(x[:, 0], x[:, 1], fs=FS, nperseg=4096)
    _, pxx = welch(x[:, 0], fs=FS, nperseg=4096)
    _, pyy = welch(x[:, 1], fs=FS, nperseg=4096)
    band = (f > 1) & (f < 38)
    coh = np.abs(pxy[band]) ** 2 / (pxx[band] * pyy[band])
    assert np.mean(coh) < 0.05  # about 1/n_averages for independent noise


def test_periodic_random_repeats_within_blocks_and_lists_steady_periods():
    exc = _random(signal="periodic-random", frame_s=4.0, periods_per_block=3, duration_s=60.0)
    x = exc.drive.samples
    n = exc.frame_length
    assert n == 4000
    assert exc.settings["n_blocks"] == 5
    starts = exc.segment_starts
    # Steady periods are periods 1 and 2 of each block, minus the tapered ones.
    assert starts[0] == n  # period 1 of block 0 (after the 1 s taper-in)
    for s in starts:
        p = s // n
        assert p % 3 in (1, 2)
        assert s >= exc.taper_samples and s + n <= len(x) - exc.taper_samples
        first_steady = (p // 3 * 3 + 1) * n  # period 1 of the same block
        assert np.array_equal(x[s : s + n], x[first_steady : first_steady + n])
    assert len(x) - exc.taper_samples < starts[-1] + 2 * n  # the tapered last period is left out
    assert np.all(x[0] == 0) and np.all(x[-1] == 0)
    rms = np.sqrt(np.mean(x[starts[0] : starts[0] + n] ** 2, axis=0))
    assert rms == pytest.approx([0.004, 0.004], rel=1e-9)


def test_periodic_random_block_changes_do_not_step():
    exc = _random(signal="periodic-random", frame_s=4.0, periods_per_block=3, duration_s=60.0)
    v = np.abs(np.diff(exc.drive.samples, axis=0)) * FS
    n = exc.frame_length
    inside = np.concatenate([v[b * 3 * n + n : b * 3 * n + 3 * n - 1] for b in range(5)])
    boundaries = np.concatenate([v[b * 3 * n - 5 : b * 3 * n + n // 2] for b in range(1, 5)])
    # The cross-fade keeps the velocity at the block changes within the
    # steady-state range (a jump of 4 mm in one sample would be 4 m/s).
    assert boundaries.max() < 1.5 * inside.max()


def test_frf_settings_suit_the_signal():
    per = _random(signal="periodic-random", frame_s=4.0, duration_s=60.0)
    assert per.frf_settings() == {
        "segment_length": 4000, "window": "boxcar", "segment_starts": per.segment_starts,
    }  # fmt: skip
    assert _random().frf_settings(segment_length=2048) == {
        "segment_length": 2048, "window": "hann", "overlap": 0.5,
    }  # fmt: skip


def test_bad_settings_are_refused():
    with pytest.raises(InputError, match="signal must be one of"):
        _random(signal="burst")
    with pytest.raises(InputError, match="spectrum must be one of"):
        _random(spectrum="blue")
    with pytest.raises(InputError, match="Nyquist"):
        _random(band_hz=(1.0, 480.0))
    with pytest.raises(InputError, match="0 < low < high"):
        _random(band_hz=(40.0, 1.0))
    with pytest.raises(InputError, match="rms_m must be one number or one per channel"):
        _random(rms_m=[0.001, 0.002, 0.003])
    with pytest.raises(InputError, match="rms_m must be finite and > 0"):
        _random(rms_m=-0.001)
    with pytest.raises(InputError, match="at least 2 blocks"):
        _random(signal="periodic-random", frame_s=8.0, duration_s=30.0)
    with pytest.raises(InputError, match="settle_periods"):
        _random(signal="periodic-random", frame_s=1.0, periods_per_block=2, settle_periods=2)
    with pytest.raises(InputError, match="too short"):
        _random(duration_s=1.5, taper_s=1.0)
    with pytest.raises(InputError, match="at least one drive"):
        generate_excitation([], sample_rate_hz=FS, duration_s=10, rms_m=0.001)


def _sine(amplitude, freq_hz, n=5000):
    t = np.arange(n) / FS
    return TimeHistory(FS, ["middle_drive"], amplitude * np.sin(2 * np.pi * freq_hz * t))


def test_peaks_of_a_sine_match_the_sampled_derivatives():
    a, f = 0.01, 10.0
    peaks = predict_excitation_peaks(_sine(a, f))["middle_drive"]
    s = np.sin(np.pi * f / FS)
    assert peaks.displacement_m == pytest.approx(a, rel=1e-6)
    # First and second differences of a sampled sine: 2 a sin(pi f/fs) fs and 4 a sin^2 fs^2.
    # (the velocity peak falls half a sample off the grid: cos(pi f / fs) lower)
    assert peaks.velocity_m_s == pytest.approx(2 * a * s * FS * np.cos(np.pi * f / FS), rel=1e-6)
    assert peaks.acceleration_m_s2 == pytest.approx(4 * a * s**2 * FS**2, rel=1e-4)
    assert peaks.velocity_m_s == pytest.approx(2 * np.pi * f * a, rel=1e-3)


def test_a_moderate_level_fits_the_default_rig(rig_config):
    exc = _random(rms_m=0.0005)
    headroom = check_excitation_limits(exc, rig_config.actuators)
    assert check_excitation_limits(exc, rig_config) == headroom
    assert set(headroom) == set(DRIVES)
    assert all(h > 1 for h in headroom.values())


def test_the_default_identification_level_fits_the_default_rig(rig_config):
    ident = rig_config.iteration.identify
    exc = _random(rms_m=ident.level_rms_m, band_hz=ident.band_hz, spectrum=ident.spectrum)
    headroom = check_excitation_limits(exc, rig_config)
    assert all(h > 1.2 for h in headroom.values())


def test_a_4mm_identification_to_40hz_is_too_fast_for_the_default_rig(rig_config):
    # 4 mm RMS of pink noise (PSD ~ 1/f) over 0.5-40 Hz: the acceleration RMS is
    # 4 mm * (2 pi)^2 * sqrt((40^4 - 0.5^4) / (4 ln 80)) = 60 m/s^2, peaks of
    # about 4.7 sigma in two minutes, far above the 60 m/s^2 limit (the velocity,
    # 0.34 m/s RMS, is over its 1 m/s limit too). Refused before anything moves.
    exc = _random(rms_m=0.004, band_hz=(0.5, 40.0), spectrum="pink")
    peaks = predict_excitation_peaks(exc)["middle_drive"]
    assert peaks.acceleration_m_s2 == pytest.approx(4.7 * 60.0, rel=0.2)
    assert peaks.velocity_m_s == pytest.approx(4.7 * 0.34, rel=0.2)
    with pytest.raises(DriveLimitError, match=r"peak velocity .* would fit every limit") as e:
        check_excitation_limits(exc, rig_config.actuators)
    assert e.value.limit == 1.0
    # The level it suggests is the acceleration's (the tighter limit), not the velocity's.
    msg = str(e.value)
    suggested = float(msg.split("at most ")[1].split(" m", maxsplit=1)[0])
    now = float(msg.split("(now ")[1].split(" m", maxsplit=1)[0])
    assert suggested < 0.25 * now
    fits = exc.drive.replace(samples=exc.drive.samples * suggested / now * 0.99)
    check_excitation_limits(fits, rig_config.actuators)


def test_headroom_is_the_scale_at_which_a_limit_is_reached(rig_config):
    exc = _random(rms_m=0.0005)
    h = check_excitation_limits(exc, rig_config.actuators)
    scale = min(h.values())
    scaled = exc.drive.replace(samples=exc.drive.samples * scale * 0.999)
    check_excitation_limits(scaled, rig_config.actuators)
    too_much = exc.drive.replace(samples=exc.drive.samples * scale * 1.01)
    with pytest.raises(DriveLimitError, match="exceeds"):
        check_excitation_limits(too_much, rig_config.actuators)


def test_velocity_limit_refuses_and_names_channel_and_limit(rig_config):
    # 1 mm at 150 Hz: 2 a sin(pi f/fs) fs = 0.908 m/s... at 180 Hz 1.07 m/s
    # (the acceleration is over its limit too: velocity is checked first).
    th = TimeHistory(FS, ["rear_drive"], _sine(0.001, 180.0).samples)
    with pytest.raises(
        DriveLimitError, match=r"'rear_drive' \(actuator 'rear'\): peak velocity"
    ) as e:
        check_excitation_limits(th, rig_config.actuators)
    assert e.value.channel == "rear_drive"
    assert e.value.limit == 1.0
    assert e.value.value == pytest.approx(2 * 0.001 * np.sin(np.pi * 0.18) * FS, rel=0.01)


def test_stroke_and_acceleration_limits(rig_config):
    with pytest.raises(DriveLimitError, match=r"displacement about home 0\.15 m") as e:
        check_excitation_limits(_sine(0.15, 0.5), rig_config.actuators)
    assert e.value.limit == 0.1
    with pytest.raises(DriveLimitError, match="acceleration"):
        check_excitation_limits(_sine(0.01, 15.0), rig_config.actuators)  # 89 m/s^2
    with pytest.raises(DriveLimitError, match=r"0.9 x the limit"):
        check_excitation_limits(_sine(0.095, 0.5), rig_config.actuators, margin=0.9)


def test_a_channel_that_drives_no_actuator_is_refused(rig_config):
    th = TimeHistory(FS, ["front_drive"], _sine(0.001, 1.0).samples)
    with pytest.raises(DriveLimitError, match="'front_drive' drives no actuator"):
        check_excitation_limits(th, rig_config.actuators)
    with pytest.raises(InputError, match="margin"):
        check_excitation_limits(th, rig_config.actuators, margin=0)
