"""``zero``: what the suspension and load channels read at rest.

The service's zero measures, with the rig held at rest and supervised, the
mean and the noise (standard deviation) of every LVDT and load-cell channel
over ``frames`` frames. The means are the rest readings (the static
deflections and the static axle loads); nothing is subtracted from later
readings here: a zeroing that changes the readings belongs to the zeroing
module, with which this will be unified.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import SafetyError

if TYPE_CHECKING:
    from rigctl.service.runner import RestHold

__all__ = ["ZERO_KINDS", "measure_rest"]

#: The channel kinds that are zeroed.
ZERO_KINDS = ("lvdt", "load")


def measure_rest(
    hold: RestHold, frames: int, period_s: float, sleep: Callable[[float], None] = time.sleep
) -> dict[str, Any]:
    """Step the supervised hold ``frames`` times and summarise the zeroed channels.

    Parameters
    ----------
    hold : RestHold
        Armed; every frame is checked by its supervisor.
    frames : int
        Frames to average (>= 2).
    period_s : float
        Time between frames (s).

    Returns
    -------
    dict
        ``{"frames": n, "channels": {name: {"kind", "unit", "mean", "std", "min",
        "max"}}}`` in the channel's unit; None for a channel without a finite reading.

    Raises
    ------
    SafetyError
        The hold tripped while measuring (the rig is not at rest).
    """
    rig = hold.rig
    idx = [i for i, c in enumerate(rig.channels) if c.kind in ZERO_KINDS]
    rows = np.full((int(frames), len(idx)), np.nan)
    for k in range(int(frames)):
        trip = hold.step()
        if trip is not None:
            raise SafetyError(f"zero stopped: the rig tripped at rest ({trip.message})")
        rows[k] = hold.values[idx]
        sleep(period_s)
    out: dict[str, Any] = {}
    for j, i in enumerate(idx):
        ch = rig.channels[i]
        col = rows[:, j]
        good = col[np.isfinite(col)]
        stats = (
            {
                "mean": float(good.mean()),
                "std": float(good.std(ddof=1)) if len(good) > 1 else 0.0,
                "min": float(good.min()),
                "max": float(good.max()),
            }
            if len(good)
            else {"mean": None, "std": None, "min": None, "max": None}
        )
        out[ch.name] = {
            "kind": ch.kind,
            "unit": ch.unit,
            "valid_frames": len(good),
            **{k: (v if v is None or math.isfinite(v) else None) for k, v in stats.items()},
        }
    return {"frames": int(frames), "channels": out}
