"""The drive update of drive-file iteration: classic and adaptive.

Steps 3 and 4 of ``domain.md``: the first drive is ``d_1 = H^-1 target`` and
each iteration corrects it with the response error,

    d_{k+1} = d_k + g * H^-1 (target - response_k),

where ``H^-1`` is the regularised inverse of the identified FRF
(:mod:`rigctl.dsp.inverse`) and ``g`` a gain per drive channel, optionally
shaped over frequency. Both products are filtered over the whole record by
:func:`rigctl.dsp.filtering.apply_frequency_response` (no circular
wrap-around), so the record length and the FRF resolution are independent.

The classic update keeps ``H`` fixed. On a nonlinear specimen identified at
a low level, ``H`` is then wrong at the test level (a softening specimen has
less gain than identified: the classic update under-corrects and converges
slowly; a hardening one over-corrects and may diverge). :class:`AdaptiveUpdater`
adds two remedies, each of which can be switched off:

model update
    After each iteration the drive ``d_k`` and the response ``r_k`` it
    produced give an H1 estimate of the specimen *at the test level*, with
    its multiple coherence: the best linear approximation (BLA) of the
    nonlinear specimen for this drive. For Gaussian-like drives through a
    static nonlinearity ``f`` the BLA is ``E[f']`` (Bussgang), the average
    tangent, which is the derivative a Newton step needs. The model is
    blended line by line and response by response, ``H <- (1 - c) H + c
    H_bla``, with ``c`` that coherence times a drive-richness factor (lines
    the drive hardly excites keep the model they had). With
    ``model_data="delta"`` the estimate comes instead from the changes
    ``d_k - d_{k-1} -> r_k - r_{k-1}`` (a secant, Broyden-like). Measured on
    the saturating plant of ``tests/dsp/test_update.py`` it ends lower (1.2 %
    after ten responses against 1.65 % for the default and 2.6 % for the
    classic update) but not monotonically: once the corrections approach the
    noise its estimate wanders and the error went from 3.4 % to 7.6 % and
    back within three iterations. The default is the robust one.
band gains
    The error power is measured in octave bands each iteration; a band whose
    error grew gets its gain halved, a band whose error fell gets it raised
    (up to ``max_gain``), so a band that would diverge is calmed without
    slowing the others.

Everything here is pure numerics: arrays or time histories in and out.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from rigctl.dsp.bands import band_weight
from rigctl.dsp.filtering import apply_frequency_response
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.inverse import InverseFrf, invert_frf
from rigctl.dsp.spectra import cross_spectra, h1_from_cross_spectra
from rigctl.errors import InputError, SignalError
from rigctl.signals import Channel, TimeHistory

__all__ = [
    "AdaptiveUpdater",
    "band_gains",
    "correction_filter",
    "drive_correction",
    "initial_drive",
    "update_drive",
]


def _gain_matrix(
    gain: float | Sequence[float] | np.ndarray, n_in: int, freq_hz: np.ndarray
) -> np.ndarray:
    """Gain as (n_in, n_f): a scalar, one per drive, or one per drive and line."""
    g = np.asarray(gain, dtype=float)
    if g.ndim == 0:
        g = np.full((n_in, freq_hz.size), float(g))
    elif g.ndim == 1 and g.size == n_in:
        g = np.repeat(g[:, None], freq_hz.size, axis=1)
    elif g.ndim == 2 and g.shape == (n_in, freq_hz.size):
        g = g.copy()
    else:
        raise InputError(
            f"gain must be a number, {n_in} numbers (one per drive) or shape "
            f"({n_in}, {freq_hz.size}) (per drive and frequency line), got shape {g.shape}"
        )
    if not np.all(np.isfinite(g)) or np.any(g < 0) or np.any(g > 2):
        raise InputError("gain must be finite and within [0, 2]")
    return g


def band_gains(
    freq_hz: np.ndarray,
    gains: Sequence[tuple[float, float, float]],
    *,
    default: float = 1.0,
    edge_octaves: float = 0.25,
) -> np.ndarray:
    """A frequency-shaped gain from ``(f_low_hz, f_high_hz, gain)`` bands.

    Between bands the gain is ``default``; each band blends in with the
    raised-cosine edges of :func:`rigctl.dsp.bands.band_weight`. Later bands
    win where bands overlap.

    Parameters
    ----------
    freq_hz : array_like, shape (n_f,)
        Lines (Hz), e.g. ``inverse.freq_hz``.
    gains : sequence of (float, float, float)
        Band edges (Hz) and the gain inside, e.g. ``[(0.3, 3.0, 0.5)]`` for
        a cautious gain around the body modes.
    default : float, optional
    edge_octaves : float, optional

    Returns
    -------
    numpy.ndarray, shape (n_f,)
        Multiply by per-drive gains for the ``(n_inputs, n_f)`` form that
        :func:`correction_filter` takes.
    """
    f = np.asarray(freq_hz, dtype=float)
    g = np.full(f.shape, float(default))
    for band in gains:
        try:
            lo, hi, value = (float(v) for v in band)
        except (TypeError, ValueError):
            raise InputError(f"a gain band is (f_low_hz, f_high_hz, gain), got {band!r}") from None
        w = band_weight(f, (lo, hi), edge_octaves=edge_octaves)
        g = (1.0 - w) * g + w * value
    return g


def correction_filter(inverse: InverseFrf, gain: Any = 1.0) -> np.ndarray:
    """``diag(g(f)) H^-1(f)``: responses' error to drive correction.

    Parameters
    ----------
    inverse : InverseFrf
        Shape (n_inputs, n_outputs, n_f).
    gain : float, sequence of float or array, optional
        Scalar, one per drive (n_inputs,), or (n_inputs, n_f) on the
        inverse's lines.

    Returns
    -------
    numpy.ndarray, shape (n_inputs, n_outputs, n_f), complex
    """
    return _gain_matrix(gain, inverse.n_inputs, inverse.freq_hz)[:, None, :] * inverse.H_inv


def _columns(data: Any, names: Sequence[str], what: str) -> tuple[np.ndarray, float | None]:
    """Samples of ``names`` from a TimeHistory (by name) or an array (in order)."""
    if isinstance(data, TimeHistory):
        missing = [n for n in names if n not in data]
        if missing:
            raise SignalError(f"{what} has no channel {missing[0]!r}; it has {list(data.names)}")
        return np.asarray(data.select(names).samples), data.sample_rate
    arr = np.asarray(data, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != len(names):
        raise SignalError(
            f"{what} must have shape (n_samples, {len(names)}) for channels {list(names)}, "
            f"got {arr.shape}"
        )
    return arr, None


def _rate(fs_hz: float | None, *rates: float | None) -> float:
    known = [r for r in rates if r is not None]
    fs = fs_hz if fs_hz is not None else (known[0] if known else None)
    if fs is None or not np.isfinite(fs) or fs <= 0:
        raise SignalError(f"fs_hz must be a positive sample rate (Hz), got {fs!r}")
    for r in known:
        if abs(r - fs) > 1e-9 * fs:
            raise SignalError(f"time histories sampled at {r:g} Hz and {fs:g} Hz: resample first")
    return float(fs)


def _as_drive(template: Any, samples: np.ndarray, names: Sequence[str], fs: float) -> Any:
    if isinstance(template, TimeHistory):
        chans = template.select(names).channels if all(n in template for n in names) else names
        return TimeHistory(fs, chans, samples, template.metadata, start_time=template.start_time)
    return samples


def drive_correction(
    error: Any, inverse: InverseFrf, fs_hz: float | None = None, *, gain: Any = 1.0
) -> np.ndarray:
    """``g H^-1 error`` over a whole record.

    Parameters
    ----------
    error : array_like, shape (n_samples, n_outputs), or TimeHistory
        Target minus response, in the responses' units; a time history is
        matched to ``inverse.output_names`` by name.
    inverse : InverseFrf
    fs_hz : float, optional
        Sample rate (Hz); from the time history when omitted.
    gain : see :func:`correction_filter`

    Returns
    -------
    numpy.ndarray, shape (n_samples, n_inputs)
        Drive correction (drive units, e.g. m).
    """
    e, rate = _columns(error, inverse.output_names, "error")
    fs = _rate(fs_hz, rate)
    C = correction_filter(inverse, gain)
    return apply_frequency_response(e, fs, C, freq_hz=inverse.freq_hz)


def initial_drive(target: Any, inverse: InverseFrf, fs_hz: float | None = None) -> Any:
    """``d_1 = H^-1 target``.

    Parameters
    ----------
    target : array_like, shape (n_samples, n_outputs), or TimeHistory
    inverse : InverseFrf
    fs_hz : float, optional

    Returns
    -------
    numpy.ndarray (n_samples, n_inputs) or TimeHistory
        A time history (channels ``inverse.input_names``, setpoints in m) when
        the target is one.
    """
    t, rate = _columns(target, inverse.output_names, "target")
    fs = _rate(fs_hz, rate)
    d = apply_frequency_response(t, fs, inverse.H_inv, freq_hz=inverse.freq_hz)
    if isinstance(target, TimeHistory):
        chans = [Channel(n, "m", "setpoint") for n in inverse.input_names]
        meta = {"source": "rigctl initial drive (H^-1 target)"}
        return TimeHistory(fs, chans, d, meta, start_time=target.start_time)
    return d


def update_drive(
    drive: Any,
    target: Any,
    response: Any,
    inverse: InverseFrf,
    *,
    gain: Any = 0.8,
    fs_hz: float | None = None,
) -> Any:
    """The classic update ``d_{k+1} = d_k + g H^-1 (target - response_k)``.

    Parameters
    ----------
    drive : array_like, shape (n_samples, n_inputs), or TimeHistory
        The drive ``d_k`` that produced ``response``.
    target, response : array_like, shape (n_samples, n_outputs), or TimeHistory
        Matched by name to ``inverse.output_names`` when time histories (a
        whole recording may be passed as the response).
    inverse : InverseFrf
    gain : see :func:`correction_filter`. Default 0.8.
    fs_hz : float, optional

    Returns
    -------
    Same type as ``drive``: the next drive.
    """
    d, rd = _columns(drive, inverse.input_names, "drive")
    t, rt = _columns(target, inverse.output_names, "target")
    r, rr = _columns(response, inverse.output_names, "response")
    fs = _rate(fs_hz, rd, rt, rr)
    if not d.shape[0] == t.shape[0] == r.shape[0]:
        raise SignalError(
            f"drive, target and response lengths differ ({d.shape[0]}, {t.shape[0]}, "
            f"{r.shape[0]} samples): align the response to the drive's sample 0"
        )
    new = d + drive_correction(t - r, inverse, fs, gain=gain)
    return _as_drive(drive, new, inverse.input_names, fs)


def _band_weight_of(inverse: InverseFrf, freq_hz: np.ndarray) -> np.ndarray:
    """The inverse's band window at other lines (Hz), by interpolation."""
    return np.interp(freq_hz, inverse.freq_hz, inverse.band_weight, left=0.0, right=0.0)


