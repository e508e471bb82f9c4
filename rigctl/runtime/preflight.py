"""Pre-flight validation of drives and the minimum-jerk ramps of the safety
supervisor (re-exported by :mod:`rigctl.runtime.safety`, which documents the rules).

:func:`validate_drive` runs before the driver is activated: a drive with a
non-finite sample, a stroke, velocity (first difference) or acceleration
(second difference) over the actuator's limit, another sample rate than the
rig's, or channels that do not map one-to-one onto the rig's drive channels
is refused with :class:`~rigctl.errors.DriveLimitError` naming the channel,
the time (s), the value and the limit. :func:`ramp` is the only way the loop
moves the actuators outside a validated drive.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from rigctl.errors import DriveLimitError

if TYPE_CHECKING:
    from rigctl.config import ActuatorConfig, RigConfig
    from rigctl.signals import TimeHistory

__all__ = ["LIMIT_RTOL", "limit_violation", "ramp", "ramp_duration_s", "validate_drive"]

# Peak velocity and acceleration of the minimum-jerk profile
# s(u) = 10u^3 - 15u^4 + 6u^5 over a distance D in a time T.
_MJ_PEAK_VELOCITY = 1.875  # * D / T
_MJ_PEAK_ACCELERATION = 10.0 / math.sqrt(3.0)  # * D / T^2


# ----------------------------------------------------------------------- pre-flight


def _time_s(drive: TimeHistory, row: int) -> float:
    return drive.start_time + row / drive.sample_rate


_UNITS = {"stroke": "m", "velocity": "m/s", "acceleration": "m/s^2"}
#: Relative tolerance on the velocity and acceleration limits: a sequence
#: built to meet a limit exactly must not be refused for a rounding error.
LIMIT_RTOL = 1e-9
#: One position per actuator (m).
Positions = Sequence[float] | npt.NDArray[np.float64]


def limit_violation(
    col: np.ndarray, act: ActuatorConfig, fs: float
) -> tuple[str, int, float, float] | None:
    """The first sample of one actuator's setpoints ``col`` (m) that breaks
    a limit, or None.

    The definitions every pre-flight check shares: stroke ``|x - home| <=
    stroke_m``; velocity the first difference ``(x[i] - x[i-1]) * fs``,
    reported at sample ``i``; acceleration the second difference
    ``(x[i+1] - 2 x[i] + x[i-1]) * fs^2``, reported at sample ``i``; both
    within ``LIMIT_RTOL`` of the limit. Checked in that order, and the first
    offending sample of a check is reported (where the operator has to
    look, not the worst one).

    Returns
    -------
    (quantity, index, value, limit) or None
        ``quantity`` is ``"stroke"``, ``"velocity"`` or ``"acceleration"``;
        ``value`` the position (m), velocity (m/s) or acceleration (m/s^2).
    """
    excursion = np.abs(col - act.home_m)
    i = int(np.argmax(excursion > act.stroke_m))
    if excursion[i] > act.stroke_m:
        return "stroke", i, float(col[i]), float(act.stroke_m)
    for quantity, order, limit in (
        ("velocity", 1, act.velocity_m_s),
        ("acceleration", 2, act.acceleration_m_s2),
    ):
        if col.size <= order:
            break
        rate = np.diff(col, order) * fs**order
        over = np.abs(rate) > limit * (1 + LIMIT_RTOL)
        i = int(np.argmax(over))
        if over[i]:
            # a first difference belongs to its later sample, a second to its middle one
            return quantity, i + 1, float(rate[i]), float(limit)
    return None


def validate_drive(rig: RigConfig, drive: TimeHistory) -> np.ndarray:
    """Check a drive against the rig before anything moves.

    Parameters
    ----------
    rig : RigConfig
        The rig: sample rate (Hz), actuators with their drive channels and
        limits (stroke about ``home_m`` in m, velocity in m/s, acceleration in
        m/s^2).
    drive : TimeHistory
        One channel per actuator, named after its ``drive_channel``, in m.

    Returns
    -------
    numpy.ndarray, shape (n_samples, n_actuators)
        The setpoints (m) in the order of ``rig.actuators``, a new array.

    Raises
    ------
    DriveLimitError
        For a sample rate other than the rig's, a missing or unknown channel,
        an empty drive, a non-finite sample, or a stroke, velocity or
        acceleration limit exceeded; ``channel``, ``time_s``, ``value`` and
        ``limit`` say where.
    """
    fs = float(rig.sample_rate_hz)
    if not math.isclose(drive.sample_rate, fs, rel_tol=1e-9):
        raise DriveLimitError(
            f"drive is sampled at {drive.sample_rate:g} Hz but the rig runs at {fs:g} Hz; "
            f"resample the drive (TimeHistory.resample) or set sample_rate_hz",
            value=drive.sample_rate,
            limit=fs,
        )
    wanted = rig.drive_channels
    missing = [c for c in wanted if c not in drive]
    if missing:
        raise DriveLimitError(
            f"drive has no channel {missing[0]!r} for actuator "
            f"{rig.actuator(missing[0]).name!r}; the rig needs {', '.join(wanted)}, the drive has "
            f"{', '.join(drive.names) or '(none)'}",
            channel=missing[0],
        )
    unknown = [c for c in drive.names if c not in wanted]
    if unknown:
        raise DriveLimitError(
            f"drive channel {unknown[0]!r} drives no actuator of rig {rig.name!r} (drive "
            f"channels are {', '.join(wanted)}); remove it or map it to an actuator",
            channel=unknown[0],
        )
    if drive.n_samples == 0:
        raise DriveLimitError("drive has no samples")
    x = np.array(drive.select(wanted).samples, dtype=np.float64)
    for j, act in enumerate(rig.actuators):
        col = x[:, j]
        name = act.drive_channel
        bad = np.flatnonzero(~np.isfinite(col))
        if bad.size:
            i = int(bad[0])
            raise DriveLimitError(
                f"drive channel {name!r} has a non-finite sample ({col[i]}) at "
                f"t = {_time_s(drive, i):.6g} s",
                channel=name,
                time_s=_time_s(drive, i),
                value=float(col[i]),
            )
        found = limit_violation(col, act, fs)
        if found is None:
            continue
        quantity, i, value, limit = found
        t = _time_s(drive, i)
        if quantity == "stroke":
            raise DriveLimitError(
                f"drive channel {name!r} leaves the stroke at t = {t:.6g} s: "
                f"{value:.6g} m is {abs(value - act.home_m):.6g} m from home {act.home_m:g} m, "
                f"limit +/-{limit:g} m",
                channel=name,
                time_s=t,
                value=value,
                limit=limit,
            )
        raise DriveLimitError(
            f"drive channel {name!r} exceeds the {quantity} limit at t = {t:.6g} s: "
            f"{value:.6g} {_UNITS[quantity]}, limit +/-{limit:g} {_UNITS[quantity]}",
            channel=name,
            time_s=t,
            value=value,
            limit=limit,
        )
    return x


# ----------------------------------------------------------------------------- ramps


def ramp_duration_s(rig: RigConfig, start: Positions, end: Positions) -> float:
    """Duration (s) of the ramp from ``start`` to ``end`` (m, one per actuator):
    the shortest minimum-jerk move within ``ramp_velocity_fraction`` of every
    velocity limit and within every acceleration limit, and at least
    ``ramp_min_time_s``."""
    duration = float(rig.safety.ramp_min_time_s)
    fraction = rig.safety.ramp_velocity_fraction
    for act, a, b in zip(rig.actuators, start, end, strict=True):
        distance = abs(float(b) - float(a))
        if not math.isfinite(distance):
            raise DriveLimitError(
                f"cannot ramp actuator {act.name!r} from {a} m to {b} m", channel=act.drive_channel
            )
        duration = max(
            duration,
            _MJ_PEAK_VELOCITY * distance / (fraction * act.velocity_m_s),
            math.sqrt(_MJ_PEAK_ACCELERATION * distance / act.acceleration_m_s2),
        )
    return duration


def ramp(rig: RigConfig, start: Positions, end: Positions) -> np.ndarray:
    """A minimum-jerk move of every actuator from ``start`` to ``end`` (m).

    Returns
    -------
    numpy.ndarray, shape (n, n_actuators)
        Setpoints (m) at the rig's sample rate; row 0 is ``start``, row
        ``n - 1`` is ``end`` exactly. Velocity and acceleration are zero at
        both ends, so joining a ramp to a drive sample never makes a step; the
        peak velocity is at most ``ramp_velocity_fraction`` of each limit.
    """
    a = np.asarray(start, dtype=np.float64)
    b = np.asarray(end, dtype=np.float64)
    duration = ramp_duration_s(rig, a, b)
    n = max(2, math.ceil(duration * rig.sample_rate_hz - 1e-9) + 1)
    u = np.linspace(0.0, 1.0, n)
    s = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    out = a[None, :] + s[:, None] * (b - a)[None, :]
    out[-1] = b
    return out
