"""The reads at rest before motion: a few frames with the actuators held,
refused on any fault, whose means are where the ramp in starts and the
static loads the supervisor reports (:class:`rigctl.runtime.loop.DriveLoop`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from drivers.base import Status
from rigctl.errors import SafetyError

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import RigConfig
    from rigctl.runtime.clock import Clock
    from rigctl.runtime.safety import Supervisor

__all__ = ["PRE_MOTION_S", "read_at_rest"]

#: Frames read with the actuators held before motion (s): the start position
#: and the static loads are their means.
PRE_MOTION_S = 0.05


def read_at_rest(
    rig: RigConfig,
    driver: RigDriver,
    clock: Clock,
    supervisor: Supervisor,
    hold: np.ndarray,
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Read :data:`PRE_MOTION_S` of frames with the actuators held at ``hold``
    (m), one per ``clock`` cycle; refuse to move on a fault.

    Returns
    -------
    last_values : numpy.ndarray, shape (n_channels,)
        The last frame's readings.
    timestamp : float
        The last frame's driver timestamp (s).
    position : numpy.ndarray, shape (n_actuators,)
        Mean measured position of each actuator (m): where the ramp in starts.
    static : numpy.ndarray, shape (n_actuators,)
        Mean load-cell force under each actuator (N): the static load.

    Raises
    ------
    SafetyError
        The driver reports a fault, a sensor reads NaN or out of range, or an
        actuator has no valid position or stands outside its stroke (nothing
        has moved).
    """
    n = max(1, round(PRE_MOTION_S * rig.sample_rate_hz))
    values = np.zeros((n, len(driver.channels)))
    timestamp = 0.0
    for i in range(n):
        clock.wait()
        frame = driver.exchange(hold)
        if frame.status.is_fault:
            bits = (frame.status & ~Status.HELD).describe()  # HELD is normal at rest
            why = f" ({driver.fault_reason})" if driver.fault_reason else ""
            raise SafetyError(
                f"driver {driver.driver_name!r} reports {bits}{why} before motion; nothing moved"
            )
        values[i] = frame.values
        timestamp = frame.timestamp
    sup = supervisor
    bad = sup.sensor_fault(values[-1])
    if bad is not None:
        raise SafetyError(f"{bad} before motion; nothing moved")
    position = values[:, sup._pos_idx].mean(axis=0)
    for j, act in enumerate(rig.actuators):
        if not np.isfinite(position[j]):
            raise SafetyError(
                f"actuator {act.name!r}: no valid position reading on "
                f"{act.position_channel!r} before motion; nothing moved"
            )
        if abs(position[j] - act.home_m) > act.stroke_m:
            raise SafetyError(
                f"actuator {act.name!r} is at {position[j]:.6g} m, outside home "
                f"{act.home_m:g} +/- {act.stroke_m:g} m, before motion; nothing moved"
            )
    static = values[:, sup._force_idx].mean(axis=0)
    return values[-1].copy(), timestamp, position, static
