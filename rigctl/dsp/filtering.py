"""Apply a MIMO frequency response to long records without wrap-around.

A frequency response ``H(f)`` of shape ``(n_outputs, n_inputs,
n_frequencies)`` turns input records ``x`` (``n_samples`` x ``n_inputs``) into
output records ``y`` (``n_samples`` x ``n_outputs``). Multiplying the FFT of
the record by ``H`` on the record's own frequency grid (what the paper did)
is a *circular* convolution: the tail of the impulse response wraps around
and the end of the record leaks into its start, or the start into its end
for the non-causal part. When the record's start and end differ, as for any
piece of road, this is the error at the end of the traces in the paper's
figures 12 and 13.

Two methods here avoid it, both built on the response's *effective impulse
span* (the causal and anti-causal lags that hold all but a fraction ``tol``
of the impulse response's energy, found by probing the response on doubling
frequency grids, :mod:`rigctl.dsp.impulse`):

``"padded"``
    One FFT of the record, extended at both ends by a tapered continuation
    (the end value held and faded out with a raised cosine, so the filter
    sees no step) and zero-padded to at least the extended length
    plus the impulse span; the response is evaluated on that grid in chunks.
    Memory: a few arrays of the padded length.
``"overlap-add"``
    The impulse response is cut to its span (faded at its ends when it never
    decayed below ``tol``, a windowed-sinc cut) and convolved block by block
    (FFT overlap-add); memory is bounded by the block length, for hour-long
    multichannel records.

Responses of continuous-time models rarely decay below ``tol``: a
fractional-sample delay (the wheelbase delay) or a phase other than 0 or pi at
the Nyquist frequency leaves tails falling like 1/lag. The probe then stops
at ``max_impulse_samples`` and both methods stay accurate because the tail is
small and smooth (the padded method evaluates the response exactly on its
grid; the overlap-add FIR is faded).

:func:`apply_frequency_response_circular` is the naive circular method, kept
for comparison and tests only.

A response is either an array sampled at ``freq_hz`` (interpolated linearly
in its real and imaginary parts onto the FFT grid) or a callable
``f_hz -> (n_outputs, n_inputs, len(f_hz))`` evaluated exactly on it.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from scipy import fft as sp_fft

from rigctl.dsp.impulse import (
    ImpulseSpan,
    Response,
    ResponseLike,
    check_fs,
    impulse_span,
    probe_span,
)
from rigctl.dsp.lines import apply_lines
from rigctl.errors import InputError, SignalError

__all__ = [
    "ImpulseSpan",
    "ResponseLike",
    "apply_frequency_response",
    "apply_frequency_response_circular",
    "fade_ends",
    "impulse_span",
    "raised_cosine",
]

#: Frequencies evaluated per call of the response (bounds the memory of a
#: callable's temporaries on million-line grids).
_CHUNK_FREQUENCIES = 1 << 16
#: Records above this many values (samples x channels) go through the
#: overlap-add path when ``method="auto"``.
_AUTO_LIMIT = 1 << 24


# --------------------------------------------------------------------------- checks


def _check_input(x: Any) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise SignalError(f"x must be a numeric array: {exc}") from None
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise SignalError(f"x must have shape (n_samples,) or (n_samples, n_inputs), got {a.shape}")
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise SignalError(f"x is empty (shape {a.shape}): nothing to filter")
    if not np.isfinite(a).all():
        row, col = np.argwhere(~np.isfinite(a))[0]
        raise SignalError(f"x has a non-finite sample ({a[row, col]}) at sample {row}, input {col}")
    return a


# --------------------------------------------------------------------------- extension


def _extensions(x: np.ndarray, n_ext: int) -> tuple[np.ndarray, np.ndarray]:
    """Tapered continuations before and after the record, ``n_ext`` samples each.

    The end value is held and faded to zero with a raised cosine (flat at the
    record, zero slope at its far end): the filter sees no step, and no
    invented road either (a reflection would replay the record's content
    outside it, which a long or delaying response then carries into it).
    """
    if n_ext == 0:
        empty = np.zeros((0, x.shape[1]))
        return empty, empty
    k = np.arange(1, n_ext + 1)
    fade = (0.5 * (1.0 + np.cos(np.pi * k / (n_ext + 1))))[:, None]
    return (x[0] * fade)[::-1], x[-1] * fade


def _extended_block(
    pre: np.ndarray, x: np.ndarray, post: np.ndarray, start: int, stop: int
) -> np.ndarray:
    """Samples ``start:stop`` of ``[pre, x, post]`` without building the whole."""
    parts = []
    offset = 0
    for part in (pre, x, post):
        lo, hi = max(start - offset, 0), min(stop - offset, part.shape[0])
        if lo < hi:
            parts.append(part[lo:hi])
        offset += part.shape[0]
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=0)


# --------------------------------------------------------------------------- methods


def _padded(x: np.ndarray, fs: float, resp: Response, span: ImpulseSpan, n_ext: int) -> np.ndarray:
    n = x.shape[0]
    pre, post = _extensions(x, n_ext)
    n_total = n + 2 * n_ext
    # zeros after the extended record must cover the longer side of the span,
    # so neither causal nor anti-causal lags reach across the circular seam
    n_fft = sp_fft.next_fast_len(n_total + max(span.causal, span.anticausal) + 1, real=True)
    u = np.zeros((n_fft, x.shape[1]))
    u[:n_total] = np.concatenate([pre, x, post], axis=0)
    spectrum = sp_fft.rfft(u, axis=0)
    del u
    freq = np.fft.rfftfreq(n_fft, 1.0 / fs)
    out = np.empty((freq.size, resp.n_out), dtype=np.complex128)
    for lo in range(0, freq.size, _CHUNK_FREQUENCIES):
        hi = min(lo + _CHUNK_FREQUENCIES, freq.size)
        out[lo:hi] = apply_lines(resp.at(freq[lo:hi]), spectrum[lo:hi])
    del spectrum
    return sp_fft.irfft(out, n=n_fft, axis=0)[n_ext : n_ext + n]


def _windowed_fir(span: ImpulseSpan) -> np.ndarray:
    """The impulse response cut to its span, lags ``-anticausal..causal`` in
    order.

    A converged span already holds all but ``tol`` of the energy, and its
    outermost taps may be large (a pure delay is one tap): it is cut as it
    is. A span that never converged (fractional delays, a phase jump at the
    Nyquist frequency: tails decaying like 1/lag) is faded over the outer
    tenth of each side, a windowed-sinc truncation rather than a hard cut.
    """
    h = span.impulse
    m = h.shape[-1]
    fir = np.concatenate([h[..., m - span.anticausal :], h[..., : span.causal + 1]], axis=-1)
    if span.converged:
        return fir
    window = np.ones(fir.shape[-1])
    for n_side, sl in ((span.anticausal, slice(None)), (span.causal, slice(None, None, -1))):
        n_fade = n_side // 10
        if n_fade:
            fade = 0.5 * (1.0 - np.cos(np.pi * (np.arange(n_fade) + 1) / (n_fade + 1)))
            window[sl][:n_fade] = fade
    return fir * window


def _overlap_add(
    x: np.ndarray, span: ImpulseSpan, n_ext: int, block_samples: int | None
) -> np.ndarray:
    n = x.shape[0]
    fir = _windowed_fir(span)
    n_out = fir.shape[0]
    n_fir = fir.shape[-1]
    block = int(block_samples) if block_samples else max(1 << 16, 4 * n_fir)
    n_fft = sp_fft.next_fast_len(block + n_fir - 1, real=True)
    fir_spectrum = sp_fft.rfft(fir, n=n_fft, axis=-1)
    pre, post = _extensions(x, n_ext)
    n_total = n + 2 * n_ext
    y = np.zeros((n, n_out))
    # full convolution index j holds output lag j - anticausal of the
    # extended record, i.e. record sample j - anticausal - n_ext
    shift = span.anticausal + n_ext
    for start in range(0, n_total, block):
        stop = min(start + block, n_total)
        spectrum = sp_fft.rfft(_extended_block(pre, x, post, start, stop), n=n_fft, axis=0)
        part = sp_fft.irfft(apply_lines(fir_spectrum, spectrum), n=n_fft, axis=0)
        j0 = start - shift
        lo, hi = max(j0, 0), min(j0 + (stop - start) + n_fir - 1, n)
        if lo < hi:
            y[lo:hi] += part[lo - j0 : hi - j0]
    return y


def apply_frequency_response(
    x: Any,
    fs_hz: float,
    response: ResponseLike,
    *,
    freq_hz: Any = None,
    method: Literal["padded", "overlap-add", "auto"] = "padded",
    extension: Literal["taper", "zero"] = "taper",
    tol: float = 1e-12,
    max_impulse_samples: int = 1 << 16,
    block_samples: int | None = None,
    outside: Literal["zero", "hold"] = "zero",
) -> np.ndarray:
    """Filter records through a MIMO frequency response, without wrap-around.

    Parameters
    ----------
    x : array_like, shape (n_samples,) or (n_samples, n_inputs)
        Input records, finite, one column per response input.
    fs_hz : float
        Sample rate of ``x`` (Hz), > 0.
    response : array or callable
        Complex ``(n_outputs, n_inputs, n_frequencies)`` sampled at
        ``freq_hz`` (a 1-D array is one input and one output), or a callable
        ``f_hz -> (n_outputs, n_inputs, len(f_hz))`` for exact evaluation.
        ``y(f) = H(f) x(f)`` with ``x(t) = Re(X e^{j 2 pi f t})``: a delay of
        ``tau`` seconds is ``exp(-j 2 pi f tau)``.
    freq_hz : array_like, optional
        Frequencies (Hz, increasing, >= 0) of a sampled ``response``.
    method : {"padded", "overlap-add", "auto"}
        One padded FFT, or block overlap-add of the windowed FIR (memory
        bounded by the block). ``"auto"`` picks overlap-add above 2**24 values.
    extension : {"taper", "zero"}
        What the filter sees beyond the record: a tapered continuation (no
        step at the ends, the default) or zeros (exact linear convolution of
        the record alone, as ``scipy.signal.lfilter`` from rest).
    tol : float
        Fraction of the impulse energy that may fall outside the span used.
    max_impulse_samples : int
        Longest impulse response considered (samples).
    block_samples : int, optional
        Input samples per overlap-add block (default ``max(65536, 4 x span)``).
    outside : {"zero", "hold"}
        A sampled response beyond its frequency range: zero (nothing passes,
        the default) or held at its end values.

    Returns
    -------
    numpy.ndarray, shape (n_samples, n_outputs)
        The real output records.

    Raises
    ------
    SignalError
        A bad ``fs_hz``, an empty or non-finite ``x``, or ``x`` with a number
        of columns other than the response's inputs.
    ModelError
        A response of the wrong shape, non-finite, or without ``freq_hz``.
    """
    fs = check_fs(fs_hz)
    a = _check_input(x)
    resp = Response(response, freq_hz, outside)
    if a.shape[1] != resp.n_in:
        raise SignalError(
            f"x has {a.shape[1]} input channel(s) but the response has {resp.n_in} input(s) "
            f"(shape (n_outputs={resp.n_out}, n_inputs={resp.n_in}, n_frequencies))"
        )
    if method not in ("padded", "overlap-add", "auto"):
        raise InputError(f"method must be 'padded', 'overlap-add' or 'auto', got {method!r}")
    if extension not in ("taper", "zero"):
        raise InputError(f"extension must be 'taper' or 'zero', got {extension!r}")
    if block_samples is not None and block_samples < 1:
        raise InputError(f"block_samples must be >= 1, got {block_samples!r}")
    span = probe_span(resp, fs, tol, max_impulse_samples)
    n = a.shape[0]
    n_ext = min(n - 1, max(span.causal, span.anticausal)) if extension == "taper" else 0
    if method == "auto":
        values = (n + 2 * n_ext) * max(resp.n_in, resp.n_out)
        method = "overlap-add" if values > _AUTO_LIMIT else "padded"
    if method == "padded":
        return _padded(a, fs, resp, span, n_ext)
    return _overlap_add(a, span, n_ext, block_samples)


def apply_frequency_response_circular(
    x: Any, fs_hz: float, response: ResponseLike, *, freq_hz: Any = None
) -> np.ndarray:
    """The naive method: multiply the record's own FFT by the response.

    A circular convolution: the impulse response wraps around the record, so
    where the record's start and end differ the output is wrong near the
    ends (the paper's figures 12-13). For comparison and tests only; use
    :func:`apply_frequency_response`. Arguments as there.
    """
    fs = check_fs(fs_hz)
    a = _check_input(x)
    resp = Response(response, freq_hz, "zero")
    if a.shape[1] != resp.n_in:
        raise SignalError(
            f"x has {a.shape[1]} input channel(s) but the response has {resp.n_in} input(s)"
        )
    n = a.shape[0]
    h = resp.at(np.fft.rfftfreq(n, 1.0 / fs))
    return sp_fft.irfft(apply_lines(h, sp_fft.rfft(a, axis=0)), n=n, axis=0)


def raised_cosine(n: int) -> np.ndarray:
    """``n`` samples rising from 0 to 1 with zero slope at both ends."""
    return 0.5 * (1.0 - np.cos(np.pi * np.arange(n) / max(n - 1, 1)))


def fade_ends(x: np.ndarray, n: int) -> np.ndarray:
    """Fade the first and last ``n`` samples of ``x`` (n, n_channels) to zero,
    in place, with :func:`raised_cosine` windows; returns ``x``.

    A record faded so starts and ends at exactly 0 with zero slope: a drive
    made so needs no step (or ramp outside the record) from the rig's rest
    position.
    """
    n = min(int(n), x.shape[0] // 2)
    if n > 0:
        w = raised_cosine(n)
        x[:n] *= w[:, None]
        x[-n:] *= w[::-1, None]
    return x
