"""Road-friendliness measures of wheel forces.

Per axle, with ``F(t)`` the wheel force, ``F_s`` its static load and
``F_d = F - F_s`` the dynamic force:

- ``dlc``: dynamic load coefficient, ``std(F_d) / F_s`` (Sweatman);
- ``peak``: ``max(F) / F_s``, with the 95th and 99th percentiles of ``F / F_s``;
- ``fourth_power``: the fourth-power aggregate force ``(mean(F^4))^(1/4) / F_s``
  (the road-damage measure of the fourth-power law: 1 for a static load,
  above 1 as the force varies; a tyre off its post counts as 0 force);
- ``off_post_s``: time with the tyre off its post, ``F < liftoff_fraction x F_s``
  (the rig's ``iteration.liftoff_fraction``; at 0, ``F <= 0``);
- the force spectrum (Welch, Hann window) with its largest peak in the body band
  (0.5-4 Hz by default) and in the wheel-hop band (6-25 Hz).

Between the axles of the group (the posts), the load-sharing coefficient of
axle ``i`` of ``n``: ``LSC_i = F_i / (sum_j F_j / n)``; ``lsc_mean`` is that of
the mean forces, ``lsc_dynamic`` the standard deviation of the instantaneous
ratio over the samples where the group carries load (0 for axles that share
every load variation equally).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rigctl.assess.wheelforce import WheelForces
from rigctl.errors import InputError

__all__ = [
    "BODY_BAND_HZ",
    "WHEEL_HOP_BAND_HZ",
    "AxleMeasures",
    "ForceAssessment",
    "assess_wheel_forces",
    "axle_measures",
    "force_spectrum",
]

#: Band of the body (sprung-mass) modes (Hz).
BODY_BAND_HZ = (0.5, 4.0)
#: Band of the axle (wheel-hop) modes (Hz).
WHEEL_HOP_BAND_HZ = (6.0, 25.0)


@dataclass(frozen=True)
class AxleMeasures:
    """The measures of one axle (see the module notes); forces in N, ratios to the static load."""

    axle: str
    static_n: float
    dlc: float
    peak: float
    p95: float
    p99: float
    fourth_power: float
    off_post_s: float
    off_post_fraction: float
    body_peak_hz: float | None
    wheel_hop_peak_hz: float | None
    body_rms_n: float
    wheel_hop_rms_n: float
    lsc_mean: float | None = None
    lsc_dynamic: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class ForceAssessment:
    """All axles' measures and the force spectra."""

    axles: list[AxleMeasures]
    freq_hz: np.ndarray
    psd_n2_hz: np.ndarray
    duration_s: float
    static_source: str
    accel_source: dict[str, str]
    platen_kg: dict[str, float]
    body_band_hz: tuple[float, float]
    wheel_hop_band_hz: tuple[float, float]

    def to_dict(self) -> dict[str, Any]:
        """The ``rigctl assess --json`` measures (spectra left out)."""
        return {
            "duration_s": self.duration_s,
            "static_load_source": self.static_source,
            "platen_mass_kg": dict(self.platen_kg),
            "post_acceleration_from": dict(self.accel_source),
            "body_band_hz": list(self.body_band_hz),
            "wheel_hop_band_hz": list(self.wheel_hop_band_hz),
            "axles": {a.axle: a.to_dict() for a in self.axles},
        }


