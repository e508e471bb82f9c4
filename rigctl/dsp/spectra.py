"""Averaged cross-power matrices and the FRF estimators built on them.

The numerical core of :mod:`rigctl.dsp.frf` (and of the model update in
:mod:`rigctl.dsp.update`): Welch-style averages of ``E[z z^H]`` over
windowed segments, computed in batches with one ``rfft`` per batch and a
batched matrix product (no loop over frequency lines), and the H1, Hv and
coherence formulas on them. ``z = [x; y]``: inputs first, then outputs.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "augmented_cross_spectra",
    "cross_spectra",
    "h1_from_cross_spectra",
    "hv_from_cross_spectra",
    "partial_coherence",
    "safe_ratio",
]

# Segments are transformed in batches holding about this many complex values,
# so a one-hour record never needs all its spectra in memory at once.
_BATCH_VALUES = 4_000_000


def cross_spectra(
    z: np.ndarray, fs_hz: float, starts: np.ndarray, window: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Averaged one-sided cross-power matrices ``E[z z^H]`` of the columns of ``z``.

    Parameters
    ----------
    z : numpy.ndarray, shape (n_samples, n_channels)
    fs_hz : float
        Sample rate (Hz).
    starts : numpy.ndarray of int
        First sample of each segment.
    window : numpy.ndarray, shape (segment_length,)

    Returns
    -------
    freq_hz : numpy.ndarray, shape (n_f,)
    G : numpy.ndarray, shape (n_f, n_channels, n_channels), complex
        ``G[f, i, j] = E[Z_i Z_j^*]`` in units_i * units_j / Hz.
    """
    n_seg_len = window.size
    n_ch = z.shape[1]
    n_f = n_seg_len // 2 + 1
    G = np.zeros((n_f, n_ch, n_ch), dtype=complex)
    batch = max(1, _BATCH_VALUES // (n_seg_len * n_ch))
    offsets = np.arange(n_seg_len)
    for b in range(0, starts.size, batch):
        seg = z[starts[b : b + batch, None] + offsets]  # (s, N, ch)
        seg = seg - seg.mean(axis=1, keepdims=True)
        seg *= window[None, :, None]
        Z = np.fft.rfft(seg, axis=1).transpose(1, 2, 0)  # (f, ch, s)
        G += Z @ Z.conj().transpose(0, 2, 1)
    scale = np.full(n_f, 2.0 / (fs_hz * np.sum(window**2) * starts.size))
    scale[0] /= 2
    if n_seg_len % 2 == 0:
        scale[-1] /= 2
    G *= scale[:, None, None]
    return np.fft.rfftfreq(n_seg_len, 1.0 / fs_hz), G


def safe_ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    # Lines with no power (DC after detrending, outside the excitation band)
    # get coherence 0, not NaN: stored FRFs must stay JSON-compatible.
    tiny = np.finfo(float).tiny
    out = np.where(den > tiny, num / np.where(den > tiny, den, 1.0), 0.0)
    return np.clip(out.real, 0.0, 1.0)


def h1_from_cross_spectra(G: np.ndarray, n_inputs: int) -> tuple[np.ndarray, np.ndarray]:
    """H1 and multiple coherence from averaged cross-power matrices.

    Parameters
    ----------
    G : numpy.ndarray, shape (n_f, n_inputs + n_outputs, n_inputs + n_outputs)
        ``E[z z^H]`` of ``z = [x; y]`` per line (:func:`cross_spectra`).
    n_inputs : int
        How many of the leading channels are inputs.

    Returns
    -------
    H : numpy.ndarray, shape (n_outputs, n_inputs, n_f), complex
    coherence : numpy.ndarray, shape (n_outputs, n_f)
        Multiple coherence per output (0 on lines without output power).
    """
    n_in = int(n_inputs)
    Gxx, Gxy = G[:, :n_in, :n_in], G[:, :n_in, n_in:]
    Gyx, Gyy = G[:, n_in:, :n_in], G[:, n_in:, n_in:]
    H1 = Gyx @ np.linalg.pinv(Gxx, rcond=1e-12, hermitian=True)
    syy = np.real(np.diagonal(Gyy, axis1=1, axis2=2))
    coherence = safe_ratio(np.real(np.einsum("foi,fio->fo", H1, Gxy)), syy)
    return H1.transpose(1, 2, 0), coherence.T


def augmented_cross_spectra(G: np.ndarray, n_inputs: int) -> np.ndarray:
    """Per output, the cross-power matrix of ``[x_1..x_n, y_o]``.

    Returns shape (n_outputs, n_f, n_inputs + 1, n_inputs + 1).
    """
    n_in = int(n_inputs)
    n_out = G.shape[1] - n_in
    idx = np.array([[*range(n_in), n_in + o] for o in range(n_out)])
    return G[:, idx[:, :, None], idx[:, None, :]].transpose(1, 0, 2, 3)


def hv_from_cross_spectra(G: np.ndarray, n_inputs: int) -> np.ndarray:
    """Hv (total least squares per output and line), shape (n_f, n_outputs, n_inputs).

    The eigenvector ``v`` of the smallest eigenvalue of each output's augmented
    cross-power matrix satisfies ``v^H [X; y] ~ 0``, so ``y = -(v_x^H / v_y^*) X``.
    """
    n_in = int(n_inputs)
    _, vecs = np.linalg.eigh(augmented_cross_spectra(G, n_in))
    v = vecs[..., 0]  # eigenvector of the smallest eigenvalue: (out, f, n_in+1)
    vy = v[..., n_in]
    ok = np.abs(vy) > 1e-12
    H = np.where(
        ok[..., None], -np.conj(v[..., :n_in]) / np.conj(np.where(ok, vy, 1))[..., None], 0
    )
    return H.transpose(1, 0, 2)  # (f, out, in)


def partial_coherence(G: np.ndarray, n_inputs: int) -> np.ndarray:
    """Partial coherence of each output with each input given the other inputs,
    ``|C_iy|^2 / (C_ii C_yy)`` with ``C`` the inverse augmented cross-power
    matrix; shape (n_outputs, n_inputs, n_f)."""
    n_in = int(n_inputs)
    C = np.linalg.pinv(augmented_cross_spectra(G, n_in), rcond=1e-12, hermitian=True)
    diag = np.real(np.diagonal(C, axis1=2, axis2=3))  # (out, f, n_in+1)
    num = np.abs(C[..., :n_in, n_in]) ** 2  # (out, f, in)
    den = diag[..., :n_in] * diag[..., n_in : n_in + 1]
    return safe_ratio(num, den).transpose(0, 2, 1)  # (out, in, f)
