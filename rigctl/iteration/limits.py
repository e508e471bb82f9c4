"""Drive limits enforced before each play of an iteration: clip or stop.

An updated drive may ask for more stroke, velocity or acceleration than an
actuator has. ``rigctl play`` would refuse it (:func:`rigctl.runtime.safety.validate_drive`);
iteration instead either stops (``drive_limit_action = "stop"``) or clips,
and never silently: every clip is reported with the channel, the quantity,
the peak asked for, the limit and how much of the drive was reduced.

Clipping is a smooth, local gain ``w(t) <= 1``: where a sample would exceed
``CLIP_MARGIN`` times a limit the gain needed there is taken, spread over a
short window by a running minimum and smoothed with a raised cosine no wider
than that window (so it still stays below what was needed), and the drive is
multiplied by it. A hard clip of the displacement would put steps into the
velocity; the smooth gain changes velocity and acceleration by no more than
its own slow slope. A few passes make the result fit all three limits.
A velocity or acceleration excess is taken out of the drive's content above
16 Hz, or, when that is not enough, above 8 and then 4 Hz (:data:`SPLITS_HZ`):
scaling the whole drive for a high-frequency acceleration peak would throw
away the body motion that carries most of the target, and on the default rig
the acceleration peaks of an LVDT drive come from its 16-25 Hz content
(80 of 91 m/s^2 on the shipped target) that the target hardly needs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.ndimage import minimum_filter1d

from rigctl.errors import IterationError

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.signals import TimeHistory

__all__ = ["CLIP_MARGIN", "SPLITS_HZ", "ClipReport", "drive_peaks", "enforce_drive_limits"]

#: Fraction of each limit a clipped drive is brought to.
CLIP_MARGIN = 0.97
#: Velocity and acceleration excesses are taken out of the content above
#: these frequencies (Hz), highest first: they come from the fast part of a
#: drive, and its highest part (above the wheel hop, where an LVDT target
#: has little content but the inverse FRF a large gain) is the cheapest to
#: lose. The next, lower, split is used only when the content above a split
#: cannot be reduced enough.
SPLITS_HZ = (16.0, 8.0, 4.0)
#: The lowest split (Hz).
SPLIT_HZ = SPLITS_HZ[-1]
#: Width of the local gain's window (s).
CLIP_WINDOW_S = 0.25
_PASSES = 12


@dataclass(frozen=True)
class ClipReport:
    """One channel clipped before play.

    Attributes
    ----------
    channel : str
    quantity : {"displacement", "velocity", "acceleration"}
        The limit exceeded most (relative to the limit).
    peak : float
        The drive's peak of that quantity before clipping (m, m/s or m/s^2).
    limit : float
    time_s : float
        Where the peak was (s).
    max_reduction_pct : float
        Largest local reduction (%) of what was reduced (``scope``).
    clipped_s : float
        Time over which it was reduced (s).
    scope : str
        What was reduced: ``"the drive"`` or its content above :data:`SPLIT_HZ`.
    """

    channel: str
    quantity: str
    peak: float
    limit: float
    time_s: float
    max_reduction_pct: float
    clipped_s: float
    scope: str = "the drive"

    def message(self) -> str:
        unit = {"displacement": "m", "velocity": "m/s", "acceleration": "m/s^2"}[self.quantity]
        return (
            f"drive channel {self.channel!r}: peak {self.quantity} {self.peak:.4g} {unit} at "
            f"t = {self.time_s:.3f} s exceeds the limit {self.limit:.4g} {unit}; clipped by up "
            f"to {self.max_reduction_pct:.1f}% over {self.clipped_s:.2f} s ({self.scope})"
        )

    def to_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "message": self.message()}


def drive_peaks(x: np.ndarray, fs: float, home: float) -> dict[str, tuple[float, int]]:
    """Peak |displacement about home|, |velocity|, |acceleration| (finite
    differences, as the pre-flight check) and the sample index of each."""
    d = np.abs(x - home)
    v = np.abs(np.diff(x)) * fs if x.size > 1 else np.zeros(1)
    a = np.abs(np.diff(x, 2)) * fs * fs if x.size > 2 else np.zeros(1)
    return {
        k: (float(s.max()), int(s.argmax()))
        for k, s in (("displacement", d), ("velocity", v), ("acceleration", a))
    }


def _ratio(x: np.ndarray, fs: float, act: Any) -> np.ndarray:
    """Per sample: the largest of |quantity| / (margin * limit) touching that sample."""
    r = np.abs(x - act.home_m) / (CLIP_MARGIN * act.stroke_m)
    if x.size > 1:
        v = np.abs(np.diff(x)) * fs / (CLIP_MARGIN * act.velocity_m_s)
        r[1:] = np.maximum(r[1:], v)
        r[:-1] = np.maximum(r[:-1], v)
    if x.size > 2:
        a = np.abs(np.diff(x, 2)) * fs * fs / (CLIP_MARGIN * act.acceleration_m_s2)
        for off in (0, 1, 2):
            r[off : off + a.size] = np.maximum(r[off : off + a.size], a)
    return r


def _local_gain(base: np.ndarray, part: np.ndarray, fs: float, act: Any, width: int) -> np.ndarray:
    """A smooth gain ``g(t) <= 1`` on ``part`` so that ``base + g * part`` fits."""
    g = np.ones_like(part)
    kernel = np.hanning(width + 2)[1:-1]
    kernel /= kernel.sum()
    for _ in range(_PASSES):
        r = _ratio(base + g * part, fs, act)
        if r.max() <= 1.0:
            break
        need = np.minimum(1.0, 1.0 / np.maximum(r, 1e-300))
        # The running minimum over twice the kernel width, then a smoothing by
        # the kernel: every sample's smoothed gain averages values at or below
        # its own need, so the drive is reduced at least as much as needed.
        spread = minimum_filter1d(need, size=2 * width + 1, mode="nearest")
        smooth = np.convolve(np.pad(spread, width, mode="edge"), kernel, mode="same")[width:-width]
        g = g * np.minimum(smooth, need)
    return g


def _split(x: np.ndarray, fs: float, split_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """``x`` as its content below and above ``split_hz`` (raised-cosine crossover
    over one octave, the two parts add up to ``x`` exactly)."""
    n = x.size
    f = np.fft.rfftfreq(n, 1 / fs)
    lo = split_hz / np.sqrt(2)
    u = np.clip(np.log2(np.maximum(f, 1e-12) / lo), 0.0, 1.0)
    w_high = 0.5 - 0.5 * np.cos(np.pi * u)
    high = np.fft.irfft(np.fft.rfft(x - x.mean()) * w_high, n=n)
    return x - high, high


def enforce_drive_limits(
    drive: TimeHistory, rig: RigConfig, action: str
) -> tuple[TimeHistory, list[ClipReport]]:
    """Make ``drive`` fit the actuator limits, or stop.

    Parameters
    ----------
    drive : TimeHistory
        One channel per actuator drive channel (m), at the rig's rate.
    rig : RigConfig
    action : {"clip", "stop"}

    Returns
    -------
    drive : TimeHistory
        Unchanged when it fits, else clipped.
    reports : list of ClipReport
        One per clipped channel (empty when nothing was clipped).

    Raises
    ------
    IterationError
        ``action="stop"`` and a limit is exceeded (the message names the
        channel, the quantity, the peak and the limit), or clipping failed.
    """
    if action not in ("clip", "stop"):
        raise IterationError(f"drive_limit_action must be 'clip' or 'stop', got {action!r}")
    fs = float(drive.sample_rate)
    x = np.array(drive.samples, dtype=float)
    reports: list[ClipReport] = []
    width = max(3, round(CLIP_WINDOW_S * fs))
    for j, name in enumerate(drive.names):
        act = rig.actuator(name)
        peaks = drive_peaks(x[:, j], fs, act.home_m)
        limits = {"displacement": act.stroke_m, "velocity": act.velocity_m_s,
                  "acceleration": act.acceleration_m_s2}  # fmt: skip
        over = {k: peaks[k][0] / limits[k] for k in limits}
        worst = max(over, key=over.__getitem__)
        if over[worst] <= 1.0:
            continue
        peak, idx = peaks[worst]
        if action == "stop":
            unit = {"displacement": "m", "velocity": "m/s", "acceleration": "m/s^2"}[worst]
            raise IterationError(
                f"drive channel {name!r} needs a peak {worst} of {peak:.4g} {unit} at t = "
                f"{drive.start_time + idx / fs:.3f} s, over the limit {limits[worst]:.4g} "
                f"{unit}; stopped (drive_limit_action = 'stop'; 'clip' would reduce it)"
            )
        col = x[:, j]
        scope = "the drive"
        if worst != "displacement":
            # Velocity and acceleration peaks come from the fast content: reduce
            # that first, locally, and leave the slow (large) motion alone.
            new = col
            g = np.ones_like(col)
            for split in SPLITS_HZ:
                low, high = _split(new, fs, split)
                g_split = _local_gain(low, high, fs, act, width)
                new = low + g_split * high
                g = g * g_split
                scope = f"its content above {split:g} Hz"
                if _ratio(new, fs, act).max() <= 1.0 / CLIP_MARGIN:
                    break
        if worst == "displacement" or _ratio(new, fs, act).max() > 1.0 / CLIP_MARGIN:
            base = np.full_like(col, act.home_m)
            src = col if worst == "displacement" else new
            g2 = _local_gain(base, src - act.home_m, fs, act, width)
            new = base + g2 * (src - act.home_m)
            g = g2 if worst == "displacement" else g * g2
            scope = "the drive"
        x[:, j] = new
        after = drive_peaks(x[:, j], fs, act.home_m)
        if any(after[k][0] > limits[k] for k in limits):
            raise IterationError(
                f"drive channel {name!r}: clipping could not bring it within the actuator limits"
            )
        reduced = g < 1 - 1e-9
        reports.append(ClipReport(
            name, worst, peak, limits[worst], drive.start_time + idx / fs,
            float(100 * (1 - g.min())), float(reduced.sum() / fs), scope,
        ))  # fmt: skip
    if not reports:
        return drive, reports
    return drive.replace(samples=x), reports
