"""Random roads of ISO 8608: the classes' displacement PSDs and synthetic
profiles of a class."""

from __future__ import annotations

import math

import numpy as np

from rigctl.errors import InputError
from rigctl.road.profiles import _positive, make_profile
from rigctl.signals import TimeHistory

__all__ = [
    "ISO8608_BAND",
    "ISO8608_CLASSES",
    "N0_CYCLES_PER_M",
    "iso8608_gd",
    "iso8608_profile",
    "iso8608_rms",
]

#: Reference spatial frequency of ISO 8608 (cycles/m).
N0_CYCLES_PER_M = 0.1
#: Geometric-mean displacement PSD ``Gd(n0)`` (m^3) of each ISO 8608 class:
#: 16e-6 m^3 for A, times 4 per class.
ISO8608_CLASSES = {c: 16e-6 * 4.0**k for k, c in enumerate("ABCDEFGH")}
#: Spatial-frequency band of ISO 8608 (cycles/m): wavelengths 90.9 m to 0.353 m.
#: Over it a class C road has an RMS of 15.2 mm; the often quoted "about
#: 16 mm" is the band 0.01-10 cycles/m (wavelengths up to 100 m).
ISO8608_BAND = (0.011, 2.83)


def iso8608_gd(road_class: str) -> float:
    """``Gd(n0)`` (m^3) of an ISO 8608 class ``"A"`` .. ``"H"``."""
    key = str(road_class).strip().upper()
    if key not in ISO8608_CLASSES:
        raise InputError(
            f"road_class must be one of the ISO 8608 classes {', '.join(ISO8608_CLASSES)}, "
            f"got {road_class!r}"
        )
    return ISO8608_CLASSES[key]


def _check_band(band: tuple[float, float]) -> tuple[float, float]:
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError):
        raise InputError(f"band must be (low, high) in cycles/m, got {band!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise InputError(f"band must be (low, high) cycles/m with 0 < low < high, got {band!r}")
    return lo, hi


def iso8608_rms(road_class: str, band: tuple[float, float] = ISO8608_BAND) -> float:
    """RMS elevation (m) of an ISO 8608 road over a spatial-frequency band:
    ``sqrt(Gd(n0) n0^2 (1/n_low - 1/n_high))`` for the slope -2 of the
    standard (``band`` in cycles/m)."""
    lo, hi = _check_band(band)
    return math.sqrt(iso8608_gd(road_class) * N0_CYCLES_PER_M**2 * (1.0 / lo - 1.0 / hi))


def iso8608_profile(
    road_class: str,
    length_m: float,
    *,
    spacing_m: float = 0.05,
    seed: int | None = None,
    band: tuple[float, float] = ISO8608_BAND,
) -> TimeHistory:
    """A synthetic ISO 8608 road profile.

    A sum of cosines at the harmonics ``n_i = i / length`` (cycles/m) inside
    ``band``, amplitudes ``sqrt(2 Gd(n_i) dn)`` with ``Gd(n) = Gd(n0)
    (n/n0)^-2``, ``n0 = 0.1`` cycles/m, and phases uniform on [0, 2 pi) from
    ``numpy.random.default_rng(seed)``; summed by one inverse FFT. The mean
    square over the length is exactly ``sum(Gd(n_i) dn)`` (stored as
    ``metadata["rms_m"]``), the Riemann sum of :func:`iso8608_rms`.

    Parameters
    ----------
    road_class : str
        ``"A"`` (very good) to ``"H"`` (very poor).
    length_m : float
        Profile length (m), at least 4 spacings.
    spacing_m : float
        Sample spacing (m); the band is cut at 0.9 of the Nyquist wavenumber.
    seed : int, optional
        Seed of the phases; the same seed gives the same profile.
    band : (low, high)
        Spatial-frequency band (cycles/m), default :data:`ISO8608_BAND`.
    """
    gd0 = iso8608_gd(road_class)
    length = _positive("length_m", length_m, "m")
    spacing = _positive("spacing_m", spacing_m, "m")
    lo, hi = _check_band(band)
    n = round(length / spacing)
    if n < 4:
        raise InputError(f"length_m {length:g} m is shorter than 4 spacings of {spacing:g} m")
    dn = 1.0 / (n * spacing)
    freq = np.arange(n // 2 + 1) * dn
    inside = (freq >= lo) & (freq <= min(hi, 0.9 / (2.0 * spacing)))
    if not inside.any():
        raise InputError(
            f"no harmonic of a {n * spacing:g} m profile at {spacing:g} m spacing lies in the "
            f"band {lo:g}-{hi:g} cycles/m"
        )
    gd = np.zeros_like(freq)
    gd[inside] = gd0 * (freq[inside] / N0_CYCLES_PER_M) ** -2
    amplitude = np.sqrt(2.0 * gd * dn)
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0.0, 2.0 * np.pi, freq.size)
    # irfft of (n/2) A e^{j phi} is sum A cos(2 pi n_i s + phi)
    z = np.fft.irfft(0.5 * n * amplitude * np.exp(1j * phase), n=n)
    key = str(road_class).strip().upper()
    meta = {
        "source": f"iso8608:{key}",
        "road_class": key,
        "seed": seed,
        "gd_n0_m3": gd0,
        "band_cycles_per_m": [float(freq[inside][0]), float(freq[inside][-1])],
        "rms_m": float(math.sqrt(np.sum(gd * dn))),
    }
    return make_profile(z, spacing, metadata=meta)
