"""Sample rates that survive being written as an interval and read back."""

from __future__ import annotations

import math

__all__ = ["interval_text", "snap_rate"]


def interval_text(rate: float) -> str:
    """Text of the sample interval ``1 / rate`` that reads back as ``rate``:
    ``1 / (1 / r)`` misses ``r`` by an ulp for about one rate in seven, so the
    neighbours of the nearest interval are tried too. A few rates have no
    exact reciprocal at all; callers check and keep the rate otherwise."""
    dt = 1.0 / rate
    candidates = [dt]
    for direction in (math.inf, 0.0):
        c = dt
        for _ in range(4):
            c = math.nextafter(c, direction)
            candidates.append(c)
    for c in candidates:
        if 1.0 / c == rate:
            return repr(c)
    return repr(dt)


def snap_rate(rate: float) -> float:
    """``rate`` (Hz or samples/m) read back from a printed interval, snapped to
    a micro-unit when that is within rounding (``1/3.90625E-003`` is 256)."""
    snapped = round(rate, 6)
    return snapped if abs(snapped - rate) <= 1e-12 * rate else rate
