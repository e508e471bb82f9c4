"""MIMO frequency-response estimation from drive and response records.

Step 1 of drive-file iteration (``docs/iteration.md``): from drives ``x`` (the
inputs) and responses ``y`` (the outputs) recorded together, estimate
``H(f)`` with ``Y(f) = H(f) X(f)`` by Welch-style cross-spectral averaging
over (overlapping, windowed) segments. Shape convention (as python-control):
``H`` is ``(n_outputs, n_inputs, n_frequencies)``, here responses x drives.

With ``G_xx = E[X X^H]``, ``G_yx = E[Y X^H]``, ``G_xy = G_yx^H`` and
``G_yy = E[Y Y^H]`` per frequency line (one-sided PSD scaling, units^2/Hz):

``"H1"``  ``H = G_yx G_xx^-1``: unbiased by output noise, biased low by input
          noise (the usual choice: drives are commanded, responses are noisy).
``"H2"``  ``H = G_yy G_xy^-1``: unbiased by input noise, biased high by output
          noise. Needs ``n_outputs >= n_inputs``; with more outputs than inputs
          ``H G_xy = G_yy`` is solved in the least-squares sense
          (``H = G_yy G_xy^+``).
``"Hv"``  total least squares per output and line: the eigenvector of the
          smallest eigenvalue of the averaged cross-power matrix of ``[X; y_o]``
          (equivalently the last left singular vector of the stacked segment
          spectra). Lies between H1 and H2 when input and output noise are
          comparable in the units used (it assumes equal noise variances).

Coherence: ordinary ``|G_yx|^2 / (G_xx G_yy)`` per pair, multiple
``(G_yx G_xx^-1 G_xy)_oo / G_yy,oo`` per output (the fraction of the output
power linearly explained by all inputs together) and partial (output with
one input, the other inputs removed), from the inverse of the augmented
cross-power matrix.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.signal import get_window

from rigctl.dsp.lines import apply_lines, compose
from rigctl.dsp.spectra import (
    cross_spectra,
    hv_from_cross_spectra,
    partial_coherence,
    safe_ratio,
)
from rigctl.errors import InputError, SignalError
from rigctl.signals import TimeHistory

__all__ = ["ESTIMATORS", "FrequencyResponse", "apply_lines", "compose", "estimate_frf"]

ESTIMATORS = ("H1", "H2", "Hv")
#: Input power (relative to the strongest line) below which a line counts as
#: not excited.
_DEAD_LINE = 1e-14


def _complex_to_lists(a: np.ndarray) -> list:
    return np.stack([a.real, a.imag], axis=-1).tolist()


def _lists_to_complex(data: Any, what: str) -> np.ndarray:
    arr = np.asarray(data, dtype=float)
    if arr.ndim < 1 or arr.shape[-1] != 2:
        raise InputError(f"{what} must be nested lists of [re, im] pairs, got shape {arr.shape}")
    return arr[..., 0] + 1j * arr[..., 1]


@dataclass(frozen=True)
class FrequencyResponse:
    """A measured MIMO frequency response with its coherence.

    Attributes
    ----------
    freq_hz : numpy.ndarray, shape (n_f,)
        Frequency lines (Hz), increasing.
    H : numpy.ndarray, shape (n_outputs, n_inputs, n_f), complex
        Response per unit input (e.g. m of LVDT per m of drive).
    coherence : numpy.ndarray, shape (n_outputs, n_f)
        Multiple coherence of each output with all inputs, in [0, 1].
    ordinary_coherence, partial_coherence : numpy.ndarray or None, shape (n_outputs, n_inputs, n_f)
    input_names, output_names : tuple of str
    estimator : str
        ``"H1"``, ``"H2"``, ``"Hv"`` or another label (``"model"``, ``"adaptive"``).
    settings : dict
        How it was estimated (sample rate, segment length, window, ...).
    n_averages : int
        Number of segments averaged.
    """

    freq_hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    estimator: str = "H1"
    settings: dict[str, Any] = field(default_factory=dict)
    n_averages: int = 0
    ordinary_coherence: np.ndarray | None = None
    partial_coherence: np.ndarray | None = None

    def __post_init__(self) -> None:
        f = np.asarray(self.freq_hz, dtype=float).reshape(-1)
        H = np.asarray(self.H, dtype=complex)
        if H.ndim != 3 or H.shape[2] != f.size:
            raise InputError(
                f"H must have shape (n_outputs, n_inputs, n_f={f.size}), got {H.shape}"
            )
        if f.size and (not np.all(np.isfinite(f)) or np.any(np.diff(f) <= 0)):
            raise InputError("freq_hz must be finite and strictly increasing")
        n_out, n_in, _ = H.shape
        coh = np.asarray(self.coherence, dtype=float)
        if coh.shape != (n_out, f.size):
            raise InputError(f"coherence must have shape {(n_out, f.size)}, got {coh.shape}")
        ins, outs = tuple(map(str, self.input_names)), tuple(map(str, self.output_names))
        if len(ins) != n_in or len(outs) != n_out:
            raise InputError(
                f"{len(outs)} output and {len(ins)} input names for H of shape {H.shape}"
            )
        object.__setattr__(self, "freq_hz", f)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "coherence", coh)
        object.__setattr__(self, "input_names", ins)
        object.__setattr__(self, "output_names", outs)
        for name in ("ordinary_coherence", "partial_coherence"):
            val = getattr(self, name)
            if val is not None:
                val = np.asarray(val, dtype=float)
                if val.shape != H.shape:
                    raise InputError(f"{name} must have shape {H.shape}, got {val.shape}")
                object.__setattr__(self, name, val)

    def __matmul__(self, other: FrequencyResponse) -> FrequencyResponse:
        """``self @ other``: ``other`` followed by ``self``, on the same lines.

        The inputs of ``self`` must be the outputs of ``other``, by name and
        in order. The result has the outputs of ``self`` and the inputs of
        ``other``; a composed response is no measurement, so its coherence is
        the product of the two (an upper bound on what a measurement of the
        chain could show) and it has no partial or ordinary coherence.
        """
        if not isinstance(other, FrequencyResponse):
            return NotImplemented
        if self.input_names != other.output_names:
            raise InputError(
                f"cannot compose: the inputs {list(self.input_names)} are not the outputs "
                f"{list(other.output_names)} of the response before"
            )
        if self.freq_hz.shape != other.freq_hz.shape or not np.allclose(
            self.freq_hz, other.freq_hz, rtol=1e-12, atol=0.0
        ):
            raise InputError(
                "cannot compose responses on different frequency lines: "
                "interpolate one onto the other's lines first"
            )
        coh = self.coherence * np.min(other.coherence, axis=0)[None, :]
        return FrequencyResponse(
            freq_hz=self.freq_hz,
            H=compose(self.H, other.H),
            coherence=coh,
            input_names=other.input_names,
            output_names=self.output_names,
            estimator="composed",
        )

    @property
    def n_outputs(self) -> int:
        return self.H.shape[0]

    @property
    def n_inputs(self) -> int:
        return self.H.shape[1]

    @property
    def n_frequencies(self) -> int:
        return self.H.shape[2]

    def response(self, output_name: str, input_name: str) -> np.ndarray:
        """``H`` of one output/input pair by name, shape (n_f,)."""
        o = self._index(self.output_names, output_name)
        return self.H[o, self._index(self.input_names, input_name)]

    @staticmethod
    def _index(names: tuple[str, ...], name: str) -> int:
        try:
            return names.index(name)
        except ValueError:
            raise InputError(f"no channel {name!r} in the FRF; it has {list(names)}") from None

    def select(
        self, outputs: Sequence[str] | None = None, inputs: Sequence[str] | None = None
    ) -> FrequencyResponse:
        """The FRF restricted to some outputs and/or inputs (by name, in that order).

        Multiple and partial coherence are kept for the selected outputs; they
        still refer to all the original inputs.
        """
        io = [self._index(self.output_names, n) for n in (outputs or self.output_names)]
        ii = [self._index(self.input_names, n) for n in (inputs or self.input_names)]

        def sub(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[np.ix_(io, ii)]

        return FrequencyResponse(
            self.freq_hz, self.H[np.ix_(io, ii)], self.coherence[io],
            tuple(self.input_names[i] for i in ii), tuple(self.output_names[o] for o in io),
            self.estimator, dict(self.settings), self.n_averages,
            sub(self.ordinary_coherence), sub(self.partial_coherence),
        )  # fmt: skip

    def interpolate(
        self,
        freq_hz: np.ndarray,
        *,
        method: Literal["complex", "polar"] = "complex",
        outside: Literal["error", "zero", "edge"] = "error",
    ) -> FrequencyResponse:
        """The FRF on another frequency grid.

        Parameters
        ----------
        freq_hz : array_like, shape (m,)
            New lines (Hz), increasing.
        method : {"complex", "polar"}, optional
            Linear interpolation of real and imaginary parts, or of magnitude
            and unwrapped phase (better for delays on a coarse grid).
        outside : {"error", "zero", "edge"}, optional
            Lines outside the measured range: refuse, set H and coherence to
            0, or hold the end values.

        Raises
        ------
        InputError
            For a grid outside the measured range with ``outside="error"``.
        """
        f_new = np.asarray(freq_hz, dtype=float).reshape(-1)
        f = self.freq_hz
        tol = 1e-9 * max(1.0, float(abs(f[-1])))
        beyond = (f_new < f[0] - tol) | (f_new > f[-1] + tol)
        if outside == "error" and beyond.any():
            raise InputError(
                f"cannot interpolate to {f_new[beyond][0]:g} Hz: the FRF covers "
                f"{f[0]:g}-{f[-1]:g} Hz (use outside='zero' or 'edge')"
            )
        if outside not in ("error", "zero", "edge"):
            raise InputError(f"outside must be 'error', 'zero' or 'edge', got {outside!r}")

        def interp(a: np.ndarray) -> np.ndarray:
            flat = a.reshape(-1, f.size)
            out = np.empty((flat.shape[0], f_new.size), dtype=flat.dtype)
            for r in range(flat.shape[0]):
                out[r] = np.interp(f_new, f, flat[r])
            if outside == "zero":
                out[:, beyond] = 0
            return out.reshape((*a.shape[:-1], f_new.size))

        if method == "complex":
            H = interp(self.H.real) + 1j * interp(self.H.imag)
        elif method == "polar":
            H = interp(np.abs(self.H)) * np.exp(1j * interp(np.unwrap(np.angle(self.H), axis=-1)))
        else:
            raise InputError(f"method must be 'complex' or 'polar', got {method!r}")

        def opt(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else interp(a)

        return FrequencyResponse(
            f_new, H, interp(self.coherence), self.input_names, self.output_names,
            self.estimator, {**self.settings, "interpolated": method}, self.n_averages,
            opt(self.ordinary_coherence), opt(self.partial_coherence),
        )  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """A JSON-compatible dict (complex values as ``[re, im]`` pairs)."""
        out: dict[str, Any] = {
            "freq_hz": self.freq_hz.tolist(),
            "H": _complex_to_lists(self.H),
            "coherence": self.coherence.tolist(),
            "input_names": list(self.input_names),
            "output_names": list(self.output_names),
            "estimator": self.estimator,
            "settings": dict(self.settings),
            "n_averages": int(self.n_averages),
        }
        for name in ("ordinary_coherence", "partial_coherence"):
            val = getattr(self, name)
            out[name] = None if val is None else val.tolist()
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FrequencyResponse:
        """Rebuild from :meth:`to_dict` output.

        Raises
        ------
        InputError
            For a missing key, an unknown key or inconsistent shapes.
        """
        required = {"freq_hz", "H", "coherence", "input_names", "output_names"}
        optional = {"estimator", "settings", "n_averages", "ordinary_coherence",
                    "partial_coherence"}  # fmt: skip
        missing = required - set(data)
        if missing:
            raise InputError(f"FRF record is missing {sorted(missing)}")
        unknown = set(data) - required - optional
        if unknown:
            raise InputError(f"FRF record has unknown keys {sorted(unknown)}")

        def opt(name: str) -> np.ndarray | None:
            val = data.get(name)
            return None if val is None else np.asarray(val, dtype=float)

        return cls(
            freq_hz=np.asarray(data["freq_hz"], dtype=float),
            H=_lists_to_complex(data["H"], "H"),
            coherence=np.asarray(data["coherence"], dtype=float),
            input_names=tuple(data["input_names"]),
            output_names=tuple(data["output_names"]),
            estimator=str(data.get("estimator", "H1")),
            settings=dict(data.get("settings") or {}),
            n_averages=int(data.get("n_averages", 0)),
            ordinary_coherence=opt("ordinary_coherence"),
            partial_coherence=opt("partial_coherence"),
        )


def _as_array(a: Any, what: str) -> tuple[np.ndarray, tuple[str, ...] | None, float | None]:
    if isinstance(a, TimeHistory):
        return np.asarray(a.samples), a.names, a.sample_rate
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise SignalError(f"{what} must be (n_samples, n_channels), got shape {arr.shape}")
    return arr, None, None


def estimate_frf(
    x: Any,
    y: Any,
    fs_hz: float | None = None,
    *,
    segment_length: int,
    overlap: float = 0.5,
    window: str | tuple = "hann",
    estimator: Literal["H1", "H2", "Hv"] = "H1",
    segment_starts: Sequence[int] | np.ndarray | None = None,
    input_names: Sequence[str] | None = None,
    output_names: Sequence[str] | None = None,
) -> FrequencyResponse:
    """Estimate the MIMO FRF from inputs to outputs by cross-spectral averaging.

    Parameters
    ----------
    x : array_like, shape (n_samples, n_inputs), or TimeHistory
        Drives (inputs), e.g. actuator setpoints (m).
    y : array_like, shape (n_samples, n_outputs), or TimeHistory
        Responses (outputs), same length and rate as ``x``.
    fs_hz : float, optional
        Sample rate (Hz); taken from the time histories when omitted.
    segment_length : int
        Samples per segment; the line spacing is ``fs_hz / segment_length``.
    overlap : float, optional
        Fraction of overlap between consecutive segments, in [0, 1). Default 0.5.
    window : str or tuple, optional
        Any :func:`scipy.signal.get_window` name; ``"hann"`` for random
        drives, ``"boxcar"`` for periodic-random periods. Default "hann".
    estimator : {"H1", "H2", "Hv"}, optional
        See the module docstring. Default "H1".
    segment_starts : sequence of int, optional
        Explicit first sample of each segment (overrides ``overlap``): the
        steady periods of a periodic-random drive
        (:attr:`rigctl.dsp.excitation.Excitation.segment_starts`).
    input_names, output_names : sequence of str, optional
        Channel names (default from the time histories, else ``x0``, ``y0``...).

    Returns
    -------
    FrequencyResponse
        Lines ``0 .. fs_hz/2`` at ``fs_hz / segment_length`` spacing.

    Raises
    ------
    SignalError
        For shape or rate mismatches, non-finite samples, a record shorter
        than one segment, or segments outside the record.
    InputError
        For a bad estimator, window, overlap, or H2 with fewer outputs than inputs.
    """
    xa, x_names, x_fs = _as_array(x, "x")
    ya, y_names, y_fs = _as_array(y, "y")
    fs = fs_hz if fs_hz is not None else (x_fs or y_fs)
    if fs is None or not np.isfinite(fs) or fs <= 0:
        raise SignalError(f"fs_hz must be a positive sample rate (Hz), got {fs!r}")
    for rate, what in ((x_fs, "x"), (y_fs, "y")):
        if rate is not None and abs(rate - fs) > 1e-9 * fs:
            raise SignalError(f"{what} is sampled at {rate:g} Hz, not fs_hz = {fs:g} Hz")
    if xa.shape[0] != ya.shape[0]:
        raise SignalError(
            f"x has {xa.shape[0]} samples but y has {ya.shape[0]}: record them together"
        )
    if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(ya))):
        raise SignalError("x and y must be finite (a NaN sample would poison every average)")
    if estimator not in ESTIMATORS:
        raise InputError(f"estimator must be one of {ESTIMATORS}, got {estimator!r}")
    n_in, n_out = xa.shape[1], ya.shape[1]
    if estimator == "H2" and n_out < n_in:
        raise InputError(
            f"H2 needs at least as many outputs as inputs, got {n_out} outputs and {n_in} inputs"
        )
    n = xa.shape[0]
    seg = int(segment_length)
    if seg < 4 or seg > n:
        raise SignalError(f"segment_length must be in [4, n_samples={n}], got {segment_length!r}")
    if segment_starts is None:
        if not 0 <= overlap < 1:
            raise InputError(f"overlap must be in [0, 1), got {overlap!r}")
        step = max(1, seg - round(overlap * seg))
        starts = np.arange(0, n - seg + 1, step, dtype=np.int64)
    else:
        starts = np.asarray(segment_starts, dtype=np.int64).reshape(-1)
        if starts.size == 0 or starts.min() < 0 or starts.max() + seg > n:
            raise SignalError(
                f"segment_starts must be non-empty and lie within [0, {n - seg}] "
                f"for segments of {seg} samples in a record of {n}"
            )
    try:
        win = np.asarray(get_window(window, seg, fftbins=True), dtype=float)
    except (ValueError, TypeError) as exc:
        raise InputError(f"unknown window {window!r}: {exc}") from None

    freq, G = cross_spectra(np.hstack([xa, ya]), fs, starts, win)
    Gxx, Gxy = G[:, :n_in, :n_in], G[:, :n_in, n_in:]
    Gyx, Gyy = G[:, n_in:, :n_in], G[:, n_in:, n_in:]
    Gxx_inv = np.linalg.pinv(Gxx, rcond=1e-12, hermitian=True)
    H1 = Gyx @ Gxx_inv  # (f, out, in)
    if estimator == "H1":
        Hf = H1
    elif estimator == "H2":
        Hf = Gyy @ np.linalg.pinv(Gxy, rcond=1e-12)
    else:
        Hf = hv_from_cross_spectra(G, n_in)

    sxx = np.real(np.diagonal(Gxx, axis1=1, axis2=2))  # (f, in)
    syy = np.real(np.diagonal(Gyy, axis1=1, axis2=2))  # (f, out)
    ordinary = safe_ratio(np.abs(Gyx) ** 2, syy[:, :, None] * sxx[:, None, :])
    explained = np.real(np.einsum("foi,fio->fo", H1, Gxy))
    multiple = safe_ratio(explained, syy)
    partial = partial_coherence(G, n_in)
    # Lines the drives did not excite at all (DC after detrending, far outside
    # the excitation band) carry no information: H and coherence 0 there,
    # rather than rounding noise divided by rounding noise.
    power = sxx.sum(axis=1)
    dead = power <= _DEAD_LINE * power.max()
    Hf[dead] = 0.0
    multiple[dead] = 0.0
    ordinary[dead] = 0.0
    partial[:, :, dead] = 0.0
    xn = tuple(input_names or x_names or (f"x{i}" for i in range(n_in)))
    yn = tuple(output_names or y_names or (f"y{i}" for i in range(n_out)))
    settings = {
        "sample_rate_hz": float(fs), "segment_length": seg,
        "overlap": None if segment_starts is not None else float(overlap),
        "window": window if isinstance(window, str) else list(window),
        "resolution_hz": float(fs / seg),
    }  # fmt: skip
    return FrequencyResponse(
        freq_hz=freq, H=Hf.transpose(1, 2, 0), coherence=multiple.T,
        input_names=xn, output_names=yn, estimator=estimator, settings=settings,
        n_averages=int(starts.size), ordinary_coherence=ordinary.transpose(1, 2, 0),
        partial_coherence=partial,
    )  # fmt: skip
