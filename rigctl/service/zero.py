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
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import SafetyError

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.service.runner import Runner

__all__ = ["ZERO_KINDS", "measure_rest"]

#: The channel kinds that are zeroed.
ZERO_KINDS = ("lvdt", "load")


def measure_rest(rig: RigConfig, runner: Runner, frames: int) -> dict[str, Any]:
    """Read ``frames`` supervised hold cycles (``service.hold_period_s`` apart,
    wherever the runner holds the rig) and summarise the zeroed channels.

    Parameters
    ----------
    rig : RigConfig
    runner : Runner
        Its hold armed; every frame is checked by the hold's supervisor.
    frames : int
        Frames to average (>= 2).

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
    idx = [i for i, c in enumerate(rig.channels) if c.kind in ZERO_KINDS]
    try:
        rows = np.asarray(runner.rest_rows(int(frames)))[:, idx]
    except SafetyError as exc:
        raise SafetyError(f"zero stopped: {exc}") from None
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
