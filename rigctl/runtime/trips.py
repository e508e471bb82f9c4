"""Why a run stopped early: the trip record the supervisor returns and the
loop, the recording and the monitor report; the trip levels and the records
of the supervisor's trips, each with the sentence that names the channel,
the value and the limit (:class:`rigctl.runtime.safety.Supervisor` decides
when, this module says what)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING, Any

from drivers.base import Status

if TYPE_CHECKING:
    from rigctl.config import ActuatorConfig

__all__ = [
    "ACCELERATION_TRIP_MARGIN",
    "FAULT_MASK",
    "HELD_BIT",
    "VELOCITY_TRIP_MARGIN",
    "TripRecord",
    "limit_trip",
    "motion_trip",
    "sensor_trip",
]

#: The estimated actuator velocity trips at this multiple of the velocity limit.
VELOCITY_TRIP_MARGIN = 1.2
#: The estimated actuator acceleration trips at this multiple of the acceleration limit.
ACCELERATION_TRIP_MARGIN = 1.5
#: The bits of a frame's status word that are faults (every bit but ``HELD``).
FAULT_MASK = int(~Status.HELD & 0xFFFF)
#: ``HELD``: no fault, but a trip while the supervisor expects motion.
HELD_BIT = int(Status.HELD)


@dataclass(frozen=True)
class TripRecord:
    """Why a run stopped early.

    Attributes
    ----------
    kind : str
        ``"trip"`` (a limit or fault) or ``"abort"`` (operator or remote).
    reason : str
        What happened, e.g. ``"stroke"``, ``"nan"``, ``"driver_status"``.
    message : str
        One human sentence.
    time_s : float
        Run time of the cycle that tripped (s, 0 = first cycle of the run).
    cycle : int
        Index of that cycle.
    channel, value, limit : optional
        The channel, the offending value and the limit, in the channel's unit.
    source : str
        Who asked for an abort (``"signal"``, ``"zenoh"``...); ``"supervisor"``
        for trips.
    details : dict, optional
        What the requester recorded about an abort (for a remote abort: the
        sender's claim, the authenticated identity, a parse error). The
        requester may complete the dict after the request (one ``update``
        call); :meth:`to_event` copies it as it is at that moment.
    """

    kind: str
    reason: str
    message: str
    time_s: float
    cycle: int
    channel: str | None = None
    value: float | None = None
    limit: float | None = None
    source: str = "supervisor"
    details: dict[str, Any] | None = field(default=None, compare=False)

    def to_event(self) -> dict[str, Any]:
        """The record as an event dict (``"type"`` is the kind)."""
        d = asdict(replace(self, details=None))
        d["type"] = d.pop("kind")
        if self.details is None:
            d.pop("details")
        else:
            # dict() of a dict is one C call under the GIL: a consistent copy
            # even while the requester's thread completes the dict.
            d["details"] = dict(self.details)
        return d


def limit_trip(
    reason: str,
    message: str,
    t_s: float,
    cycle: int,
    *args: Any,
) -> TripRecord:
    """The record of a supervisor trip (``kind="trip"``).

    Parameters
    ----------
    reason : str
        What tripped, e.g. ``"stroke"``.
    message : str
        One human sentence naming the channel, the value and the limit.
    t_s : float
        Run time of the cycle (s).
    cycle : int
        Index of the cycle.
    *args
        Optional, in this order: the channel, its offending value and the
        limit (channel's unit); positional to keep the call sites short.
    """
    channel, value, limit = (*args, None, None, None)[:3]
    return TripRecord(
        "trip",
        reason,
        message,
        float(t_s),
        int(cycle),
        channel,
        None if value is None else float(value),
        None if limit is None else float(limit),
    )


def motion_trip(
    actuators: Sequence[ActuatorConfig],
    ev: Sequence[float],
    ea: Sequence[float],
    velocity_trip: Sequence[float],
    accel_trip: Sequence[float],
    *,
    t_s: float,
    cycle: int,
) -> TripRecord:
    """The trip for the worst velocity estimate over its level, else the
    worst acceleration estimate (one of them is over).

    ``ev`` (m/s) and ``ea`` (m/s^2) are the estimates per actuator,
    ``velocity_trip`` and ``accel_trip`` their trip levels (the margins
    times the limits).
    """
    excess = [abs(v) - lim for v, lim in zip(ev, velocity_trip, strict=True)]
    j = excess.index(max(excess))
    if abs(ev[j]) > velocity_trip[j]:
        return limit_trip(
            "velocity",
            f"actuator {actuators[j].name!r} moves at {ev[j]:.6g} m/s "
            f"(estimated), over +/-{velocity_trip[j]:.6g} m/s "
            f"({VELOCITY_TRIP_MARGIN:g} x the limit)",
            t_s,
            cycle,
            actuators[j].position_channel,
            ev[j],
            velocity_trip[j],
        )
    excess = [abs(a) - lim for a, lim in zip(ea, accel_trip, strict=True)]
    j = excess.index(max(excess))
    return limit_trip(
        "acceleration",
        f"actuator {actuators[j].name!r} accelerates at {ea[j]:.6g} m/s^2 "
        f"(estimated), over +/-{accel_trip[j]:.6g} m/s^2 "
        f"({ACCELERATION_TRIP_MARGIN:g} x the limit)",
        t_s,
        cycle,
        actuators[j].position_channel,
        ea[j],
        accel_trip[j],
    )


def sensor_trip(
    channel_names: Sequence[str],
    ranges: Sequence[tuple[float, float]],
    vals: Sequence[float],
    t_s: float,
    cycle: int,
) -> TripRecord:
    """The trip for a NaN (first NaN channel) or else the first out-of-range
    one; ``ranges`` are the channels' ``(low, high)`` in their units."""
    for i, v in enumerate(vals):
        if math.isnan(v):
            return limit_trip(
                "nan",
                f"channel {channel_names[i]!r} reads NaN",
                t_s,
                cycle,
                channel_names[i],
                math.nan,
            )
    for i, (v, (lo, hi)) in enumerate(zip(vals, ranges, strict=True)):
        if not lo <= v <= hi:
            return limit_trip(
                "out_of_range",
                f"channel {channel_names[i]!r} reads {v:.6g}, outside its range "
                f"[{lo:.6g}, {hi:.6g}]",
                t_s,
                cycle,
                channel_names[i],
                v,
                lo if v < lo else hi,
            )
    raise AssertionError("no sensor fault in this frame")  # pragma: no cover
