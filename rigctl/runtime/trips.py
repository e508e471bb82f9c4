"""Why a run stopped early: the trip record the supervisor returns and the
loop, the recording and the monitor report."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

__all__ = ["TripRecord"]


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