def force_spectrum(
    dynamic_n: np.ndarray, fs: float, segment_s: float = 8.0
) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD (N^2/Hz) of each column of ``dynamic_n`` (Welch, Hann,
    50 % overlap, segments of ``segment_s`` or the whole record if shorter)."""
    from scipy.signal import welch

    x = np.asarray(dynamic_n, dtype=float)
    nper = int(min(x.shape[0], round(segment_s * fs)))
    f, p = welch(x, fs=fs, window="hann", nperseg=nper, axis=0, detrend="constant")
    return f, p


def _band_peak(
    f: np.ndarray, p: np.ndarray, band: tuple[float, float]
) -> tuple[float | None, float]:
    m = (f >= band[0]) & (f <= band[1])
    if not m.any():
        return None, 0.0
    df = f[1] - f[0] if f.size > 1 else 0.0
    rms = float(np.sqrt(np.sum(p[m]) * df))
    i = int(np.argmax(p[m]))
    return float(f[m][i]), rms


def axle_measures(
    force_n: np.ndarray,
    static_n: float,
    fs: float,
    *,
    axle: str = "",
    liftoff_fraction: float = 0.05,
    freq_hz: np.ndarray | None = None,
    psd: np.ndarray | None = None,
    body_band_hz: tuple[float, float] = BODY_BAND_HZ,
    wheel_hop_band_hz: tuple[float, float] = WHEEL_HOP_BAND_HZ,
) -> AxleMeasures:
    """The measures of one axle's wheel force ``force_n`` (N) against its static load.

    Raises
    ------
    InputError
        A non-positive static load, or an empty or non-finite force.
    """
    f = np.asarray(force_n, dtype=float)
    if f.size == 0 or not np.isfinite(f).all():
        raise InputError(f"axle {axle!r}: the wheel force is empty or has non-finite samples")
    if not static_n > 0:
        raise InputError(f"axle {axle!r}: static load {static_n:.6g} N must be > 0")
    ratio = f / static_n
    dyn = f - static_n
    carried = np.clip(f, 0.0, None)  # a tyre cannot pull on its post
    off = f < liftoff_fraction * static_n if liftoff_fraction > 0 else f <= 0.0
    if freq_hz is None or psd is None:
        freq_hz, spectra = force_spectrum(dyn[:, None], fs)
        psd = spectra[:, 0]
    body_hz, body_rms = _band_peak(freq_hz, psd, body_band_hz)
    hop_hz, hop_rms = _band_peak(freq_hz, psd, wheel_hop_band_hz)
    return AxleMeasures(
        axle=axle, static_n=float(static_n),
        dlc=float(np.std(dyn) / static_n),
        peak=float(ratio.max()),
        p95=float(np.percentile(ratio, 95.0)),
        p99=float(np.percentile(ratio, 99.0)),
        fourth_power=float(np.mean(carried**4) ** 0.25 / static_n),
        off_post_s=float(np.count_nonzero(off) / fs),
        off_post_fraction=float(np.count_nonzero(off) / f.size),
        body_peak_hz=body_hz, wheel_hop_peak_hz=hop_hz,
        body_rms_n=body_rms, wheel_hop_rms_n=hop_rms,
    )  # fmt: skip


def _load_sharing(force_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and dynamic load-sharing coefficients of the columns of ``force_n``."""
    n = force_n.shape[1]
    mean = force_n.mean(axis=0)
    lsc_mean = mean / (mean.sum() / n)
    group = force_n.sum(axis=1) / n
    carried = group > 0.05 * (mean.sum() / n)  # the ratio means nothing with the group airborne
    if not carried.any():
        return lsc_mean, np.full(n, np.nan)
    inst = force_n[carried] / group[carried, None]
    return lsc_mean, inst.std(axis=0)


def assess_wheel_forces(
    forces: WheelForces,
    *,
    liftoff_fraction: float = 0.05,
    segment_s: float = 8.0,
    body_band_hz: tuple[float, float] = BODY_BAND_HZ,
    wheel_hop_band_hz: tuple[float, float] = WHEEL_HOP_BAND_HZ,
) -> ForceAssessment:
    """Every measure of every axle of ``forces``, load sharing between them."""
    fs = forces.sample_rate
    f, psd = force_spectrum(forces.dynamic_n, fs, segment_s)
    lsc_mean, lsc_dyn = (
        _load_sharing(forces.force_n)
        if len(forces.axles) > 1
        else (np.array([None]), np.array([None]))
    )
    axles = []
    for j, name in enumerate(forces.axles):
        m = axle_measures(
            forces.force_n[:, j],
            float(forces.static_n[j]),
            fs,
            axle=name,
            liftoff_fraction=liftoff_fraction,
            freq_hz=f,
            psd=psd[:, j],
            body_band_hz=body_band_hz,
            wheel_hop_band_hz=wheel_hop_band_hz,
        )
        if len(forces.axles) > 1:
            m = AxleMeasures(
                **{**m.__dict__, "lsc_mean": float(lsc_mean[j]), "lsc_dynamic": float(lsc_dyn[j])}
            )
        axles.append(m)
    return ForceAssessment(
        axles=axles,
        freq_hz=f,
        psd_n2_hz=psd,
        duration_s=forces.duration_s,
        static_source=forces.static_source,
        accel_source=dict(forces.accel_source),
        platen_kg={a: float(m) for a, m in zip(forces.axles, forces.platen_kg, strict=True)},
        body_band_hz=(body_band_hz[0], body_band_hz[1]),
        wheel_hop_band_hz=(wheel_hop_band_hz[0], wheel_hop_band_hz[1]),
    )
