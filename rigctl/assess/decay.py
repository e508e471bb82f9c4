"""Frequency and damping of a free decay, two ways.

**The Annex's method** (EU Directive 96/53/EC Annex II, the "equivalent to
air suspension" test): the frequency from the time of all observable cycles
(here: the zero crossings of the decay about its rest position, interpolated,
``f = (crossings - 1) / 2 / (t_last - t_first)``), and the damping from
successive peaks in the same direction, ``D = ln(A1/A2) / 2 pi``, averaged
over every such pair of the observable peaks. That formula is the
logarithmic decrement over ``2 pi``; the exact damping ratio of a viscous
oscillator with that decrement is ``zeta = delta / sqrt(4 pi^2 + delta^2)``
(``delta = ln(A1/A2)``): the formula reads 0.204 where ``zeta`` is 0.200,
and both are reported. The peaks are the extrema between successive
crossings, refined by a parabola through the three samples about each.
"Observable" is from the first full peak of the decay down to peaks of
``min_fraction`` of it (5 % by default) or the noise (five times the
standard deviation of the fit's residual), whichever is larger.

**A fit** of damped oscillations to the same stretch of decay,
``x(t) = c + sum_m exp(-sigma_m t) (a_m cos w_m t + b_m sin w_m t)``, by
variable projection (the amplitudes and offset by linear least squares
inside a nonlinear least-squares search for ``sigma_m, w_m``), started from
a matrix-pencil estimate. Two modes by default: a pitch-plane trailer on
two posts has a bounce and a pitch mode close together, both seen by the
suspension above each axle; the mode with the largest amplitude is the one
reported, ``f = w / 2 pi`` (the damped frequency, what cycle timing measures)
and ``zeta = sigma / sqrt(sigma^2 + w^2)``.

**Friction** (VSB 11: friction at most half of the total damping): Coulomb
friction takes a constant amplitude per cycle, viscous damping a constant
fraction. The same-direction peaks are fitted with ``A_(k+1) = r A_k - b``
(least squares) and the friction share is the part ``b`` of the amplitude
lost over the observable cycles, ``sum b / sum (A_k - A_(k+1))``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigctl.errors import InputError

__all__ = [
    "AnnexEstimate",
    "DecayAnalysis",
    "FitEstimate",
    "analyse_decay",
    "annex_damping",
    "exact_damping",
]


def annex_damping(delta: float) -> float:
    """The Annex's damping ``ln(A1/A2) / 2 pi`` of a logarithmic decrement ``delta``."""
    return float(delta) / (2.0 * math.pi)


def exact_damping(delta: float) -> float:
    """The damping ratio of a viscous oscillator of logarithmic decrement ``delta``."""
    return float(delta) / math.sqrt(4.0 * math.pi**2 + float(delta) ** 2)


@dataclass(frozen=True)
class AnnexEstimate:
    """The Annex's method on one decay.

    Attributes
    ----------
    frequency_hz : float
    damping_annex : float
        Mean of ``ln(A_k / A_(k+1)) / 2 pi`` over the same-direction pairs.
    damping_ratio : float
        The exact ratio of the mean decrement.
    decrements : list of float
        ``ln(A_k / A_(k+1))`` of each pair.
    peak_index : list of int
        Samples of the peaks used.
    peak_amplitude : list of float
        Their amplitudes about the rest position (signed).
    crossing_times_s : list of float
        The crossings that time the cycles (s from the decay's start).
    cycles : float
        Cycles timed.
    friction_fraction : float
        Share of the amplitude loss taken by a constant loss per cycle (see the module notes).
    friction_loss : float
        That constant loss per cycle, ``b`` (the signal's unit): for a Coulomb
        friction ``F`` on a spring ``k``, ``(1 + q)^2 F / k`` with ``q`` the
        viscous amplitude ratio of a half cycle (``4 F / k`` without viscous damping).
    """

    frequency_hz: float
    damping_annex: float
    damping_ratio: float
    decrements: list[float]
    peak_index: list[int]
    peak_amplitude: list[float]
    crossing_times_s: list[float]
    cycles: float
    friction_fraction: float
    friction_loss: float = float("nan")


@dataclass(frozen=True)
class FitEstimate:
    """Damped oscillations fitted to one decay (the dominant mode first)."""

    frequency_hz: float
    damping_ratio: float
    modes: list[dict[str, float]]
    offset: float
    rms_residual: float


