"""``zero``: what the suspension and load channels read at rest.

The service's zero measures, with the rig held at rest and supervised, the
mean and the noise of every LVDT and load-cell channel over ``frames``
frames, with the statistics of :mod:`rigctl.runtime.zeroing` (the noise
about a straight-line fit, the drift between the first and last thirds and
its ratio to the noise), plus the plain standard deviation and the range.
The means are the rest readings (the static deflections and the static
axle loads); nothing is subtracted from later readings, and a drift is
reported, not refused (the iteration session's own zeroing refuses it).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import SafetyError
from rigctl.runtime.zeroing import ZEROED_KINDS, channel_rest

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.service.runner import Runner

__all__ = ["ZERO_KINDS", "measure_rest"]

#: The channel kinds that are zeroed (those of rigctl.runtime.zeroing).
ZERO_KINDS = ZEROED_KINDS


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
    fs = 1.0 / rig.service.hold_period_s
    out: dict[str, Any] = {}
    for j, i in enumerate(idx):
        ch = rig.channels[i]
        col = rows[:, j]
        good = col[np.isfinite(col)]
        stats: dict[str, Any] = dict.fromkeys(
            ("mean", "std", "noise_std", "drift", "drift_ratio", "min", "max")
        )
        if len(good) >= 3:
            # the judgement of rigctl.runtime.zeroing (noise about a line, drift
            # between the thirds); gaps of unread frames are closed up
            rest = channel_rest(ch, good, fs)
            stats.update(
                mean=rest.mean,
                std=float(good.std(ddof=1)),
                noise_std=rest.noise_std,
                drift=rest.drift,
                drift_ratio=rest.drift_ratio,
                min=float(good.min()),
                max=float(good.max()),
            )
        out[ch.name] = {
            "kind": ch.kind,
            "unit": ch.unit,
            "valid_frames": len(good),
            **{k: (v if v is None or math.isfinite(v) else None) for k, v in stats.items()},
        }
    return {"frames": int(frames), "channels": out}
