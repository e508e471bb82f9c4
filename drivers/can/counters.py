"""Rolling 8-bit counters of the rig's CAN frame streams: every feedback,
state and heartbeat frame carries one, and a gap or a step back is a
``SEQUENCE_ERROR`` (:class:`drivers.can.driver.CanDriver`)."""

from __future__ import annotations

__all__ = ["RollingCounter"]


class RollingCounter:
    """Rolling 8-bit counter check of one frame stream."""

    __slots__ = ("last", "name")

    def __init__(self, name: str) -> None:
        self.name = name
        self.last = -1

    def check(self, counter: int) -> int:
        """Frames lost since the previous one (0 in order; -1 duplicate or reordered)."""
        last, self.last = self.last, counter
        if last < 0:
            return 0
        gap = (counter - last - 1) & 0xFF
        if gap == 0:
            return 0
        # A step back of up to half the counter range is a repeat or a reorder.
        return -1 if gap >= 128 else gap