class AdaptiveUpdater:
    """Drive iteration with model update and per-band gains (module docstring).

    One instance per iteration session; call :meth:`initial_drive` once, then
    :meth:`update` with each drive and the response it produced.

    Parameters
    ----------
    frf : FrequencyResponse
        The identified FRF, responses x drives; its grid is the model's grid.
    gain : float or sequence of float, optional
        Starting gain, scalar or one per drive. Default 0.8.
    model_update : bool, optional
        Blend the test-level estimate from the iteration's data into the model.
    adapt_gain : bool, optional
        Adjust the gain per octave band from the observed error change.
    min_gain, max_gain : float, optional
        Bounds of the adapted band gains. Default 0.1 and 1.0.
    segment_length : int, optional
        Segment (samples) of the model-update estimate; default the FRF's
        ``settings["segment_length"]``, shortened to a quarter of short records.
    model_data : {"operating", "delta"}, optional
        Estimate the model update from ``(d_k, r_k)`` (default) or from the
        changes since the previous iteration.
    richness : float, optional
        A line takes part in the model update in proportion to the smallest
        drive eigenvalue of its cross-power matrix over ``richness`` times
        the band's median largest one (capped at 1). Default 1e-3.
    **inverse_options
        Passed to :func:`rigctl.dsp.inverse.invert_frf` (``method``,
        ``regularisation``, ``condition_limit``, ``band_hz``, ``edge_octaves``,
        ``min_coherence``, ``channel_weights``, ``coherence_weighting``).
    """

    def __init__(
        self,
        frf: FrequencyResponse,
        *,
        gain: float | Sequence[float] = 0.8,
        model_update: bool = True,
        adapt_gain: bool = True,
        min_gain: float = 0.1,
        max_gain: float = 1.0,
        segment_length: int | None = None,
        model_data: str = "operating",
        richness: float = 1e-3,
        **inverse_options: Any,
    ) -> None:
        if not isinstance(frf, FrequencyResponse):
            raise InputError(f"AdaptiveUpdater needs a FrequencyResponse, got {type(frf).__name__}")
        if model_data not in ("operating", "delta"):
            raise InputError(f"model_data must be 'operating' or 'delta', got {model_data!r}")
        if not np.isfinite(richness) or richness <= 0:
            raise InputError(f"richness must be > 0, got {richness!r}")
        self.model_data = model_data
        self.richness = float(richness)
        if not 0 < min_gain <= max_gain <= 2:
            raise InputError(f"need 0 < min_gain <= max_gain <= 2, got {min_gain}, {max_gain}")
        self.identified = frf
        self.model = frf
        self.inverse_options = dict(inverse_options)
        self.inverse = invert_frf(frf, **self.inverse_options)
        self.base_gain = _gain_matrix(gain, frf.n_inputs, frf.freq_hz)[:, 0]
        self.model_update = bool(model_update)
        self.adapt_gain = bool(adapt_gain)
        self.min_gain, self.max_gain = float(min_gain), float(max_gain)
        self.segment_length = segment_length or int(frf.settings.get("segment_length", 0)) or None
        band = self.inverse_options.get("band_hz")
        f = frf.freq_hz
        lo, hi = band if band is not None else (f[1] if f.size > 1 else 1.0, f[-1])
        n_bands = max(1, int(np.ceil(np.log2(hi / lo))))
        self.band_edges_hz = lo * 2.0 ** np.arange(n_bands + 1)
        self.band_factor = np.ones(n_bands)
        self.history: list[dict[str, Any]] = []
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        self._n_samples: int | None = None
        self._band_error: np.ndarray | None = None

    # -- gain over frequency ----------------------------------------------------------

    def gain(self) -> np.ndarray:
        """The current gain per drive and line, shape (n_inputs, n_f)."""
        f = self.model.freq_hz
        centres = np.sqrt(self.band_edges_hz[:-1] * self.band_edges_hz[1:])
        # Interpolate in log-frequency between band centres: no gain steps.
        with np.errstate(divide="ignore"):
            factor = np.interp(np.log(np.maximum(f, 1e-12)), np.log(centres), self.band_factor)
        g = self.base_gain[:, None] * factor[None, :]
        return np.clip(g, 0.0, 2.0)

    def _band_error_power(self, e: np.ndarray, t: np.ndarray, fs: float) -> np.ndarray:
        seg = self._segment(e.shape[0])
        win = np.hanning(seg + 1)[:-1]
        step = seg // 2
        starts = np.arange(0, e.shape[0] - seg + 1, step)
        # Relative error: each response normalised by its target mean square,
        # so loads (N) and deflections (m) count alike.
        scale = 1.0 / np.maximum(np.mean(t**2, axis=0), np.finfo(float).tiny)
        f, G = cross_spectra(e * np.sqrt(scale), fs, starts, win)
        psd = np.real(np.einsum("fii->f", G))
        idx = np.digitize(f, self.band_edges_hz) - 1
        return np.array([psd[idx == b].sum() for b in range(self.band_factor.size)])

    def _segment(self, n: int) -> int:
        seg = self.segment_length or n // 4
        return int(max(16, min(seg, n // 4)))

    # -- model update -----------------------------------------------------------------

    def _model_update(self, dd: np.ndarray, dr: np.ndarray, fs: float) -> float:
        """Blend the H1 of (dd -> dr) into the model; returns the mean blend weight."""
        seg = self._segment(dd.shape[0])
        win = np.hanning(seg + 1)[:-1]
        starts = np.arange(0, dd.shape[0] - seg + 1, seg // 2)
        f, G = cross_spectra(np.hstack([dd, dr]), fs, starts, win)
        n_in = dd.shape[1]
        H_bla, coh = h1_from_cross_spectra(G, n_in)
        # Trust the estimate only where every drive direction carried power: on
        # lines the drive hardly excites, H1 divides noise (or leakage) by
        # almost nothing and the coherence cannot be trusted either.
        eig = np.linalg.eigvalsh(G[:, :n_in, :n_in])  # (f, n_in), ascending
        in_band = _band_weight_of(self.inverse, f) > 0
        ref = np.median(eig[in_band, -1]) if in_band.any() else eig[:, -1].max()
        richness = np.clip(eig[:, 0] / (self.richness * ref + np.finfo(float).tiny), 0.0, 1.0)
        trust = coh * (richness * in_band)[None, :]
        model = self.model
        if f.size != model.freq_hz.size or not np.allclose(f, model.freq_hz):
            sec = FrequencyResponse(f, H_bla, trust, model.input_names, model.output_names)
            sec = sec.interpolate(model.freq_hz, outside="zero")
            H_bla, trust = sec.H, sec.coherence
        H = (1.0 - trust)[:, None, :] * model.H + trust[:, None, :] * H_bla
        self.model = FrequencyResponse(
            model.freq_hz, H, self.identified.coherence, model.input_names, model.output_names,
            "adaptive", {**model.settings, "updates": len(self.history) + 1},
            model.n_averages,
        )  # fmt: skip
        self.inverse = invert_frf(self.model, **self.inverse_options)
        return float(trust.mean())

    # -- the iteration ----------------------------------------------------------------

    def initial_drive(self, target: Any, fs_hz: float | None = None) -> Any:
        """``d_1 = H^-1 target`` with the identified model (see :func:`initial_drive`)."""
        return initial_drive(target, self.inverse, fs_hz)

    def update(self, drive: Any, target: Any, response: Any, fs_hz: float | None = None) -> Any:
        """The next drive from ``drive`` (d_k) and the ``response`` it produced.

        Parameters
        ----------
        drive : array_like, shape (n_samples, n_inputs), or TimeHistory
        target, response : array_like, shape (n_samples, n_outputs), or TimeHistory
        fs_hz : float, optional

        Returns
        -------
        Same type as ``drive``. :attr:`history` gets one dict per call
        (``band_factor``, ``band_error``, ``model_trust``).
        """
        names_in, names_out = self.model.input_names, self.model.output_names
        d, rd = _columns(drive, names_in, "drive")
        t, rt = _columns(target, names_out, "target")
        r, rr = _columns(response, names_out, "response")
        fs = _rate(fs_hz, rd, rt, rr)
        if not d.shape[0] == t.shape[0] == r.shape[0]:
            raise SignalError(
                f"drive, target and response lengths differ ({d.shape[0]}, {t.shape[0]}, "
                f"{r.shape[0]} samples): align the response to the drive's sample 0"
            )
        if d.shape[0] < 64:
            raise SignalError(f"records of {d.shape[0]} samples are too short to update a model")
        if self._n_samples is not None and self._n_samples != d.shape[0]:
            raise SignalError("the drive changed length between iterations: start a new updater")
        e = t - r
        entry: dict[str, Any] = {"iteration": len(self.history) + 1}
        if self.model_update:
            if self.model_data == "delta":
                d0, r0 = self._previous if self._previous is not None else (0.0, 0.0)
                entry["model_trust"] = self._model_update(d - d0, r - r0, fs)
            else:
                entry["model_trust"] = self._model_update(d, r, fs)
        if self.adapt_gain:
            band_err = self._band_error_power(e, t, fs)
            if self._band_error is not None:
                grew = band_err > self._band_error
                self.band_factor = np.where(grew, self.band_factor * 0.5, self.band_factor * 1.1)
                lo = self.min_gain / self.base_gain.max()
                hi = self.max_gain / self.base_gain.max()
                self.band_factor = np.clip(self.band_factor, lo, hi)
            self._band_error = band_err
            entry["band_error"] = band_err.tolist()
        entry["band_factor"] = self.band_factor.tolist()
        self.history.append(entry)
        # Only the secant needs the previous pair (and it costs a record's memory).
        self._previous = (d.copy(), r.copy()) if self.model_data == "delta" else None
        self._n_samples = d.shape[0]
        new = d + drive_correction(e, self.inverse, fs, gain=self.gain())
        return _as_drive(drive, new, names_in, fs)
