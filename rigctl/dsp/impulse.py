"""The effective impulse span of a frequency response: the causal and
anti-causal lags that hold all but a fraction ``tol`` of the impulse
response's energy, found by probing the response on doubling frequency
grids; and the response itself, sampled (interpolated linearly in its real
and imaginary parts) or a callable, evaluated on any grid with its shape
checked. :mod:`rigctl.dsp.filtering` filters long records with both."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy import fft as sp_fft

from rigctl.errors import InputError, ModelError, SignalError

__all__ = [
    "FIRST_PROBE",
    "ImpulseSpan",
    "Response",
    "ResponseLike",
    "check_fs",
    "impulse_span",
    "probe_span",
]

ResponseLike = np.ndarray | Callable[[np.ndarray], Any]


#: First probe length (samples) of the impulse-span search.
FIRST_PROBE = 1 << 12


@dataclass(frozen=True)
class ImpulseSpan:
    """Where the impulse response of a frequency response lives.

    Attributes
    ----------
    causal : int
        Causal lags used, ``0..causal`` (samples).
    anticausal : int
        Anti-causal lags used, ``-anticausal..-1`` (samples).
    converged : bool
        False when the impulse response had not decayed below ``tol`` within
        the longest probe (a pure fractional-sample delay never does): the
        span is then the probe's half length.
    probe_samples : int
        Length of the probe grid that settled the span.
    impulse : numpy.ndarray
        The probe's impulse response, shape ``(n_outputs, n_inputs,
        probe_samples)``, lag ``k`` at index ``k mod probe_samples``.
    """

    causal: int
    anticausal: int
    converged: bool
    probe_samples: int
    impulse: np.ndarray

    @property
    def length(self) -> int:
        """Number of lags in the span, ``anticausal + causal + 1``."""
        return self.anticausal + self.causal + 1


def check_fs(fs_hz: float) -> float:
    """``fs_hz`` as a float, refused unless finite and > 0 (Hz)."""
    try:
        fs = float(fs_hz)
    except (TypeError, ValueError):
        raise SignalError(f"fs_hz must be a number (Hz), got {fs_hz!r}") from None
    if not np.isfinite(fs) or fs <= 0:
        raise SignalError(f"fs_hz must be finite and > 0 Hz, got {fs_hz!r}")
    return fs


class Response:
    """A response evaluated on any frequency grid, with its shape checked."""

    def __init__(self, response: ResponseLike, freq_hz: Any, outside: str) -> None:
        if outside not in ("zero", "hold"):
            raise InputError(f"outside must be 'zero' or 'hold', got {outside!r}")
        self._outside = outside
        if callable(response):
            if freq_hz is not None:
                raise ModelError("freq_hz is only for a sampled response, not for a callable")
            self._func: Callable[[np.ndarray], Any] | None = response
            probe = self._call(np.array([0.0, 1.0]))
            self.n_out, self.n_in = probe.shape[:2]
            return
        self._func = None
        h = np.asarray(response)
        if h.ndim == 1:
            h = h[None, None, :]
        if h.ndim != 3:
            raise ModelError(
                f"response must have shape (n_outputs, n_inputs, n_frequencies), got {h.shape}"
            )
        if not np.isfinite(h).all():
            raise ModelError("response has non-finite values")
        if freq_hz is None:
            raise ModelError("a sampled response needs freq_hz (Hz), one per frequency line")
        f = np.asarray(freq_hz, dtype=np.float64)
        if f.ndim != 1 or f.size != h.shape[2]:
            raise ModelError(
                f"freq_hz has shape {f.shape} but the response has {h.shape[2]} frequency lines"
            )
        if f.size < 2 or not np.isfinite(f).all() or f[0] < 0 or (np.diff(f) <= 0).any():
            raise ModelError("freq_hz must hold >= 2 finite, non-negative, increasing values (Hz)")
        self._freq = f
        self._h = h.astype(np.complex128, copy=False)
        self.n_out, self.n_in = h.shape[:2]

    def _call(self, f: np.ndarray) -> np.ndarray:
        if self._func is None:
            raise ModelError("this response is sampled, not a callable")
        h = np.asarray(self._func(f))
        if h.ndim == 1 and h.shape[0] == f.size:
            h = h[None, None, :]
        if h.ndim != 3 or h.shape[2] != f.size:
            raise ModelError(
                f"the response callable must return shape (n_outputs, n_inputs, {f.size}) "
                f"for {f.size} frequencies, got {h.shape}"
            )
        if not np.isfinite(h).all():
            bad = f[np.argwhere(~np.isfinite(h))[0][2]]
            raise ModelError(f"the response callable returned a non-finite value at {bad:g} Hz")
        return h.astype(np.complex128, copy=False)

    def at(self, f: np.ndarray) -> np.ndarray:
        """The response at frequencies ``f`` (Hz), shape (n_out, n_in, len(f))."""
        if self._func is not None:
            return self._call(f)
        out = np.empty((self.n_out, self.n_in, f.size), dtype=np.complex128)
        fill = None if self._outside == "hold" else 0.0
        for o in range(self.n_out):
            for i in range(self.n_in):
                h = self._h[o, i]
                out[o, i].real = np.interp(f, self._freq, h.real, left=fill, right=fill)
                out[o, i].imag = np.interp(f, self._freq, h.imag, left=fill, right=fill)
        return out


def _span_of(h: np.ndarray, tol: float) -> tuple[int, int, bool]:
    """Causal and anti-causal lags holding all but ``tol`` of each pair's energy."""
    m = h.shape[-1]
    half = m // 2
    e = h.reshape(-1, m) ** 2
    total = e.sum(axis=1)
    e = e[total > 0] / total[total > 0, None]
    if e.size == 0:  # an all-zero response: a single tap is enough
        return 0, 0, True
    far = e[:, m // 4 : 3 * m // 4].sum(axis=1).max()
    # energy beyond causal lag k: reverse cumulative sum over lags k+1..half-1
    causal_tail = np.cumsum(e[:, half - 1 :: -1], axis=1)[:, ::-1].max(axis=0)
    anti_tail = np.cumsum(e[:, half:], axis=1).max(axis=0)  # lags -half..-1, from the far end
    causal = int(np.argmax(np.append(causal_tail, 0.0) <= tol / 2))
    causal = max(causal - 1, 0)
    # anti_tail[j] = energy of lags -half..(-half+j); keep lags beyond the last small one
    small = np.nonzero(anti_tail <= tol / 2)[0]
    anticausal = half - (int(small[-1]) + 1) if small.size else half
    return min(causal, half - 1), anticausal, bool(far <= tol)


def impulse_span(
    response: ResponseLike,
    fs_hz: float,
    *,
    freq_hz: Any = None,
    tol: float = 1e-12,
    max_samples: int = 1 << 16,
    outside: Literal["zero", "hold"] = "zero",
) -> ImpulseSpan:
    """Find the effective impulse span of a frequency response.

    The response is sampled on ``rfft`` grids of ``4096, 8192, ...`` samples
    at ``fs_hz`` until the impulse response (its inverse FFT) holds less than
    ``tol`` of its energy in the middle half of the probe, i.e. it has
    decayed well inside the probe, or ``max_samples`` is reached.

    Parameters
    ----------
    response : array or callable
        See :func:`apply_frequency_response`.
    fs_hz : float
        Sample rate (Hz).
    freq_hz : array_like, optional
        Frequencies (Hz) of a sampled ``response``.
    tol : float
        Fraction of each input-output pair's impulse energy allowed outside
        the span.
    max_samples : int
        Longest probe (samples); bounds the work for responses that never
        decay.
    outside : {"zero", "hold"}
        A sampled response beyond its frequency range: zero, or its end values.

    Returns
    -------
    ImpulseSpan
    """
    fs = check_fs(fs_hz)
    return probe_span(Response(response, freq_hz, outside), fs, tol, max_samples)


def probe_span(resp: Response, fs: float, tol: float, max_samples: int) -> ImpulseSpan:
    """:func:`impulse_span` of an already checked response at ``fs`` (Hz)."""
    if not 0 < tol < 1:
        raise InputError(f"tol must be between 0 and 1, got {tol!r}")
    if max_samples < 16:
        raise InputError(f"max_samples must be >= 16, got {max_samples!r}")
    m = min(FIRST_PROBE, int(max_samples))
    while True:
        h = sp_fft.irfft(resp.at(np.fft.rfftfreq(m, 1.0 / fs)), n=m, axis=-1)
        causal, anticausal, converged = _span_of(h, tol)
        if converged or 2 * m > max_samples:
            return ImpulseSpan(causal, anticausal, converged, m, h)
        m *= 2