@dataclass(frozen=True)
class DecayAnalysis:
    """Both estimates of one decay, with the signal and the fit (for plots)."""

    annex: AnnexEstimate
    fit: FitEstimate
    sample_rate: float
    signal: np.ndarray = field(repr=False)
    fitted: np.ndarray = field(repr=False)
    window: tuple[int, int] = (0, 0)

    def to_dict(self) -> dict[str, Any]:
        a, f = self.annex, self.fit
        return {
            "frequency_hz": a.frequency_hz, "damping_ratio": a.damping_ratio,
            "damping_annex": a.damping_annex, "cycles": a.cycles,
            "peaks": len(a.peak_index), "friction_fraction": a.friction_fraction,
            "fit": {"frequency_hz": f.frequency_hz, "damping_ratio": f.damping_ratio,
                    "modes": f.modes, "rms_residual": f.rms_residual},
        }  # fmt: skip


# ------------------------------------------------------------------ helpers


def _crossings(y: np.ndarray, hyst: float = 0.0) -> np.ndarray:
    """Interpolated (fractional-sample) zero crossings of ``y``; with
    ``hyst > 0`` only those where ``y`` goes from beyond ``-hyst`` to beyond
    ``+hyst`` or back (noise about zero makes no crossing)."""
    big = np.flatnonzero(np.abs(y) > hyst)
    if big.size < 2:
        return np.zeros(0)
    st = np.signbit(y[big])
    out = []
    for k in np.flatnonzero(st[1:] != st[:-1]):
        i, j = big[k], big[k + 1]
        seg = y[i : j + 1]
        s = np.signbit(seg)
        m = int(np.flatnonzero(s[1:] != s[:-1])[0])
        out.append(i + m + seg[m] / (seg[m] - seg[m + 1]))
    return np.asarray(out)


