"""Regularised inverse of a MIMO FRF, per frequency line.

Step 2 of drive-file iteration (``docs/iteration.md``): the drive correction is
``H^-1 (target - response)``, so ``H (n_outputs, n_inputs, n_f)`` (responses
x drives) is inverted per line into ``H^-1 (n_inputs, n_outputs, n_f)``
(drives x responses). A raw inverse amplifies noise wherever ``H`` is nearly
singular (anti-resonances, lines outside the excitation band, two drives
that move the responses alike), so:

- responses are weighted (``channel_weights``, ``W``): with more responses
  than drives the inverse is the weighted least-squares solution
  ``min |W (H d - e)|``; with fewer it is the minimum-norm one;
- the singular values ``s`` of ``W H`` are filtered: **Tikhonov**
  ``s / (s^2 + (lambda s_max)^2)`` with ``lambda`` relative to the largest
  singular value of the line, or **truncated SVD**, dropping ``s <
  s_max / condition_limit``;
- low coherence lowers trust: each response's column of the inverse is
  scaled by its multiple coherence (``coherence_weighting="scale"``) and
  lines below ``min_coherence`` are not corrected at all;
- the inverse is limited to a band with raised-cosine edges
  (:mod:`rigctl.dsp.bands`), so the correction has no sharp spectral edge.

The result carries diagnostics: the condition number of ``W H`` per line and
where singular directions were cut.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from rigctl.dsp.bands import band_weight
from rigctl.dsp.frf import FrequencyResponse
from rigctl.errors import InputError

__all__ = ["METHODS", "InverseFrf", "invert_frf"]

METHODS = ("tikhonov", "tsvd")


@dataclass(frozen=True)
class InverseFrf:
    """A regularised inverse model: drives per unit response.

    Attributes
    ----------
    freq_hz : numpy.ndarray, shape (n_f,)
        Frequency lines (Hz).
    H_inv : numpy.ndarray, shape (n_inputs, n_outputs, n_f), complex
        Drive (e.g. m) per unit response, band and coherence weights included.
    condition_number : numpy.ndarray, shape (n_f,)
        ``s_max / s_min`` of the weighted FRF per line (``inf`` if singular).
    rank : numpy.ndarray of int, shape (n_f,)
        Singular directions kept per line (Tikhonov: those with ``s >=
        lambda s_max``, i.e. attenuated by less than half).
    truncated : numpy.ndarray of bool, shape (n_f,)
        Lines where at least one direction was cut (``rank`` < full).
    band_weight : numpy.ndarray, shape (n_f,)
        The band window applied (0..1).
    input_names, output_names : tuple of str
        Drives and responses, as in the FRF.
    method : str
    settings : dict
    """

    freq_hz: np.ndarray
    H_inv: np.ndarray
    condition_number: np.ndarray
    rank: np.ndarray
    truncated: np.ndarray
    band_weight: np.ndarray
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    method: str
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def n_inputs(self) -> int:
        return self.H_inv.shape[0]

    @property
    def n_outputs(self) -> int:
        return self.H_inv.shape[1]

    def diagnostics(self) -> dict[str, Any]:
        """A JSON-compatible summary: worst condition number inside the band,
        truncated lines, settings."""
        in_band = self.band_weight > 0
        cond = self.condition_number[in_band]
        finite = cond[np.isfinite(cond)]
        return {
            "method": self.method,
            "settings": dict(self.settings),
            "max_condition_number": float(finite.max()) if finite.size else None,
            "singular_lines": int(np.count_nonzero(~np.isfinite(cond))),
            "truncated_lines": int(np.count_nonzero(self.truncated & in_band)),
            "truncated_hz": self.freq_hz[self.truncated & in_band].tolist(),
            "lines_in_band": int(np.count_nonzero(in_band)),
        }


def _weights(channel_weights, names: tuple[str, ...]) -> np.ndarray:
    n = len(names)
    if channel_weights is None:
        return np.ones(n)
    if isinstance(channel_weights, Mapping):
        unknown = set(channel_weights) - set(names)
        if unknown:
            raise InputError(
                f"channel_weights name {sorted(unknown)} not among the responses {list(names)}"
            )
        w = np.array([float(channel_weights.get(name, 1.0)) for name in names])
    else:
        w = np.asarray(channel_weights, dtype=float).reshape(-1)
        if w.size != n:
            raise InputError(f"channel_weights needs {n} values (one per response), got {w.size}")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
        raise InputError(f"channel_weights must be finite, >= 0 and not all 0, got {w.tolist()}")
    return w


def invert_frf(
    frf: FrequencyResponse,
    *,
    method: Literal["tikhonov", "tsvd"] = "tikhonov",
    regularisation: float = 1e-3,
    condition_limit: float = 1e3,
    band_hz: Sequence[float] | None = None,
    edge_octaves: float = 0.25,
    coherence_weighting: Literal["scale", "none"] = "scale",
    min_coherence: float = 0.0,
    channel_weights: Mapping[str, float] | Sequence[float] | None = None,
) -> InverseFrf:
    """Invert an FRF per frequency line with regularisation.

    Parameters
    ----------
    frf : FrequencyResponse
        ``H`` of shape (n_outputs, n_inputs, n_f), responses x drives.
    method : {"tikhonov", "tsvd"}, optional
        Singular-value filter (module docstring). Default "tikhonov".
    regularisation : float, optional
        Tikhonov ``lambda``, relative to the largest singular value of each
        line (>= 0; 0 is the plain pseudo-inverse). Default 1e-3.
    condition_limit : float, optional
        Truncated SVD: keep singular values ``>= s_max / condition_limit``
        (> 1). Default 1e3.
    band_hz : (float, float), optional
        Band of the inverse (Hz); None: all lines except DC.
    edge_octaves : float, optional
        Raised-cosine roll-off outside the band (octaves). Default 0.25.
    coherence_weighting : {"scale", "none"}, optional
        Scale each response's column of the inverse by its multiple coherence.
    min_coherence : float, optional
        Lines where a response's multiple coherence is below this get no
        correction from it, in [0, 1). Default 0.
    channel_weights : mapping of name to float, or sequence, optional
        Weight of each response in the least-squares fit (>= 0). Default 1.

    Returns
    -------
    InverseFrf

    Raises
    ------
    InputError
        For an unknown method, a negative regularisation, a condition limit
        <= 1, bad weights or a bad band.
    """
    if not isinstance(frf, FrequencyResponse):
        raise InputError(f"invert_frf needs a FrequencyResponse, got {type(frf).__name__}")
    if method not in METHODS:
        raise InputError(f"method must be one of {METHODS}, got {method!r}")
    if not np.isfinite(regularisation) or regularisation < 0:
        raise InputError(f"regularisation must be >= 0 (relative), got {regularisation!r}")
    if not np.isfinite(condition_limit) or condition_limit <= 1:
        raise InputError(f"condition_limit must be > 1, got {condition_limit!r}")
    if coherence_weighting not in ("scale", "none"):
        raise InputError(
            f"coherence_weighting must be 'scale' or 'none', got {coherence_weighting!r}"
        )
    if not 0 <= min_coherence < 1:
        raise InputError(f"min_coherence must be in [0, 1), got {min_coherence!r}")
    if not np.all(np.isfinite(frf.H)):
        raise InputError("the FRF has non-finite values; re-identify or interpolate them out")
    w = _weights(channel_weights, frf.output_names)
    f = frf.freq_hz

    A = (w[:, None, None] * frf.H).transpose(2, 0, 1)  # (f, out, in)
    U, s, Vh = np.linalg.svd(A, full_matrices=False)  # s: (f, k), descending
    s_max = s[:, :1]
    s_min = s[:, -1]
    # Numerical rank as numpy.linalg.matrix_rank: below this a singular value
    # is rounding noise of a singular line, not a direction to invert.
    alive = s > s_max * max(A.shape[1:]) * np.finfo(float).eps
    s_min = np.where(alive[:, -1], s_min, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(s_min > 0, s[:, 0] / np.where(s_min > 0, s_min, 1.0), np.inf)
    cond[s[:, 0] == 0] = np.inf
    if method == "tikhonov":
        a2 = (regularisation * s_max) ** 2
        with np.errstate(divide="ignore", invalid="ignore"):
            filt = np.where(alive, s / (s**2 + a2), 0.0)
        kept = alive & (s >= regularisation * s_max)
    else:
        kept = alive & (s >= s_max / condition_limit)
        filt = np.where(kept, 1.0 / np.where(kept, s, 1.0), 0.0)
    rank = kept.sum(axis=1)
    # pinv = V diag(filt) U^H, then the response weights W on the right.
    A_pinv = (Vh.conj().transpose(0, 2, 1) * filt[:, None, :]) @ U.conj().transpose(0, 2, 1)
    H_inv = A_pinv.transpose(1, 2, 0) * w[None, :, None]  # (in, out, f)

    if coherence_weighting == "scale":
        H_inv = H_inv * frf.coherence[None, :, :]
    if min_coherence > 0:
        H_inv = H_inv * (frf.coherence >= min_coherence)[None, :, :]
    if band_hz is not None:
        bw = band_weight(f, band_hz, edge_octaves=edge_octaves)
    else:
        bw = (f > 0).astype(float)
    H_inv = H_inv * bw[None, None, :]

    settings = {
        "regularisation": float(regularisation),
        "condition_limit": float(condition_limit),
        "band_hz": None if band_hz is None else [float(v) for v in band_hz],
        "edge_octaves": float(edge_octaves),
        "coherence_weighting": coherence_weighting,
        "min_coherence": float(min_coherence),
        "channel_weights": w.tolist(),
    }
    return InverseFrf(
        freq_hz=f.copy(),
        H_inv=H_inv,
        condition_number=cond,
        rank=rank,
        truncated=rank < min(frf.n_inputs, frf.n_outputs),
        band_weight=bw,
        input_names=frf.input_names,
        output_names=frf.output_names,
        method=method,
        settings=settings,
    )
