"""Velocity-limited moves of the actuators as drives: ``home`` and ``jog``.

Both are built from minimum-jerk ramps (:func:`rigctl.runtime.preflight.ramp`,
within ``safety.ramp_velocity_fraction`` of every velocity limit and within
the acceleration limits) and played like any drive by
:func:`rigctl.runtime.play.play_drive`: pre-flight, supervisor, ramp in from
where the actuators stand and ramp out to home. Used by ``rigctl jog``,
``rigctl home`` and the service's jobs of the same names.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import InputError
from rigctl.runtime.preflight import ramp
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from rigctl.config import RigConfig

__all__ = ["HOME_HOLD_S", "MAX_DWELL_S", "home_drive", "jog_drive"]

#: Length of the drive of ``home`` (s): the move is the ramp in to it.
HOME_HOLD_S = 0.1
#: Longest dwell of a jog at its target (s).
MAX_DWELL_S = 60.0


def _drive(rig: RigConfig, rows: np.ndarray, source: str) -> TimeHistory:
    chans = rig.setpoint_channels()
    return TimeHistory(rig.sample_rate_hz, chans, rows, {"source": source})


def home_drive(rig: RigConfig, *, source: str = "home") -> TimeHistory:
    """A short drive at home: playing it ramps every actuator from where it
    stands to home (the ramp in) and stops there."""
    home = np.array([a.home_m for a in rig.actuators])
    n = max(3, round(HOME_HOLD_S * rig.sample_rate_hz))
    return _drive(rig, np.tile(home, (n, 1)), source)


def jog_drive(
    rig: RigConfig, offsets_m: Mapping[str, Any], dwell_s: float, *, source: str = "jog"
) -> TimeHistory:
    """A jog: minimum-jerk moves from home to ``home + offset`` of each named
    actuator, ``dwell_s`` there, and back home (every play ends at home).

    Parameters
    ----------
    offsets_m : mapping
        Actuator name (or drive channel) -> offset from home (m); actuators
        not named stay at home.
    dwell_s : float
        Time at the target (s), 0 to :data:`MAX_DWELL_S`.
    source : str
        The drive's ``source`` metadata (what made it, for the recording).

    Raises
    ------
    InputError
        An unknown actuator, a non-numeric or non-finite offset, an offset
        beyond the stroke, an empty jog.
    """
    if not isinstance(offsets_m, Mapping) or not offsets_m:
        raise InputError("jog needs 'positions_m': {actuator: offset from home (m)}")
    names = {a.name: j for j, a in enumerate(rig.actuators)}
    names.update({a.drive_channel: j for j, a in enumerate(rig.actuators)})
    home = np.array([a.home_m for a in rig.actuators])
    target = home.copy()
    for key, value in offsets_m.items():
        if key not in names:
            raise InputError(
                f"jog: no actuator {key!r}; actuators are "
                f"{', '.join(a.name for a in rig.actuators)}"
            )
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            raise InputError(f"jog: offset of {key!r} must be a finite number (m), got {value!r}")
        act = rig.actuators[names[key]]
        if abs(value) > act.stroke_m:
            raise InputError(
                f"jog: offset {value:g} m of {act.name!r} is beyond its stroke "
                f"+/-{act.stroke_m:g} m"
            )
        target[names[key]] = act.home_m + float(value)
    if not 0.0 <= dwell_s <= MAX_DWELL_S:
        raise InputError(f"jog: dwell_s must be within [0, {MAX_DWELL_S:g}] s, got {dwell_s:g}")
    out = ramp(rig, home, target)
    hold = np.tile(target, (max(1, round(dwell_s * rig.sample_rate_hz)), 1))
    back = ramp(rig, target, home)
    return _drive(rig, np.vstack((out, hold, back)), source)
