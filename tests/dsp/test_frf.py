"""FRF estimation against the exact responses of known linear systems."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rigctl.dsp.excitation import generate_excitation
from rigctl.dsp.frf import FrequencyResponse, estimate_frf
from rigctl.errors import InputError, SignalError
from rigctl.signals import TimeHistory

FS = 64.0


def _white(n, n_ch, seed):
    return np.random.default_rng(seed).standard_normal((n, n_ch))


def _rel_err(est, exact):
    """Error per line relative to each pair's peak |H| (anti-resonances make a
    line-by-line relative error meaningless)."""
    peak = np.max(np.abs(exact), axis=-1, keepdims=True)
    return np.abs(est - exact) / peak


def test_h1_matches_the_exact_2x2_response_without_noise(two_by_two):
    x = _white(2**17, 2, 1)
    y = two_by_two.simulate(x)
    frf = estimate_frf(x, y, FS, segment_length=2048, estimator="H1")
    assert frf.H.shape == (2, 2, 1025)
    assert frf.coherence.shape == (2, 1025)
    band = (frf.freq_hz > 0.5) & (frf.freq_hz < 20)
    exact = two_by_two.frf(frf.freq_hz)
    # Hann leakage at 1/32 Hz resolution (the 2 Hz peak is 0.32 Hz wide) and
    # the random error of 127 averages: a few percent at the peak, far less
    # elsewhere.
    err = _rel_err(frf.H[:, :, band], exact[:, :, band])
    assert np.max(err) < 0.03
    assert np.median(err) < 1e-3
    assert np.min(frf.coherence[:, band]) > 0.98
    assert frf.n_averages == 2 * (2**17 // 2048) - 1


@pytest.mark.parametrize("estimator", ["H1", "H2", "Hv"])
def test_vehicle_like_close_modes_periodic_random_is_leakage_free(vehicle_like, estimator):
    exc = generate_excitation(
        ["front", "rear"], sample_rate_hz=FS, duration_s=6 * 4 * 32, rms_m=0.004,
        band_hz=(0.5, 20), signal="periodic-random", frame_s=32, periods_per_block=4,
        settle_periods=2, taper_s=1.0, seed=3,
    )  # fmt: skip
    x = exc.drive.samples
    y = vehicle_like.simulate(x)
    frf = estimate_frf(x, y, FS, **exc.frf_settings(), estimator=estimator)
    band = (frf.freq_hz >= 0.5) & (frf.freq_hz <= 20)
    exact = vehicle_like.frf(frf.freq_hz)
    # Steady periods and a rectangular window: exact up to the decay of the
    # transient over the settling time (48 s: e^-27 at the 1.5 Hz mode),
    # even at the close modes.
    assert np.max(_rel_err(frf.H[:, :, band], exact[:, :, band])) < 1e-4
    assert np.min(frf.coherence[:, band]) > 0.9999
    # The same drive cut into Hann segments is not leakage-free at the modes.
    hann = estimate_frf(x, y, FS, segment_length=exc.frame_length, overlap=0.5)
    assert np.max(_rel_err(hann.H[:, :, band], exact[:, :, band])) > 1e-3


def _siso_noisy(system, n, sigma_in, sigma_out, seed):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, 1))
    y = system.simulate(x)
    return x + sigma_in * rng.standard_normal(x.shape), y + sigma_out * rng.standard_normal(y.shape)


@pytest.fixture
def siso(modal_system_class):
    return modal_system_class(FS, [(3.0, 0.1)], [[1.0]], [[1.0]])


def test_input_noise_biases_h1_low_and_not_h2(siso):
    # White input of unit variance, input noise 0.5: H1 = H Sxx / (Sxx + Nxx) = 0.8 H.
    x, y = _siso_noisy(siso, 2**17, 0.5, 0.0, 5)
    h1 = estimate_frf(x, y, FS, segment_length=512, estimator="H1")
    h2 = estimate_frf(x, y, FS, segment_length=512, estimator="H2")
    exact = siso.frf(h1.freq_hz)[0, 0]
    band = (h1.freq_hz > 1) & (h1.freq_hz < 8)
    ratio1 = np.abs(h1.H[0, 0, band] / exact[band])
    ratio2 = np.abs(h2.H[0, 0, band] / exact[band])
    assert np.median(ratio1) == pytest.approx(0.8, abs=0.02)
    assert np.median(ratio2) == pytest.approx(1.0, abs=0.02)


def test_output_noise_biases_h2_high_as_predicted_and_coherence_matches(siso):
    sigma = 0.3
    x, y = _siso_noisy(siso, 2**17, 0.0, sigma, 6)
    h1 = estimate_frf(x, y, FS, segment_length=512, estimator="H1")
    h2 = estimate_frf(x, y, FS, segment_length=512, estimator="H2")
    f = h1.freq_hz
    exact = siso.frf(f)[0, 0]
    # One-sided PSDs of white noise: S_x = 2 / fs, N_y = 2 sigma^2 / fs.
    noise_to_signal = sigma**2 / np.abs(exact) ** 2
    band = (f > 1) & (f < 12)
    assert np.median(np.abs(h1.H[0, 0, band] / exact[band])) == pytest.approx(1.0, abs=0.02)
    predicted_h2 = 1 + noise_to_signal[band]
    measured_h2 = np.abs(h2.H[0, 0, band] / exact[band])
    assert np.median(measured_h2 / predicted_h2) == pytest.approx(1.0, abs=0.03)
    assert np.median(measured_h2) > 1.05  # the bias is real and upward
    gamma2 = 1 / (1 + noise_to_signal)
    assert np.mean(np.abs(h1.coherence[0, band] - gamma2[band])) < 0.02
    assert np.allclose(h1.ordinary_coherence[0, 0], h1.coherence[0], atol=1e-12)


def test_hv_lies_between_h1_and_h2_with_noise_on_both(siso):
    x, y = _siso_noisy(siso, 2**17, 0.4, 0.4, 7)
    est = {e: estimate_frf(x, y, FS, segment_length=512, estimator=e) for e in ("H1", "H2", "Hv")}
    f = est["H1"].freq_hz
    exact = siso.frf(f)[0, 0]
    band = (f > 1) & (f < 8)
    mag = {e: np.median(np.abs(r.H[0, 0, band] / exact[band])) for e, r in est.items()}
    assert mag["H1"] < mag["Hv"] < mag["H2"]
    assert abs(mag["Hv"] - 1) < min(abs(mag["H1"] - 1), abs(mag["H2"] - 1))


def test_coherence_without_noise_is_one_and_falls_with_noise(two_by_two):
    x = _white(2**16, 2, 8)
    y = two_by_two.simulate(x)
    clean = estimate_frf(x, y, FS, segment_length=2048)
    noisy = estimate_frf(x, y + 0.05 * _white(2**16, 2, 9), FS, segment_length=2048)
    band = (clean.freq_hz > 0.5) & (clean.freq_hz < 20)
    assert np.min(clean.coherence[:, band]) > 0.98
    assert np.mean(noisy.coherence[:, band]) < np.mean(clean.coherence[:, band]) - 0.01


def test_partial_coherence_separates_correlated_inputs():
    rng = np.random.default_rng(10)
    n = 2**15
    x0 = rng.standard_normal(n)
    x1 = x0 + 0.3 * rng.standard_normal(n)  # strongly correlated with x0
    y = 2.0 * x0 + 0.2 * rng.standard_normal(n)  # depends on x0 only
    frf = estimate_frf(np.column_stack([x0, x1]), y, FS, segment_length=256)
    band = slice(2, -2)
    # Ordinary coherence of y with x1: cov^2 / (var_y var_x1) = 4 / (4.04 * 1.09).
    assert np.mean(frf.ordinary_coherence[0, 1, band]) == pytest.approx(0.908, abs=0.02)
    assert np.mean(frf.partial_coherence[0, 1, band]) < 0.02  # x1 adds nothing
    # Given x1, x0 keeps a variance 0.09 / 1.09: gamma^2 = 4 * 0.0826 / (4 * 0.0826 + 0.04).
    assert np.mean(frf.partial_coherence[0, 0, band]) == pytest.approx(0.892, abs=0.02)
    assert np.mean(frf.H[0, 0, band]) == pytest.approx(2.0, abs=0.01)
    assert abs(np.mean(frf.H[0, 1, band])) < 0.01


def test_time_histories_give_names_and_rate(two_by_two):
    x = _white(8192, 2, 11)
    y = two_by_two.simulate(x)
    drive = TimeHistory(FS, ["middle_drive", "rear_drive"], x)
    resp = TimeHistory(FS, ["middle_lvdt", "rear_lvdt"], y)
    frf = estimate_frf(drive, resp, segment_length=256)
    assert frf.input_names == ("middle_drive", "rear_drive")
    assert frf.output_names == ("middle_lvdt", "rear_lvdt")
    assert frf.settings["resolution_hz"] == pytest.approx(FS / 256)
    assert np.array_equal(frf.response("rear_lvdt", "middle_drive"), frf.H[1, 0])
    with pytest.raises(InputError, match="no channel 'x'"):
        frf.response("x", "middle_drive")


def test_dict_round_trip_through_json(two_by_two):
    x = _white(4096, 2, 12)
    frf = estimate_frf(x, two_by_two.simulate(x), FS, segment_length=256, estimator="Hv")
    data = json.loads(json.dumps(frf.to_dict()))  # must be valid JSON: no NaN, no complex
    back = FrequencyResponse.from_dict(data)
    assert np.array_equal(back.H, frf.H)
    assert np.array_equal(back.coherence, frf.coherence)
    assert np.array_equal(back.partial_coherence, frf.partial_coherence)
    assert (back.estimator, back.n_averages, back.input_names) == (
        "Hv",
        frf.n_averages,
        ("x0", "x1"),
    )
    assert np.asarray(data["H"]).shape == (2, 2, 129, 2)  # [re, im] pairs
    with pytest.raises(InputError, match="missing"):
        FrequencyResponse.from_dict({k: v for k, v in data.items() if k != "H"})
    with pytest.raises(InputError, match="unknown keys"):
        FrequencyResponse.from_dict({**data, "colour": 1})
    with pytest.raises(InputError, match=r"\[re, im\]"):
        FrequencyResponse.from_dict({**data, "H": [[[1.0, 2.0, 3.0]]]})


def test_interpolate_reproduces_lines_and_refuses_outside(two_by_two):
    x = _white(8192, 2, 13)
    frf = estimate_frf(x, two_by_two.simulate(x), FS, segment_length=256)
    same = frf.interpolate(frf.freq_hz[5:50])
    assert np.allclose(same.H, frf.H[:, :, 5:50])
    mid = 0.5 * (frf.freq_hz[10] + frf.freq_hz[11])
    half = frf.interpolate([mid])
    assert np.allclose(half.H[:, :, 0], 0.5 * (frf.H[:, :, 10] + frf.H[:, :, 11]))
    polar = frf.interpolate([mid], method="polar")
    assert np.allclose(np.abs(polar.H[:, :, 0]),
                       0.5 * (np.abs(frf.H[:, :, 10]) + np.abs(frf.H[:, :, 11])))  # fmt: skip
    with pytest.raises(InputError, match="covers"):
        frf.interpolate([40.0])
    zero = frf.interpolate([10.0, 40.0], outside="zero")
    assert np.all(zero.H[:, :, 1] == 0) and np.all(zero.coherence[:, 1] == 0)


def test_select_keeps_named_channels(two_by_two):
    x = _white(4096, 2, 14)
    frf = estimate_frf(x, two_by_two.simulate(x), FS, segment_length=256)
    sub = frf.select(outputs=["y1"], inputs=["x0"])
    assert sub.H.shape == (1, 1, frf.n_frequencies)
    assert np.array_equal(sub.H[0, 0], frf.H[1, 0])


def test_bad_inputs_are_refused_with_clear_messages():
    x = _white(1000, 2, 15)
    with pytest.raises(SignalError, match="1000 samples but y has 999"):
        estimate_frf(x, x[:999], FS, segment_length=100)
    with pytest.raises(SignalError, match="segment_length"):
        estimate_frf(x, x, FS, segment_length=2000)
    with pytest.raises(InputError, match="estimator must be one of"):
        estimate_frf(x, x, FS, segment_length=100, estimator="H3")
    with pytest.raises(InputError, match="H2 needs at least as many outputs"):
        estimate_frf(x, x[:, :1], FS, segment_length=100, estimator="H2")
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(SignalError, match="finite"):
        estimate_frf(bad, x, FS, segment_length=100)
    with pytest.raises(InputError, match="unknown window"):
        estimate_frf(x, x, FS, segment_length=100, window="no-such-window")
    with pytest.raises(InputError, match="overlap"):
        estimate_frf(x, x, FS, segment_length=100, overlap=1.0)
    with pytest.raises(SignalError, match="segment_starts"):
        estimate_frf(x, x, FS, segment_length=100, segment_starts=[950])
    with pytest.raises(SignalError, match="fs_hz"):
        estimate_frf(x, x, None, segment_length=100)
    th = TimeHistory(100.0, ["a", "b"], x)
    with pytest.raises(SignalError, match="sampled at 100 Hz"):
        estimate_frf(th, x, FS, segment_length=100)


def test_frequency_response_validates_its_shapes():
    f = np.array([0.0, 1.0, 2.0])
    with pytest.raises(InputError, match="H must have shape"):
        FrequencyResponse(f, np.zeros((1, 1, 2)), np.zeros((1, 3)), ("x",), ("y",))
    with pytest.raises(InputError, match="coherence must have shape"):
        FrequencyResponse(f, np.zeros((1, 1, 3)), np.zeros((2, 3)), ("x",), ("y",))
    with pytest.raises(InputError, match="names"):
        FrequencyResponse(f, np.zeros((1, 1, 3)), np.zeros((1, 3)), ("x", "z"), ("y",))
    with pytest.raises(InputError, match="increasing"):
        FrequencyResponse(f[::-1], np.zeros((1, 1, 3)), np.zeros((1, 3)), ("x",), ("y",))


def test_lines_without_excitation_are_zero_not_rounding_noise(two_by_two):
    exc = generate_excitation(
        ["a", "b"], sample_rate_hz=FS, duration_s=4 * 3 * 8, rms_m=0.004, band_hz=(1.0, 10.0),
        signal="periodic-random", frame_s=8, taper_s=0.5, seed=4,
    )  # fmt: skip
    x = exc.drive.samples
    frf = estimate_frf(x, two_by_two.simulate(x) + 1e-6 * _white(len(x), 2, 16), FS,
                       **exc.frf_settings())  # fmt: skip
    outside = (frf.freq_hz == 0) | (frf.freq_hz > 10 * 2**0.25)
    assert np.all(frf.H[:, :, outside] == 0)
    assert np.all(frf.coherence[:, outside] == 0)
    inside = (frf.freq_hz >= 1) & (frf.freq_hz <= 10)
    assert np.all(np.abs(frf.H[:, :, inside]) > 0)


def test_responses_compose_line_by_line_with_matmul():
    from rigctl.dsp.frf import FrequencyResponse, apply_lines, compose

    rng = np.random.default_rng(7)
    f = np.linspace(0.5, 40.0, 9)
    a = rng.normal(size=(3, 2, f.size)) + 1j * rng.normal(size=(3, 2, f.size))
    b = rng.normal(size=(2, 4, f.size)) + 1j * rng.normal(size=(2, 4, f.size))
    want = np.stack([a[:, :, k] @ b[:, :, k] for k in range(f.size)], axis=2)
    np.testing.assert_allclose(compose(a, b), want, rtol=1e-13)
    x = rng.normal(size=(f.size, 4)) + 0j
    np.testing.assert_allclose(
        apply_lines(want, x), np.stack([want[:, :, k] @ x[k] for k in range(f.size)]), rtol=1e-13
    )
    first = FrequencyResponse(
        f, b, np.full((2, f.size), 0.9), ["d1", "d2", "d3", "d4"], ["m1", "m2"]
    )
    second = FrequencyResponse(f, a, np.full((3, f.size), 0.5), ["m1", "m2"], ["y1", "y2", "y3"])
    chain = second @ first
    assert chain.input_names == ("d1", "d2", "d3", "d4")
    assert chain.output_names == ("y1", "y2", "y3")
    np.testing.assert_allclose(chain.H, want, rtol=1e-13)
    np.testing.assert_allclose(chain.coherence, 0.45)
    with pytest.raises(InputError, match="are not the outputs"):
        first @ second
    shifted = FrequencyResponse(
        f + 0.1, b, np.full((2, f.size), 0.9), first.input_names, first.output_names
    )
    with pytest.raises(InputError, match="different frequency lines"):
        second @ shifted