def _peaks_between(y: np.ndarray, cross: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The extremum between each pair of crossings: sample, amplitude (parabolic refinement)."""
    idx, amp = [], []
    for c0, c1 in itertools.pairwise(cross):
        lo, hi = math.ceil(c0), math.floor(c1) + 1
        if hi - lo < 1:
            continue
        seg = y[lo:hi]
        k = lo + int(np.argmax(np.abs(seg)))
        a = y[k]
        if 0 < k < y.size - 1:
            ym, yp = y[k - 1], y[k + 1]
            den = ym - 2 * a + yp
            if den != 0:
                p = 0.5 * (ym - yp) / den
                if abs(p) <= 1:
                    a = a - 0.25 * (ym - yp) * p
        idx.append(k)
        amp.append(float(a))
    return np.asarray(idx, dtype=int), np.asarray(amp)


def _lowpass(y: np.ndarray, fs: float, fc: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    if not 0 < fc < fs / 2:
        raise InputError(f"lowpass_hz must be in (0, {fs / 2:g}) Hz, got {fc}")
    sos = butter(4, fc, fs=fs, output="sos")
    return sosfiltfilt(sos, y, padlen=min(y.size - 1, round(3 * fs / fc)))


def _pencil_poles(y: np.ndarray, fs: float, order: int) -> np.ndarray:
    """Continuous poles (1/s) of ``y`` by the matrix-pencil method."""
    n = y.size
    L = max(order + 1, n // 3)
    rows = np.lib.stride_tricks.sliding_window_view(y, L + 1)
    _, _, vh = np.linalg.svd(rows, full_matrices=False)
    v = vh[:order].conj().T
    z = np.linalg.eigvals(np.linalg.pinv(v[:-1]) @ v[1:])
    z = z[np.abs(z) > 1e-12]
    return np.log(z) * fs


def _basis(t: np.ndarray, theta: np.ndarray) -> np.ndarray:
    cols = [np.ones_like(t)]
    for sigma, w in theta.reshape(-1, 2):
        e = np.exp(-sigma * t)
        cols += [e * np.cos(w * t), e * np.sin(w * t)]
    return np.column_stack(cols)


def _fit(
    y: np.ndarray, fs: float, theta0: np.ndarray, f_guess: float
) -> tuple[np.ndarray, np.ndarray]:
    from scipy.optimize import least_squares

    t = np.arange(y.size) / fs
    scale = max(float(np.std(y)), 1e-300)

    def residual(theta: np.ndarray) -> np.ndarray:
        phi = _basis(t, theta)
        coef, *_ = np.linalg.lstsq(phi, y, rcond=None)
        return (phi @ coef - y) / scale

    # modes within a factor 3 of the cycle-timed frequency: a slow drift of the
    # rest position (damper asymmetry jacks the body) is not an oscillation
    w = 2 * np.pi * f_guess
    lo = np.tile([-0.05 * w, w / 3.0], theta0.size // 2)
    hi = np.tile([3.0 * w, min(3.0 * w, 0.9 * np.pi * fs)], theta0.size // 2)
    sol = least_squares(
        residual,
        np.clip(theta0, lo + 1e-9, hi - 1e-9),
        bounds=(lo, hi),
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
    )
    phi = _basis(t, sol.x)
    coef, *_ = np.linalg.lstsq(phi, y, rcond=None)
    return sol.x, coef


def _friction_fraction(amp: np.ndarray) -> tuple[float, float]:
    """(friction share of the amplitude lost, constant loss per cycle ``b``)."""
    a = np.abs(amp)
    pairs = [(a[k], a[k + 2]) for k in range(a.size - 2)]
    if len(pairs) < 2:
        return float("nan"), float("nan")
    x = np.array([p[0] for p in pairs])
    y = np.array([p[1] for p in pairs])
    # A_(k+1) = r A_k - b over the same-direction pairs (each direction alike)
    m = np.column_stack([x, -np.ones_like(x)])
    (_r, b), *_ = np.linalg.lstsq(m, y, rcond=None)
    lost = float(np.sum(x - y))
    if lost <= 0:
        return float("nan"), float(b)
    return float(min(max(b * len(pairs) / lost, 0.0), 1.0)), float(b)


# ------------------------------------------------------------------ analysis


def analyse_decay(
    x: np.ndarray,
    fs: float,
    *,
    modes: int = 2,
    min_fraction: float = 0.05,
    skip_s: float = 0.0,
    lowpass_hz: float = 10.0,
) -> DecayAnalysis:
    """Frequency and damping of a free decay ``x`` (any unit) sampled at ``fs`` Hz.

    Parameters
    ----------
    x : array_like
        The decay from the release (posts at rest) on; it should end near rest.
    modes : int
        Damped oscillations in the fit (1-3).
    min_fraction : float
        Smallest peak used, as a fraction of the first one (0-1).
    skip_s : float
        Time at the start left out (s): the landing, before the oscillation is free.
    lowpass_hz : float
        Corner (Hz) of the zero-phase low-pass the Annex's peaks and crossings are
        found on (the fit sees the signal itself): above the body modes (<= 4 Hz).

    Raises
    ------
    InputError
        A decay too short for two peaks in the same direction, a flat or
        non-finite signal, a bad parameter.
    """
    y = np.asarray(x, dtype=float)
    if y.ndim != 1 or not np.isfinite(y).all():
        raise InputError("a decay must be one finite channel")
    if not 1 <= modes <= 3:
        raise InputError(f"modes must be 1-3, got {modes}")
    if not 0 < min_fraction < 1:
        raise InputError(f"min_fraction must be in (0, 1), got {min_fraction}")
    start = round(skip_s * fs)
    y = y[start:]
    if y.size < 10 or np.ptp(y) == 0:
        raise InputError(
            f"the decay has {y.size} samples and a range of "
            f"{np.ptp(y) if y.size else 0:g}: nothing oscillates"
        )
    # rest position: the last quarter's median (a decay ends near rest), refined by the fit
    rest = float(np.median(y[-max(1, y.size // 4) :]))
    # peaks and crossings on a zero-phase low-passed copy, with a hysteresis of
    # three times the noise left in it: sensor noise makes neither
    ys = _lowpass(y, fs, lowpass_hz)
    noise = float(np.std(np.diff(y - ys)) / math.sqrt(2.0)) * math.sqrt(
        min(1.0, 2.0 * lowpass_hz / fs)
    )

    def extrema(offset: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = ys - offset
        cross = _crossings(d, 3.0 * noise)
        idx, amp = _peaks_between(d, cross)
        return cross, idx, amp

    cross, idx, amp = extrema(rest)
    if idx.size < 3:
        raise InputError(
            f"the decay is too short: {idx.size} peaks between crossings of its rest position; "
            f"two peaks in the same direction (three half-cycles) are needed"
        )
    first = 0
    # the first full peak: the largest of the first two (the landing may give a small one)
    if idx.size > 3 and abs(amp[1]) > abs(amp[0]):
        first = 1
    a1 = abs(amp[first])
    # first pass with the fraction only; the noise floor follows from the fit
    last = first
    while last + 1 < amp.size and abs(amp[last + 1]) >= min_fraction * a1:
        last += 1
    w0, w1 = (
        max(0, idx[first] - 1),
        min(y.size, math.ceil(cross[last + 1]) if last + 1 < cross.size else y.size),
    )
    seg = y[w0:w1]
    if idx[first : last + 1].size < 3:
        raise InputError(
            f"the decay is too short: {last + 1 - first} observable peaks (above "
            f"{100 * min_fraction:g} % of the first); two in the same direction are needed"
        )
    # the fit, from a matrix pencil started on a signal decimated to ~40 samples a cycle
    f_guess = (
        np.count_nonzero((cross > idx[first]) & (cross < idx[last]))
        / 2
        / max((idx[last] - idx[first]) / fs, 1e-9)
    )
    step = max(1, int(fs / (40.0 * max(f_guess, 0.1))))
    poles = _pencil_poles(seg[::step] - np.mean(seg[::step]), fs / step, 2 * modes + 1)
    osc = sorted(
        (p for p in poles if p.imag > 2 * np.pi * 0.05 and p.imag < np.pi * fs / step),
        key=lambda p: abs(p.imag - 2 * np.pi * f_guess),
    )
    theta0 = []
    for p in osc[:modes]:
        theta0 += [max(-p.real, 1e-3), p.imag]
    while len(theta0) < 2 * modes:  # pad with modes near the cycle-timed one
        theta0 += [0.05 * 2 * np.pi * f_guess, 2 * np.pi * f_guess * (1 + 0.2 * len(theta0))]
    # the fit on every step-th sample (~40 a cycle): the same answer, unbiased
    # by white noise, at a fraction of the cost
    theta, _ = _fit(seg[::step], fs / step, np.asarray(theta0), f_guess)
    t = np.arange(seg.size) / fs
    phi = _basis(t, theta)
    coef, *_ = np.linalg.lstsq(phi, seg, rcond=None)
    fitted_seg = phi @ coef
    resid = float(np.std(seg - fitted_seg))
    found = []
    for m, (sigma, w) in enumerate(theta.reshape(-1, 2)):
        amp_m = float(np.hypot(coef[1 + 2 * m], coef[2 + 2 * m]))
        found.append(
            {
                "frequency_hz": float(w / (2 * np.pi)),
                "damping_ratio": float(sigma / math.hypot(sigma, w)),
                "amplitude": amp_m,
            }
        )
    # the reported mode: the largest near the cycle-timed frequency (within 30 %)
    found.sort(key=lambda d: (abs(d["frequency_hz"] / f_guess - 1) > 0.3, -d["amplitude"]))
    offset = float(coef[0])
    # the Annex's method about the fit's rest position, down to the noise too
    cross, idx, amp = extrema(offset)
    first = 1 if idx.size > 3 and abs(amp[1]) > abs(amp[0]) else 0
    if idx.size < 3:
        raise InputError("the decay is too short: fewer than two peaks in the same direction")
    a1 = abs(amp[first])
    floor = max(min_fraction * a1, 5.0 * resid)
    last = first
    while last + 1 < amp.size and abs(amp[last + 1]) >= floor:
        last += 1
    used = np.arange(first, last + 1)
    if used.size < 3:
        raise InputError(
            f"the decay is too short: {used.size} observable peaks (above {floor:.3g}, "
            f"{100 * floor / a1:.0f} % of the first); two in the same direction are needed"
        )
    pk_amp = amp[used]
    dec = [math.log(abs(pk_amp[k]) / abs(pk_amp[k + 2])) for k in range(pk_amp.size - 2)]
    # the cycles: from the crossing before the first peak used to the one after the last
    before, after = cross[cross < idx[used[0]]], cross[cross > idx[used[-1]]]
    lo_c = before[-1] if before.size else -np.inf
    hi_c = after[0] if after.size else np.inf
    c_used = cross[(cross >= lo_c) & (cross <= hi_c)]
    if c_used.size < 2:
        raise InputError("the decay is too short: fewer than two crossings to time a cycle")
    half_cycles = c_used.size - 1
    freq = half_cycles / 2.0 / ((c_used[-1] - c_used[0]) / fs)
    mean_dec = float(np.mean(dec))
    fric = _friction_fraction(pk_amp)
    annex = AnnexEstimate(
        frequency_hz=float(freq),
        damping_annex=float(np.mean([annex_damping(d) for d in dec])),
        damping_ratio=exact_damping(mean_dec),
        decrements=[float(d) for d in dec],
        peak_index=[int(start + i) for i in idx[used]],
        peak_amplitude=[float(a) for a in pk_amp],
        crossing_times_s=[float((start + c) / fs) for c in c_used],
        cycles=half_cycles / 2.0,
        friction_fraction=fric[0], friction_loss=fric[1],
    )  # fmt: skip
    fit = FitEstimate(found[0]["frequency_hz"], found[0]["damping_ratio"], found, offset, resid)
    full = np.full(np.asarray(x).size, np.nan)
    full[start + w0 : start + w1] = fitted_seg
    return DecayAnalysis(
        annex,
        fit,
        float(fs),
        np.asarray(x, dtype=float) - offset,
        full - offset,
        (start + w0, start + w1),
    )
