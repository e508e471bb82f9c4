"""Tests of rigctl.dsp.filtering against scipy.signal.lfilter of known IIR filters.

The reference filter is a lightly damped 2 Hz resonance (damping ratio 0.05,
like the vehicle's body modes) in series with a 4th-order 20 Hz Butterworth
low-pass, at 100 Hz: its impulse response needs ~2300 samples to decay below
the default tolerance, so wrap-around is easy to provoke. ``lfilter`` starts
from rest, so it is the exact linear convolution of the record alone: the
truth for causal filters. Running it on the reversed record gives the truth
for the anti-causal filter with response ``conj(H)``.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy import signal

from rigctl.dsp.filtering import (
    apply_frequency_response,
    apply_frequency_response_circular,
    impulse_span,
)
from rigctl.errors import InputError, ModelError, SignalError

FS = 100.0


def _iir(f0_hz: float = 2.0, zeta: float = 0.05, cutoff_hz: float = 20.0, fs: float = FS):
    w0 = 2 * np.pi * f0_hz
    b1, a1 = signal.bilinear([w0**2], [1.0, 2 * zeta * w0, w0**2], fs)
    b2, a2 = signal.butter(4, cutoff_hz, fs=fs)
    return np.convolve(b1, b2), np.convolve(a1, a2)


B, A = _iir()


def _h(f):
    """Exact frequency response of (B, A) at f (Hz): what lfilter implements."""
    return signal.freqz(B, A, worN=np.asarray(f, dtype=float), fs=FS)[1]


@pytest.fixture(scope="module")
def record():
    """200 s that starts near -1 and ends near +1 (a ramp plus band-limited noise)."""
    rng = np.random.default_rng(7)
    n = 20_000
    noise = signal.lfilter(*signal.butter(2, 5.0, fs=FS), rng.standard_normal(n))
    return np.linspace(-1.0, 1.0, n) + 0.2 * noise


@pytest.fixture(scope="module")
def span():
    return impulse_span(_h, FS)


def test_impulse_span_matches_the_decay_of_the_resonance(span):
    # envelope exp(-zeta w0 t); the energy tail beyond t is ~exp(-2 zeta w0 t),
    # so 1e-12 of the energy is reached near t = ln(1e12) / (2 zeta w0) = 22 s
    expected = np.log(1e12) / (2 * 0.05 * 2 * np.pi * 2.0) * FS
    assert span.converged
    assert span.anticausal == 0
    assert 0.8 * expected < span.causal < 1.2 * expected


@pytest.mark.parametrize("method", ["padded", "overlap-add"])
def test_matches_lfilter_after_the_impulse_length(record, span, method):
    ref = signal.lfilter(B, A, record)
    y = apply_frequency_response(record, FS, _h, method=method, block_samples=3000)
    assert y.shape == (record.size, 1)
    # energy tolerance 1e-12 -> amplitude error ~1e-6 of the signal's RMS
    assert_allclose(y[span.causal :, 0], ref[span.causal :], rtol=0, atol=1e-5 * ref.std())


@pytest.mark.parametrize("method", ["padded", "overlap-add"])
def test_zero_extension_is_the_linear_convolution_everywhere(record, method):
    ref = signal.lfilter(B, A, record)
    y = apply_frequency_response(
        record, FS, _h, method=method, extension="zero", tol=1e-16, block_samples=4096
    )
    assert_allclose(y[:, 0], ref, rtol=0, atol=1e-6 * ref.std())


def test_sampled_response_on_a_grid_is_interpolated(record, span):
    freq = np.linspace(0.0, FS / 2, 20_001)  # 0.0025 Hz lines, 200 per resonance width
    h = _h(freq)[None, None, :]
    ref = signal.lfilter(B, A, record)
    y = apply_frequency_response(record, FS, h, freq_hz=freq)
    # linear interpolation error ~ (df/bandwidth)^2 / 8 of the peak gain
    assert_allclose(y[span.causal :, 0], ref[span.causal :], rtol=0, atol=1e-3 * ref.std())


def test_circular_method_has_the_paper_end_error(record, span):
    """Figures 12-13: a record whose start and end differ wraps round. For the
    anti-causal filter the error sits at the end of the trace, for the causal
    one at the start; ours stays at the tolerance level on both."""
    cases = [  # (response, truth, the edge it wraps into, the value wrapped in)
        (_h, signal.lfilter(B, A, record), slice(0, span.causal), record[-1]),
        (
            lambda f: np.conj(_h(f)),
            signal.lfilter(B, A, record[::-1])[::-1],
            slice(record.size - span.causal, None),
            record[0],
        ),
    ]
    for response, ref, edge, wrapped in cases:
        circular = apply_frequency_response_circular(record, FS, response)[:, 0]
        ours = apply_frequency_response(record, FS, response, extension="zero")[:, 0]
        circ_err = np.abs(circular - ref)[edge].max()
        our_err = np.abs(ours - ref)[edge].max()
        # the far end of the record leaks in: unit DC gain, so ~|wrapped value|
        assert circ_err > 0.5 * abs(wrapped)
        assert our_err < 1e-5 * ref.std()
        # away from that edge the circular method is right too: the error is the wrap
        away = np.ones(record.size, bool)
        away[edge] = False
        assert np.abs(circular - ref)[away].max() < 1e-5 * ref.std()


def test_anticausal_filter_with_tapered_extension(record, span):
    ref = signal.lfilter(B, A, record[::-1])[::-1]
    for method in ("padded", "overlap-add"):
        y = apply_frequency_response(record, FS, lambda f: np.conj(_h(f)), method=method)
        assert_allclose(y[: -span.causal, 0], ref[: -span.causal], atol=1e-5 * ref.std())


def test_tapered_extension_beats_zeros_on_a_piece_of_a_longer_signal():
    # truth: the filter run over a long smooth signal; we only see a middle piece
    rng = np.random.default_rng(3)
    long = signal.lfilter(*signal.butter(2, 0.5, fs=FS), np.cumsum(rng.standard_normal(60_000)))
    truth = signal.lfilter(B, A, long)[30_000:40_000]
    piece = long[30_000:40_000]
    head = slice(0, 500)
    err = {
        ext: np.abs(apply_frequency_response(piece, FS, _h, extension=ext)[:, 0] - truth)[head]
        for ext in ("taper", "zero")
    }
    assert err["taper"].max() < 0.5 * err["zero"].max()


def test_mimo_shapes_and_superposition(record):
    rng = np.random.default_rng(11)
    x = np.column_stack([record, rng.standard_normal(record.size)])
    b2, a2 = signal.butter(2, 5.0, fs=FS)
    gains = np.array([[1.0, 0.5], [0.0, 2.0], [-1.0, 1.0]])

    def response(f):
        h = np.stack([_h(f), signal.freqz(b2, a2, worN=f, fs=FS)[1]])  # per input
        return gains[:, :, None] * h[None, :, :]

    y = apply_frequency_response(x, FS, response, extension="zero", tol=1e-16)
    assert y.shape == (record.size, 3)
    ref0 = signal.lfilter(B, A, x[:, 0])
    ref1 = signal.lfilter(b2, a2, x[:, 1])
    for o in range(3):
        assert_allclose(y[:, o], gains[o, 0] * ref0 + gains[o, 1] * ref1, atol=1e-6)
    ola = apply_frequency_response(x, FS, response, method="overlap-add", block_samples=5000)
    pad = apply_frequency_response(x, FS, response, method="padded")
    assert_allclose(ola, pad, atol=1e-5)


@settings(max_examples=25, deadline=None)
@given(
    taps=st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=40),
    delay=st.integers(0, 30),
    n=st.integers(1, 400),
    seed=st.integers(0, 2**16),
)
def test_fir_filters_are_exact_linear_convolutions(taps, delay, n, seed):
    """Any FIR (with an anti-causal shift of ``delay`` samples) through both
    methods equals the direct convolution, for any record length."""
    h = np.array(taps)
    x = np.random.default_rng(seed).standard_normal(n)

    def response(f):  # sum_k h_k e^{-j w (k - delay) / fs}
        k = np.arange(h.size) - delay
        return (h[:, None] * np.exp(-2j * np.pi * np.outer(k, f) / FS)).sum(axis=0)

    full = np.convolve(x, h)  # lag k - delay lands on sample i + k - delay
    ref = full[delay : delay + n] if delay < full.size else np.zeros(n)
    ref = np.pad(ref, (0, n - ref.size))
    for method in ("padded", "overlap-add"):
        # tol 1e-24: only taps below ~1e-12 of the largest may fall outside the span
        y = apply_frequency_response(
            x, FS, response, method=method, extension="zero", block_samples=37, tol=1e-24
        )
        assert_allclose(y[:, 0], ref, atol=1e-9 * (1 + np.abs(h).sum()))


def test_one_dimensional_response_and_input():
    x = np.sin(2 * np.pi * 5.0 * np.arange(1000) / FS)
    y = apply_frequency_response(x, FS, lambda f: 2.0 * np.ones(f.size))
    assert y.shape == (1000, 1)
    assert_allclose(y[:, 0], 2 * x, atol=1e-12)


def test_pure_delay_shifts_the_record():
    t = np.arange(4000) / FS
    x = np.exp(-(((t - 20.0) / 1.0) ** 2))  # smooth pulse, at rest at both ends
    y = apply_frequency_response(x, FS, lambda f: np.exp(-2j * np.pi * f * 0.37))[:, 0]
    assert_allclose(y, np.exp(-(((t - 20.37) / 1.0) ** 2)), atol=1e-6)


def test_overlap_add_memory_is_bounded_by_the_block():
    n = 1_000_000
    x = np.random.default_rng(0).standard_normal(n)
    tracemalloc.start()
    try:
        y = apply_frequency_response(x, FS, _h, method="overlap-add", block_samples=1 << 15)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # output (8 MB) plus blocks; a single padded FFT would need ~4x the record
    assert peak < y.nbytes + 6e6


def test_auto_method_matches_padded(record):
    a = apply_frequency_response(record, FS, _h, method="auto")
    b = apply_frequency_response(record, FS, _h, method="padded")
    assert_allclose(a, b)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("fs", [0.0, -100.0, float("nan"), float("inf"), "fast"])
def test_bad_sample_rate(fs):
    with pytest.raises(SignalError, match="fs_hz must be"):
        apply_frequency_response(np.zeros(10), fs, _h)


def test_input_with_wrong_number_of_channels():
    with pytest.raises(SignalError, match=r"x has 3 input channel\(s\) but the response has 1"):
        apply_frequency_response(np.zeros((10, 3)), FS, _h)


def test_non_finite_input_names_the_sample():
    x = np.zeros(100)
    x[42] = np.nan
    with pytest.raises(SignalError, match=r"non-finite sample .* at sample 42"):
        apply_frequency_response(x, FS, _h)


@pytest.mark.parametrize("x", [np.zeros(0), np.zeros((0, 2)), np.zeros((2, 2, 2))])
def test_empty_or_badly_shaped_input(x):
    with pytest.raises(SignalError, match=r"x is empty|x must have shape"):
        apply_frequency_response(x, FS, np.ones((1, 2, 3)), freq_hz=[0, 1, 2])


def test_sampled_response_errors():
    x = np.zeros(100)
    with pytest.raises(ModelError, match="needs freq_hz"):
        apply_frequency_response(x, FS, np.ones((1, 1, 5)))
    with pytest.raises(ModelError, match="5 frequency lines"):
        apply_frequency_response(x, FS, np.ones((1, 1, 5)), freq_hz=np.arange(4.0))
    with pytest.raises(ModelError, match="increasing"):
        apply_frequency_response(x, FS, np.ones((1, 1, 3)), freq_hz=[0.0, 2.0, 1.0])
    with pytest.raises(ModelError, match="non-finite"):
        apply_frequency_response(x, FS, np.full((1, 1, 3), np.nan), freq_hz=[0.0, 1.0, 2.0])
    with pytest.raises(ModelError, match=r"shape \(n_outputs, n_inputs, n_frequencies\)"):
        apply_frequency_response(x, FS, np.ones((3, 3)), freq_hz=[0.0, 1.0, 2.0])


def test_callable_response_errors():
    x = np.zeros(100)
    with pytest.raises(ModelError, match="must return shape"):
        apply_frequency_response(x, FS, lambda f: np.ones((1, 1, 3)))
    with np.errstate(divide="ignore"), pytest.raises(ModelError, match="non-finite value at 0 Hz"):
        apply_frequency_response(x, FS, lambda f: 1.0 / f)
    with pytest.raises(ModelError, match="only for a sampled response"):
        apply_frequency_response(x, FS, _h, freq_hz=[0.0, 1.0])


def test_bad_options():
    x = np.zeros(100)
    with pytest.raises(InputError, match="method must be"):
        apply_frequency_response(x, FS, _h, method="fast")
    with pytest.raises(InputError, match="extension must be"):
        apply_frequency_response(x, FS, _h, extension="mirror")
    with pytest.raises(InputError, match="outside must be"):
        apply_frequency_response(x, FS, _h, outside="wrap")
    with pytest.raises(InputError, match="tol must be"):
        apply_frequency_response(x, FS, _h, tol=0.0)
