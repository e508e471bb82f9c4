"""What a run of the drive loop returns: the response, the trip if any, and
the loop's timing statistics."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rigctl.runtime.trips import TripRecord

__all__ = ["LoopResult", "TimingStats"]


def _percentiles_us(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"p50": 0.0, "p99": 0.0, "p999": 0.0, "max": 0.0}
    p50, p99, p999 = np.percentile(x, [50.0, 99.0, 99.9]) * 1e6
    return {"p50": float(p50), "p99": float(p99), "p999": float(p999), "max": float(x.max() * 1e6)}


@dataclass(frozen=True)
class TimingStats:
    """Timing of one run.

    ``lateness_us`` and ``compute_us`` hold ``p50``, ``p99``, ``p999`` and
    ``max`` in microseconds: lateness is how long after its deadline a cycle
    started (on a hardware-timed driver's clock: how much more than one
    period after the previous cycle's start, see :class:`HardwareClock`),
    compute the time from that start to the end of the cycle's work.
    ``late_over_1ms`` counts cycles that started more than 1 ms late.
    """

    cycles: int
    overruns: int
    realtime: bool
    lateness_us: dict[str, float]
    compute_us: dict[str, float]
    late_over_1ms: int
    wall_s: float
    cpu_s: float
    scheduling: str = ""

    @classmethod
    def from_arrays(
        cls,
        lateness_s: np.ndarray,
        compute_s: np.ndarray,
        *,
        overruns: int,
        realtime: bool,
        wall_s: float,
        cpu_s: float,
        scheduling: str = "",
    ) -> TimingStats:
        return cls(
            cycles=int(lateness_s.size),
            overruns=int(overruns),
            realtime=realtime,
            lateness_us=_percentiles_us(lateness_s),
            compute_us=_percentiles_us(compute_s),
            late_over_1ms=int(np.count_nonzero(lateness_s > 1e-3)),
            wall_s=wall_s,
            cpu_s=cpu_s,
            scheduling=scheduling,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "cycles": self.cycles,
            "overruns": self.overruns,
            "realtime": self.realtime,
            "lateness_us": dict(self.lateness_us),
            "compute_us": dict(self.compute_us),
            "late_over_1ms": self.late_over_1ms,
            "wall_s": self.wall_s,
            "cpu_s": self.cpu_s,
            "scheduling": self.scheduling,
        }


@dataclass(frozen=True)
class LoopResult:
    """What one run of the loop produced.

    Attributes
    ----------
    response : numpy.ndarray, shape (n_played, n_channels)
        Measurements of the drive phase only, row 0 = drive sample 0.
    drive_samples_played : int
        Drive samples sent before the run ended or tripped.
    trip : TripRecord or None
    timing : TimingStats
    dropped_blocks : int
        Blocks dropped by all consumers together.
    ramp_in_samples, ramp_out_samples : int
        Cycles of ramp before and after the drive (ramp out: the trip ramp
        after a trip), joining segments included.
    join : str
        The join policy of the run (``"refuse"`` or ``"ramp"``).
    join_in_samples, join_out_samples : int
        Rows of the segments that join a moving drive start and end to rest
        (part of the ramp in and out; 0 where the drive end is at rest).
    start_position_m, static_load_n : numpy.ndarray, shape (n_actuators,)
        Mean actuator positions and load-cell forces measured before motion.
    consumer_errors : dict
        Consumer name -> message, for consumers whose handler raised.
    lateness_s : numpy.ndarray, shape (cycles,)
        How late each cycle started (s), cycle 0 the first of the ramp in
        (see :class:`TimingStats`).
    """

    response: np.ndarray
    drive_samples_played: int
    trip: TripRecord | None
    timing: TimingStats
    dropped_blocks: int
    ramp_in_samples: int
    ramp_out_samples: int
    start_position_m: np.ndarray
    static_load_n: np.ndarray
    consumer_errors: dict[str, str]
    lateness_s: np.ndarray
    join: str = "refuse"
    join_in_samples: int = 0
    join_out_samples: int = 0
