"""Acceptance metrics against exact values."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rigctl.dsp.metrics import (
    band_pass,
    band_rms_error_pct,
    band_split,
    correlation,
    error_spectrum,
    noise_floor_pct,
    peak_error_pct,
    rms_error_pct,
    tracking_metrics,
)
from rigctl.errors import SignalError
from rigctl.signals import TimeHistory

FS = 500.0


@pytest.fixture
def target():
    t = np.arange(20000) / FS
    return np.column_stack([0.01 * np.sin(2 * np.pi * 1.3 * t), 2000 * np.cos(2 * np.pi * 4.1 * t)])


def test_rms_error_of_a_scaled_response_is_the_scale_error(target):
    response = target * np.array([0.9, 1.05])
    assert rms_error_pct(target, response) == pytest.approx([10.0, 5.0], rel=1e-12)
    assert rms_error_pct(target, target) == pytest.approx([0.0, 0.0], abs=1e-12)


def test_peak_error_is_signed(target):
    assert peak_error_pct(target, target * np.array([1.1, 0.8])) == pytest.approx([10.0, -20.0])


def test_correlation(target):
    rng = np.random.default_rng(0)
    assert correlation(target, 3 * target + 1) == pytest.approx([1.0, 1.0])
    assert correlation(target, -target) == pytest.approx([-1.0, -1.0])
    noise = rng.standard_normal(target.shape)
    assert np.all(np.abs(correlation(target, noise)) < 0.05)
    assert correlation(target, np.zeros_like(target)) == pytest.approx([0.0, 0.0])


def test_noise_floor_matches_a_perfect_drive_with_measurement_noise(target):
    rng = np.random.default_rng(1)
    sigma = np.array([0.0002, 30.0])
    response = target + sigma * rng.standard_normal(target.shape)
    floor = noise_floor_pct(target, sigma)
    # rms(target) = amplitude / sqrt(2): floor = 100 sigma sqrt(2) / amplitude
    assert floor == pytest.approx(100 * sigma * np.sqrt(2) / np.array([0.01, 2000]), rel=1e-3)
    assert rms_error_pct(target, response) == pytest.approx(floor, rel=0.03)
    with pytest.raises(SignalError, match="noise_std"):
        noise_floor_pct(target, -1.0)


def test_error_spectrum_integrates_to_the_mean_square_error(target):
    rng = np.random.default_rng(2)
    err = np.array([0.001, 10.0]) * rng.standard_normal(target.shape)
    f, psd = error_spectrum(target, target - err, FS, segment_length=1024)
    assert psd.shape == (513, 2)
    df = f[1] - f[0]
    assert np.sum(psd, axis=0) * df == pytest.approx(np.mean(err**2, axis=0), rel=0.05)


def test_time_histories_are_matched_by_name(target):
    tgt = TimeHistory(FS, ["middle_lvdt", "middle_load"], target)
    recording = TimeHistory(
        FS, ["middle_load", "other", "middle_lvdt"],
        np.column_stack([target[:, 1] * 0.9, np.zeros(len(target)), target[:, 0]]),
    )  # fmt: skip
    assert rms_error_pct(tgt, recording) == pytest.approx([0.0, 10.0], abs=1e-9)
    summary = tracking_metrics(tgt, recording)
    json.dumps(summary)
    assert summary["middle_load"]["rms_error_pct"] == pytest.approx(10.0)
    assert summary["middle_lvdt"]["correlation"] == pytest.approx(1.0)
    f, _ = error_spectrum(tgt, recording, segment_length=256)
    assert f[-1] == pytest.approx(FS / 2)
    with pytest.raises(SignalError, match="response has no channel 'middle_lvdt'"):
        rms_error_pct(tgt, recording.select(["middle_load"]))
    with pytest.raises(SignalError, match="sampled at 250 Hz"):
        rms_error_pct(tgt, TimeHistory(250.0, tgt.channels, target))


def test_bad_inputs_name_what_is_wrong(target):
    with pytest.raises(
        SignalError, match=r"target has shape \(20000, 2\) but response has \(20000, 1\)"
    ):
        rms_error_pct(target, target[:, :1])
    with pytest.raises(SignalError, match="empty"):
        rms_error_pct(np.zeros((0, 2)), np.zeros((0, 2)))
    zero = target.copy()
    zero[:, 1] = 0
    with pytest.raises(SignalError, match="target channel 'ch1' has zero RMS"):
        rms_error_pct(zero, target)
    with pytest.raises(SignalError, match="finite"):
        rms_error_pct(target, target * np.nan)
    with pytest.raises(SignalError, match="fs_hz"):
        error_spectrum(target, target)


def test_band_split_puts_each_tone_in_its_part_and_the_parts_add_up():
    # Whole cycles of 0.1, 5 and 60 Hz in a 20 s record: each tone's power
    # (amplitude^2 / 2) lands in one part, exactly.
    t = np.arange(round(20 * FS)) / FS
    x = (
        3.0 * np.sin(2 * np.pi * 0.1 * t)
        + 2.0 * np.sin(2 * np.pi * 5.0 * t)
        + 1.0 * np.cos(2 * np.pi * 60.0 * t)
    )
    below, inside, above = band_split(x, FS, (0.3, 40.0))
    np.testing.assert_allclose([below[0], inside[0], above[0]], [4.5, 2.0, 0.5], rtol=1e-9)
    # Parseval: any signal's parts add up to its variance (odd length: no Nyquist line).
    noise = np.random.default_rng(4).standard_normal((1001, 3)) + 7.0
    parts = band_split(noise, FS, (1.0, 30.0))
    np.testing.assert_allclose(sum(parts), noise.var(axis=0), rtol=1e-12)
    np.testing.assert_allclose(
        sum(band_split(noise[:1000], FS, (1.0, 30.0))), noise[:1000].var(axis=0), rtol=1e-12
    )


def test_band_pass_is_zero_phase_and_keeps_only_the_band():
    t = np.arange(round(20 * FS)) / FS
    inband = 2.0 * np.sin(2 * np.pi * 5.0 * t + 0.7)
    x = inband + 3.0 * np.sin(2 * np.pi * 0.1 * t) + np.cos(2 * np.pi * 60.0 * t)
    np.testing.assert_allclose(band_pass(x, FS, (0.3, 40.0)), inband, atol=1e-9)
    y = band_pass(np.column_stack([x, -x]), FS, (0.3, 40.0))
    np.testing.assert_allclose(y[:, 1], -inband, atol=1e-9)


def test_band_rms_error_shares_the_full_figures_denominator(target):
    t = np.arange(target.shape[0]) / FS
    slow = 0.001 * np.sin(2 * np.pi * 0.05 * t)  # 20 s period: below a 0.3 Hz band
    response = 0.95 * target + slow[:, None] * np.array([1.0, 0.0])
    band = band_rms_error_pct(target, response, FS, (0.3, 40.0))
    # In band only the 5% scale error is left; the sag shows in the full figure.
    np.testing.assert_allclose(band, [5.0, 5.0], rtol=1e-9)
    full = rms_error_pct(target, response)
    below, _, _ = band_split(target - response, FS, (0.3, 40.0))
    t_rms = np.sqrt(np.mean(target**2, axis=0))
    np.testing.assert_allclose(full**2, band**2 + 1e4 * below / t_rms**2, rtol=1e-9)
    assert full[0] > band[0] and full[1] == pytest.approx(band[1])
    with pytest.raises(SignalError, match=r"band must be \(low, high\) Hz"):
        band_split(target, FS, (5.0, 2.0))
