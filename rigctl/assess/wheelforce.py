"""Dynamic wheel forces from a rig's load cells.

A post's load cell sits under the platen, so it carries the tyre force
*and* accelerates the platen: ``F_cell = F_tyre + m_p a_post`` (the
platen's weight tared with the cells). The wheel force is therefore

``F_tyre = F_cell - m_p a_post``

with ``m_p`` the actuator's ``platen_mass_kg`` from the rig configuration
and ``a_post`` from the actuator's ``accel_channel`` (an accelerometer on the
post) or, without one, the second derivative of the post's measured
position. Differentiating a measured position twice amplifies its noise by
``(2 pi f)^2``, so the position is first low-pass filtered (zero phase,
fourth-order Butterworth at ``accel_cutoff_hz``, 50 Hz by default: above the
wheel-hop band, where the inertia correction matters). The dynamic wheel
force is ``F_tyre`` less the static load, measured at rest before the
run (the frames :mod:`rigctl.runtime.loop` reads before motion).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from rigctl.errors import InputError

if TYPE_CHECKING:
    from collections.abc import Mapping

    from rigctl.config import RigConfig
    from rigctl.signals import TimeHistory

__all__ = ["DEFAULT_ACCEL_CUTOFF_HZ", "WheelForces", "post_acceleration", "wheel_forces"]

logger = logging.getLogger(__name__)

#: Corner of the low-pass filter before a position is differentiated (Hz).
DEFAULT_ACCEL_CUTOFF_HZ = 50.0


@dataclass(frozen=True)
class WheelForces:
    """Wheel forces of the posts of one run.

    Attributes
    ----------
    sample_rate : float
        Hz.
    axles : tuple of str
        Actuator names (one axle on each post), in the rig's order.
    force_n : numpy.ndarray, shape (n_samples, n_axles)
        Total wheel force (tyre on post), compression positive (N).
    static_n : numpy.ndarray, shape (n_axles,)
        Static wheel load (N).
    platen_kg : numpy.ndarray, shape (n_axles,)
        Platen mass used for the inertia correction (kg).
    accel_source : dict
        Axle -> where the post's acceleration came from (a channel name, or
        ``"position <channel>"``, or ``"none"`` when no correction was made).
    static_source : str
        ``"rest"`` (measured at rest before the run) or ``"mean"`` (the mean
        wheel force of the run: no rest measurement was recorded).
    """

    sample_rate: float
    axles: tuple[str, ...]
    force_n: np.ndarray
    static_n: np.ndarray
    platen_kg: np.ndarray
    accel_source: dict[str, str] = field(default_factory=dict)
    static_source: str = "rest"

    @property
    def dynamic_n(self) -> np.ndarray:
        """Dynamic wheel force, the total less the static load (N)."""
        return self.force_n - self.static_n

    @property
    def duration_s(self) -> float:
        return self.force_n.shape[0] / self.sample_rate


def post_acceleration(
    position_m: np.ndarray, fs: float, cutoff_hz: float = DEFAULT_ACCEL_CUTOFF_HZ
) -> np.ndarray:
    """Acceleration (m/s^2) of a post from its measured position (m).

    Zero-phase fourth-order Butterworth low-pass at ``cutoff_hz`` (capped
    at 0.4 ``fs``), then the central second difference (exact for a
    parabola).

    Raises
    ------
    InputError
        For fewer than 3 samples or a non-finite position.
    """
    from scipy.signal import butter, sosfiltfilt

    x = np.asarray(position_m, dtype=float)
    if x.shape[0] < 3:
        raise InputError(
            f"a post's acceleration needs at least 3 position samples, got {x.shape[0]}"
        )
    if not np.isfinite(x).all():
        raise InputError(
            "the post position has non-finite samples (a sensor dropout); "
            "cannot differentiate it for the platen's inertia"
        )
    fc = min(float(cutoff_hz), 0.4 * fs)
    sos = butter(4, fc, fs=fs, output="sos")
    pad = min(x.shape[0] - 1, round(3 * fs / fc) * 3)
    xf = sosfiltfilt(sos, x, axis=0, padlen=pad)
    a = np.empty_like(xf)
    a[1:-1] = (xf[2:] - 2.0 * xf[1:-1] + xf[:-2]) * fs * fs
    a[0], a[-1] = a[1], a[-2]
    return a


def wheel_forces(
    history: TimeHistory,
    rig: RigConfig,
    *,
    static_n: Mapping[str, float] | None = None,
    accel_cutoff_hz: float = DEFAULT_ACCEL_CUTOFF_HZ,
) -> WheelForces:
    """Wheel force of every post from a recording's load cells.

    Parameters
    ----------
    history : TimeHistory
        A run's measured channels (a session's response, a recording's
        ``/samples``): each actuator's ``force_channel``, and its
        ``accel_channel`` or ``position_channel`` when its platen mass is
        not zero.
    rig : RigConfig
        The rig the run was made on: channel names, platen masses.
    static_n : mapping, optional
        Actuator name -> static load measured at rest (N). Default (or an
        actuator missing): the mean corrected wheel force of the run, which
        equals the static load when the vehicle's mean posture does not
        change (noted in ``static_source``).
    accel_cutoff_hz : float
        See :func:`post_acceleration`.

    Raises
    ------
    InputError
        A missing load cell (or position/accelerometer channel), non-finite
        load-cell samples, a run shorter than 3 samples, a static load <= 0.
    """
    names = set(history.names)
    fs = float(history.sample_rate)
    if history.n_samples < 3:
        raise InputError(
            f"the recording has {history.n_samples} samples; wheel forces need at least 3"
        )
    cols, statics, platens, sources = [], [], [], {}
    static_source = "rest"
    for act in rig.actuators:
        if act.force_channel not in names:
            raise InputError(
                f"the recording has no load cell channel {act.force_channel!r} (actuator "
                f"{act.name!r}'s force_channel); its channels are {', '.join(history.names)}"
            )
        f = np.asarray(history[act.force_channel], dtype=float)
        if not np.isfinite(f).all():
            bad = int(np.count_nonzero(~np.isfinite(f)))
            raise InputError(
                f"load cell {act.force_channel!r} has {bad} non-finite samples "
                f"(a dropout or a trip); wheel forces need every sample"
            )
        mp = float(act.platen_mass_kg)
        if mp > 0:
            if act.accel_channel is not None:
                if act.accel_channel not in names:
                    raise InputError(
                        f"the recording has no channel {act.accel_channel!r} (actuator "
                        f"{act.name!r}'s accel_channel)"
                    )
                acc = np.asarray(history[act.accel_channel], dtype=float)
                sources[act.name] = act.accel_channel
            else:
                if act.position_channel not in names:
                    raise InputError(
                        f"the recording has no position channel {act.position_channel!r} for "
                        f"actuator {act.name!r}'s platen inertia ({mp:g} kg)"
                    )
                acc = post_acceleration(history[act.position_channel], fs, accel_cutoff_hz)
                sources[act.name] = f"position {act.position_channel}"
            f = f - mp * acc
        else:
            sources[act.name] = "none"
        if static_n is not None and act.name in static_n:
            st = float(static_n[act.name])
        else:
            st = float(np.mean(f))
            static_source = "mean"
        if not st > 0:
            raise InputError(
                f"actuator {act.name!r}: static wheel load {st:.6g} N; it must be "
                f"> 0 (is a vehicle on the post, and the load cell compression "
                f"positive?)"
            )
        cols.append(f)
        statics.append(st)
        platens.append(mp)
    if static_source == "mean":
        logger.info("no static loads measured at rest: using the mean wheel forces of the run")
    return WheelForces(
        fs,
        tuple(a.name for a in rig.actuators),
        np.column_stack(cols),
        np.asarray(statics),
        np.asarray(platens),
        sources,
        static_source,
    )
