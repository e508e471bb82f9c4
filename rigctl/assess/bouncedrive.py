"""The drive of the bounce test on a two-post rig: raise both posts slowly,
drop them as fast as the limits allow, rest while the free decay is
recorded; repeated.

The road versions of the test drive the axle group off an 80 mm step at
5 km/h, or lift the chassis and drop it. On the rig the posts do the same
to the tyres: a drop of 80 mm (or as far as the stroke allows) in the
minimum time within each actuator's velocity and acceleration limits, so
that the posts fall away faster than the axles can follow (the limit is
above g on any servohydraulic post) and the tyres leave them, as they leave
an 80 mm step; then the posts stand still and the sprung mass oscillates
freely about its static position.

The profile of the drop is the minimum-time one with bounded velocity and
acceleration: constant acceleration at the limit, a coast at the velocity
limit if the distance allows it, constant deceleration, built on the
sample grid so that the pre-flight's first and second differences stay
within the limits (:func:`rigctl.runtime.preflight.limit_violation`). The
raise is a minimum-jerk move (zero velocity and acceleration at both ends).
The drive starts and ends at rest, as the pre-flight requires.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rigctl.errors import InputError
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from rigctl.config import RigConfig

__all__ = ["BounceDrive", "bounce_drive", "minimum_time_move"]

#: The height of the Annex's step (m).
ANNEX_DROP_M = 0.080
# Keep the drop this far inside the stroke (m): the end stops are beyond it.
_STROKE_MARGIN = 0.02


@dataclass(frozen=True)
class BounceDrive:
    """A bounce-test drive and where its drops are.

    Attributes
    ----------
    drive : TimeHistory
        Setpoints of every actuator (m).
    release_rows : list of int
        Per repeat, the drive sample where the drop starts.
    rest_rows : list of int
        Per repeat, the first sample with the posts at rest after the drop.
    end_rows : list of int
        Per repeat, the last sample of the rest that follows (exclusive).
    drop_m : float
        The height dropped (m).
    drop_s : float
        Duration of one drop (s).
    top_m, bottom_m : numpy.ndarray
        Each actuator's position before and after the drop (m).
    """

    drive: TimeHistory
    release_rows: list[int]
    rest_rows: list[int]
    end_rows: list[int]
    drop_m: float
    drop_s: float
    top_m: np.ndarray
    bottom_m: np.ndarray


def minimum_time_move(
    distance_m: float, velocity_m_s: float, acceleration_m_s2: float, fs: float
) -> np.ndarray:
    """Positions (m) of the fastest move of ``distance_m`` from rest to rest
    whose first and second differences on the sample grid stay within the
    velocity and acceleration limits.

    Returns
    -------
    numpy.ndarray
        ``x[0] = 0`` to ``x[-1] = distance_m``, the last two samples equal
        (at rest) and so the first two.
    """
    d = abs(float(distance_m))
    if d == 0:
        return np.zeros(2)
    h = 1.0 / fs
    # the peak velocity: the limit, or lower when the move is too short to reach it
    v = min(velocity_m_s, math.sqrt(d * acceleration_m_s2))
    n_acc = max(1, math.ceil(v / (acceleration_m_s2 * h) - 1e-9))
    up = np.arange(1, n_acc + 1) * (v / n_acc)  # velocity steps of at most a*h
    ramps = 2.0 * up[:-1].sum() * h + v * h  # distance of the ramps up and down
    n_coast = max(0, math.ceil((d - ramps) / (v * h) - 1e-9))
    vel = np.concatenate([up, np.full(n_coast, v), up[-2::-1]])
    # scale down (never up) so the sum is the distance exactly
    vel *= d / (vel.sum() * h)
    x = np.concatenate([[0.0, 0.0], np.cumsum(vel) * h, [d]])
    x[-1] = x[-2] = d
    return np.sign(distance_m) * x


def _min_jerk(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    u = np.linspace(0.0, 1.0, n)
    s = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    out = a[None, :] + s[:, None] * (b - a)[None, :]
    out[-1] = b
    return out


def bounce_drive(
    rig: RigConfig,
    *,
    repeats: int = 3,
    drop_m: float = ANNEX_DROP_M,
    raise_s: float = 4.0,
    hold_s: float = 3.0,
    settle_s: float = 10.0,
    limit_fraction: float = 1.0,
) -> BounceDrive:
    """The bounce-test drive for ``rig``: every actuator together.

    Parameters
    ----------
    repeats : int
        Drops (1-20).
    drop_m : float
        Height to drop (m); less when the stroke is shorter (every actuator
        drops the same height, the smallest that all allow).
    raise_s : float
        Duration of the slow raise (s); longer if the ramp limits need it.
    hold_s : float
        Rest on the raised posts before the drop (s): what the raise excites dies out.
    settle_s : float
        Rest after each drop (s): the free decay recorded, and the settling
        time before the next raise.
    limit_fraction : float
        Fraction of the velocity and acceleration limits the drop uses (0-1].

    Raises
    ------
    InputError
        A bad parameter, or a stroke too short to drop anything.
    """
    if not 1 <= repeats <= 20:
        raise InputError(f"repeats must be 1-20, got {repeats}")
    for name, v, lo, hi in (
        ("drop_m", drop_m, 1e-3, 1.0),
        ("raise_s", raise_s, 0.1, 600.0),
        ("hold_s", hold_s, 0.0, 600.0),
        ("settle_s", settle_s, 1.0, 600.0),
        ("limit_fraction", limit_fraction, 1e-3, 1.0),
    ):
        if not (lo <= v <= hi):
            raise InputError(f"{name} must be in [{lo:g}, {hi:g}], got {v}")
    fs = float(rig.sample_rate_hz)
    acts = rig.actuators
    usable = min(2.0 * (a.stroke_m - _STROKE_MARGIN * a.stroke_m) for a in acts)
    h = min(drop_m, usable)
    if h < 1e-3:
        raise InputError(
            f"the actuators' stroke allows a drop of {h * 1e3:.2f} mm; at least 1 mm is needed"
        )
    home = np.array([a.home_m for a in acts])
    half = np.array([a.stroke_m * (1 - _STROKE_MARGIN) for a in acts])
    top = home + np.minimum(h, half)
    bottom = top - h
    # the drop: every actuator on the profile of the slowest
    moves = [
        minimum_time_move(
            -h, limit_fraction * a.velocity_m_s, limit_fraction * a.acceleration_m_s2, fs
        )
        for a in acts
    ]
    n_drop = max(m.size for m in moves)
    drop = np.column_stack([np.pad(m, (0, n_drop - m.size), mode="edge") for m in moves])
    n_raise = max(2, math.ceil(raise_s * fs) + 1)
    for a, lo_, hi_ in zip(acts, bottom, top, strict=True):
        # a slow raise: within the ramp's own velocity fraction and the acceleration limit
        need = max(
            1.875 * (hi_ - lo_) / (rig.safety.ramp_velocity_fraction * a.velocity_m_s),
            math.sqrt(10.0 / math.sqrt(3.0) * (hi_ - lo_) / a.acceleration_m_s2),
        )
        n_raise = max(n_raise, math.ceil(need * fs) + 1)
    lead = np.repeat(home[None, :], max(2, round(0.5 * fs)), axis=0)
    parts = [lead]
    if not np.allclose(bottom, home):
        parts.append(_min_jerk(home, bottom, n_raise))
    release, rest, end = [], [], []
    n_hold, n_settle = max(2, round(hold_s * fs)), round(settle_s * fs)
    for _ in range(repeats):
        parts.append(_min_jerk(bottom, top, n_raise))
        parts.append(np.repeat(top[None, :], n_hold, axis=0))
        start = sum(p.shape[0] for p in parts)
        parts.append(top[None, :] + drop)
        release.append(start)
        rest.append(start + n_drop)
        parts.append(np.repeat(bottom[None, :], n_settle, axis=0))
        end.append(start + n_drop + n_settle)
    setpoints = np.concatenate(parts)
    drive = TimeHistory(
        fs,
        rig.drive_channels,
        setpoints,
        {"source": "rigctl test bounce", "drop_m": h, "repeats": repeats},
    )
    return BounceDrive(drive, release, rest, end, float(h), n_drop / fs, top, bottom)
