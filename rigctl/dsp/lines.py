"""MIMO frequency responses line by line: the series connection of two
responses and a response applied to input spectra. Shapes follow
:mod:`rigctl.dsp`: a response is ``(n_outputs, n_inputs, n_frequencies)``;
re-exported by :mod:`rigctl.dsp.frf`."""

from __future__ import annotations

import numpy as np

__all__ = ["apply_lines", "compose"]


def compose(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
    """The series connection of two MIMO responses, line by line.

    Parameters
    ----------
    outer : numpy.ndarray, shape (n_out, n_mid, n_f)
        The second system (its inputs are the first one's outputs).
    inner : numpy.ndarray, shape (n_mid, n_in, n_f)
        The first system.

    Returns
    -------
    numpy.ndarray, shape (n_out, n_in, n_f)
        ``outer[:, :, k] @ inner[:, :, k]`` at every line ``k``.
    """
    return np.einsum("oaf,aif->oif", outer, inner)


def apply_lines(h: np.ndarray, spectrum: np.ndarray) -> np.ndarray:
    """A MIMO response applied to input spectra, line by line.

    Parameters
    ----------
    h : numpy.ndarray, shape (n_out, n_in, n_f)
    spectrum : numpy.ndarray, shape (n_f, n_in)
        One column per input (the layout of ``rfft(x, axis=0)``).

    Returns
    -------
    numpy.ndarray, shape (n_f, n_out)
    """
    return np.einsum("oif,fi->fo", h, spectrum)
