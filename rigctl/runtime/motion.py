"""Velocity and acceleration of the actuators estimated from their measured
positions: what the supervisor's velocity and acceleration trips check
(:class:`rigctl.runtime.safety.Supervisor`).

Why a filter. A first difference of the measured position multiplies white
position noise of RMS ``sigma`` by ``sqrt(2) * fs`` (a second difference by
``sqrt(6) * fs**2``): 0.1 mm of transducer noise at 1 kHz is 0.14 m/s and
245 m/s^2 RMS, enough to trip a 1 m/s limit on a healthy drive. The
supervisor therefore checks an estimate.

The estimator. Per actuator, a critically damped alpha-beta tracking filter
on the position ``z_k`` gives the velocity, and one more pole at the same
place smooths its difference into the acceleration. With ``T = 1/fs`` and
``p = exp(-2 pi fc T)`` (``fc``: ``safety.motion_filter_hz``)::

    x_pred = x + v T            r = z_k - x_pred
    x      = x_pred + (1 - p^2) r
    v_new  = v + (1 - p)^2 / T * r
    a      = p a + (1 - p) / T * (v_new - v)        v = v_new

Its transfer functions, exactly (``D = 1 - z^-1``, the backward difference)::

    v = (1 - p)^2 / (1 - p z^-1)^2 * D z / T
    a = (1 - p)^3 / (1 - p z^-1)^3 * D^2 z / T^2

so the velocity estimate is a weighted mean of the first differences and
the acceleration one of the second differences, with weights
``(1 - p)^2 (k + 1) p^k`` and ``(1 - p)^3 (k + 1)(k + 2)/2 p^k`` that are
positive and sum to one. Hence, without noise, **the estimate never exceeds
the largest difference of the motion it sees**: the filter cannot overshoot
into a trip, a healthy motion trips only if the post itself moves faster
than the limit. It is the discrete counterpart of ``s wc^2/(s + wc)^2`` and
``s^2 wc^3/(s + wc)^3`` (``wc = 2 pi fc``).

Figures (the default ``fc = 60 Hz`` at 1 kHz; :class:`MotionFilter` computes
them for any rate and corner):

* delay at low frequency (group delay behind the true derivative):
  velocity ``2p/(1-p) + 1/2`` = 4.9 cycles, acceleration ``3p/(1-p) + 1`` =
  7.6 cycles; -3 dB at 39 Hz (velocity) and 31 Hz (acceleration), so the
  20-50 Hz motion of a servohydraulic post passes with a few ms of lag and
  the noise above is cut;
* white position noise: 114 m/s per m RMS in velocity (first difference:
  1414) and 36 700 m/s^2 per m in acceleration (second difference: 2.45e6):
  0.1 mm of noise gives 0.011 m/s and 3.7 m/s^2 RMS;
* a velocity step (a run-away from rest at ``v_r``) is followed by
  ``v_k / v_r = 1 - p^(k+1) (1 + (k+1)(1-p))`` after ``k+1`` moving cycles:
  80 % (a run-away at 1.5 x the limit against a trip at 1.2 x) in 8 cycles,
  60 % (2 x) in 5; the same step gives an acceleration estimate of up to
  ``0.103 * fs * v_r`` (after 5 cycles; 6 % after 2), so a sudden run-away
  faster than about 0.9 m/s trips the acceleration check (1.5 x 60 m/s^2)
  first, within 2 (at 1.5 m/s) to 5 cycles.

A higher corner trips sooner and passes more noise (velocity noise grows as
``fc^1.5``, acceleration noise as ``fc^2.5``); see ``tools/bench/trip_noise.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MotionFilter"]


@dataclass(frozen=True)
class MotionFilter:
    """The coefficients of the estimator for one corner frequency and rate.

    Parameters
    ----------
    corner_hz : float
        ``fc`` (Hz): all three poles at ``exp(-2 pi fc / fs)``; below the
        Nyquist frequency.
    sample_rate_hz : float
        The loop's rate ``fs`` (Hz).

    Attributes
    ----------
    pole : float
        ``p``.
    alpha, beta_fs, accel_gain : float
        ``1 - p^2``, ``(1 - p)^2 fs`` (1/s) and ``(1 - p) fs`` (1/s).
    period_s : float
        ``T = 1/fs`` (s).
    """

    corner_hz: float
    sample_rate_hz: float

    def __post_init__(self) -> None:
        if not 0 < self.corner_hz < self.sample_rate_hz / 2:
            raise ValueError(
                f"motion filter corner {self.corner_hz:g} Hz must be > 0 and below the "
                f"Nyquist frequency {self.sample_rate_hz / 2:g} Hz"
            )

    @property
    def pole(self) -> float:
        return math.exp(-2.0 * math.pi * self.corner_hz / self.sample_rate_hz)

    @property
    def period_s(self) -> float:
        return 1.0 / self.sample_rate_hz

    @property
    def alpha(self) -> float:
        return 1.0 - self.pole**2

    @property
    def beta_fs(self) -> float:
        return (1.0 - self.pole) ** 2 * self.sample_rate_hz

    @property
    def accel_gain(self) -> float:
        return (1.0 - self.pole) * self.sample_rate_hz

    def coefficients(self) -> tuple[float, float, float, float, float]:
        """``(T, alpha, beta_fs, p, accel_gain)``, the floats of the update."""
        return self.period_s, self.alpha, self.beta_fs, self.pole, self.accel_gain

    # -- properties of the estimate (documentation and tests) --------------------------

    def _weights(self, order: int) -> np.ndarray:
        """The positive weights (sum 1) of the ``order``-pole mean, long enough
        for the tail to vanish in double precision."""
        p = self.pole
        n = max(64, math.ceil(-40.0 / math.log(p))) if p > 0 else 1
        k = np.arange(n, dtype=float)
        return (1.0 - p) ** order * _binomial(k, order) * p**k

    def velocity_noise_gain(self) -> float:
        """RMS velocity estimate (m/s) per metre RMS of white position noise."""
        h = self._weights(2)
        return float(np.sqrt(np.sum(np.diff(h, prepend=0.0) ** 2)) * self.sample_rate_hz)

    def acceleration_noise_gain(self) -> float:
        """RMS acceleration estimate (m/s^2) per metre RMS of white position noise."""
        h = self._weights(3)
        g = np.diff(h, n=2, prepend=[0.0, 0.0])
        return float(np.sqrt(np.sum(g**2)) * self.sample_rate_hz**2)

    @property
    def velocity_delay_s(self) -> float:
        """Group delay of the velocity estimate at low frequency (s)."""
        p = self.pole
        return (2.0 * p / (1.0 - p) + 0.5) * self.period_s

    @property
    def acceleration_delay_s(self) -> float:
        """Group delay of the acceleration estimate at low frequency (s)."""
        p = self.pole
        return (3.0 * p / (1.0 - p) + 1.0) * self.period_s

    def velocity_step_fraction(self, cycles: int) -> float:
        """Velocity estimate / the step, ``cycles`` moving cycles after a
        velocity step from rest (1 = the first reading that moved)."""
        p = self.pole
        return 1.0 - p**cycles * (1.0 + cycles * (1.0 - p))

    def cycles_to_reach(self, fraction: float) -> int:
        """Moving cycles after a velocity step until the estimate exceeds
        ``fraction`` (< 1) of it: a run-away at ``v_r`` trips the velocity
        check after ``cycles_to_reach(trip / v_r)`` cycles."""
        if not 0 <= fraction < 1:
            raise ValueError(f"fraction must be in [0, 1), got {fraction}")
        k = 1
        while self.velocity_step_fraction(k) <= fraction:
            k += 1
        return k

    # -- the block path --------------------------------------------------------------

    def run(
        self,
        z: list[float],
        state: tuple[float, float, float],
        v_trip: float,
        a_trip: float,
    ) -> tuple[float, float, float] | None:
        """Run the estimator over one actuator's positions ``z`` (m) from
        ``state``: position, velocity and acceleration (m, m/s, m/s^2).

        Returns the state after the last reading, or None as soon as one
        estimate exceeds ``v_trip`` or ``a_trip`` in magnitude. The
        operations are those of the per-cycle update in
        :meth:`rigctl.runtime.safety.Supervisor.check`, in the same order, so the
        state is bit for bit the one ``len(z)`` cycles leave there.
        """
        t, al, bf, p, g = self.coefficients()
        x, v, a = state
        for zk in z:
            xp = x + v * t
            r = zk - xp
            x = xp + al * r
            vn = v + bf * r
            a = p * a + g * (vn - v)
            v = vn
            if not (-v_trip <= v <= v_trip and -a_trip <= a <= a_trip):
                return None
        return x, v, a


def _binomial(k: np.ndarray, order: int) -> np.ndarray:
    """``C(k + order - 1, order - 1)``: (k+1) for 2 poles, (k+1)(k+2)/2 for 3."""
    out = np.ones_like(k)
    for i in range(1, order):
        out = out * (k + i) / i
    return out
