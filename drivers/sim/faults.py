"""Fault injection for the simulated rig, so that tests can exercise every
path of the safety supervisor without hardware.

Kinds and what the rig does (the status bit the driver reports):

``nan``
    The channel reads NaN (no bit: the supervisor's sanity check must see it).
``stuck``
    The channel freezes at its last reading (no bit: the stuck-sensor check).
``dropout``
    The channel reads 0 (``SENSOR_FAULT``, as a DAQ reports a broken wire).
``stall``
    The actuator stops moving whatever its command (no bit unless
    ``flagged=True``: the supervisor must see it by the tracking error).
``comm_loss``
    Every reading and the timestamp stop updating, the rig ignores setpoints
    and holds (``COMM_LOST``).
``pressure_drop``
    The actuator's force capacity falls to ``fraction`` of nominal
    (default 0.3): the post slows and stalls under load (``PRESSURE_LOW``).
``runaway``
    The servo-valve sticks open (a stuck spool, a broken feedback wire): the
    post moves at ``velocity_m_s`` (signed; default +1.5 x the actuator's
    velocity limit) whatever its command, past the velocity clamp of a
    healthy post (a valve's full flow exceeds the configured limit), until
    its end stop. No bit until the end stop (``ACTUATOR_FAULT`` there): the
    supervisor must see it by its velocity and acceleration estimates.
``stale``
    The driver keeps delivering its last frame: every reading and the
    timestamp stop updating, with no status bit, while the rig goes on
    following the setpoints (a dead receive path). Only the supervisor's
    heartbeat can see it.
``out_of_range``
    The channel reads ``value`` (default: 10 % of its range's span above
    the range), not clamped and with no status bit (a converter or a
    scaling that does not saturate): the supervisor's range check must see
    it. ``value`` must lie outside the channel's range.

A fault starts at ``at_s`` (plant time, s; default now) and lasts
``duration_s`` (default: until :meth:`FaultSet.clear`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.base import Status
from drivers.sim.settings import FAULT_KINDS
from rigctl.config import RigConfig
from rigctl.errors import ConfigError

__all__ = ["RUNAWAY_VELOCITY_FACTOR", "Fault", "FaultSet", "PlantFaultState"]

_SENSOR_KINDS = ("nan", "stuck", "dropout", "out_of_range")
_ACTUATOR_KINDS = ("stall", "pressure_drop", "runaway")
_PHYSICAL_KINDS = ("stall", "pressure_drop", "comm_loss", "runaway")
_PARAMS = {
    "nan": {"duration_s"},
    "stuck": {"duration_s"},
    "dropout": {"duration_s"},
    "comm_loss": {"duration_s"},
    "stall": {"duration_s", "flagged"},
    "pressure_drop": {"duration_s", "fraction"},
    "runaway": {"duration_s", "velocity_m_s"},
    "stale": {"duration_s"},
    "out_of_range": {"duration_s", "value"},
}
#: A run-away post's default speed, times its actuator's velocity limit.
RUNAWAY_VELOCITY_FACTOR = 1.5


@dataclass
class Fault:
    """One injected fault (steps are plant sample indices; end exclusive)."""

    kind: str
    targets: tuple[int, ...]
    start_step: int
    end_step: float
    fraction: float = 0.3
    flagged: bool = False
    label: str = ""
    frozen: np.ndarray | None = field(default=None, repr=False)
    #: ``runaway``: each target post's velocity (m/s).
    velocities: tuple[float, ...] = ()
    #: ``out_of_range``: each target channel's reading (channel unit).
    readings: tuple[float, ...] = ()

    def active(self, step: int) -> bool:
        return self.start_step <= step < self.end_step


@dataclass(frozen=True)
class PlantFaultState:
    """The faults that change the physics over a stretch of samples."""

    stalled: tuple[bool, ...]
    capacity_fraction: tuple[float, ...]
    comm_lost: bool
    status: Status
    #: Velocity (m/s) each post runs away at, 0.0 for a healthy one.
    runaway: tuple[float, ...] = ()


class FaultSet:
    """The faults of one simulated rig.

    Parameters
    ----------
    rig : RigConfig
        Channel and actuator names the faults may name.
    sample_rate_hz : float
        Converts ``at_s``/``duration_s`` to sample indices.
    """

    def __init__(self, rig: RigConfig, sample_rate_hz: float) -> None:
        self._channels = [c.name for c in rig.channels]
        self._ranges = [c.range for c in rig.channels]
        self._velocity_limits = [a.velocity_m_s for a in rig.actuators]
        self._actuators = {}
        for j, a in enumerate(rig.actuators):
            for alias in (a.name, a.drive_channel, a.position_channel, a.force_channel):
                self._actuators[alias] = j
        self._n_act = len(rig.actuators)
        self._fs = sample_rate_hz
        self.faults: list[Fault] = []

    def add(
        self, kind: str, channel: str | None, at_s: float | None, now_step: int, **params: object
    ) -> Fault:
        """Add a fault; see the module docstring for kinds and parameters.

        Raises
        ------
        ConfigError
            An unknown kind, channel or parameter, or a bad value.
        """
        if kind not in FAULT_KINDS:
            raise ConfigError(
                f"sim: unknown fault kind {kind!r}; kinds are {', '.join(FAULT_KINDS)}"
            )
        extra = sorted(set(params) - _PARAMS[kind])
        if extra:
            raise ConfigError(
                f"sim: fault {kind!r} takes no parameter {', '.join(extra)}; it takes "
                f"{', '.join(sorted(_PARAMS[kind]))}"
            )
        if kind in _SENSOR_KINDS:
            if channel is None:
                targets = tuple(range(len(self._channels)))
            elif channel in self._channels:
                targets = (self._channels.index(channel),)
            else:
                raise ConfigError(
                    f"sim: fault {kind!r} names channel {channel!r}, which is not measured; "
                    f"channels are {', '.join(self._channels)}"
                )
        elif kind in _ACTUATOR_KINDS:
            if channel is None:
                targets = tuple(range(self._n_act))
            elif channel in self._actuators:
                targets = (self._actuators[channel],)
            else:
                raise ConfigError(
                    f"sim: fault {kind!r} names {channel!r}, which is no actuator (name, drive, "
                    f"position or force channel); actuators are "
                    f"{', '.join(sorted(self._actuators))}"
                )
        else:
            if channel is not None:
                raise ConfigError(
                    f"sim: fault {kind!r} affects the whole rig; got channel {channel!r}"
                )
            targets = ()
        if at_s is not None and not (math.isfinite(at_s) and at_s >= 0):
            raise ConfigError(f"sim: fault {kind!r}: at_s must be a time >= 0 s, got {at_s}")
        start = now_step if at_s is None else math.ceil(at_s * self._fs - 1e-9)
        duration = params.get("duration_s")
        if duration is not None and not (isinstance(duration, int | float) and duration > 0):
            raise ConfigError(f"sim: fault {kind!r}: duration_s must be > 0 s, got {duration!r}")
        end = math.inf if duration is None else start + max(1, round(float(duration) * self._fs))
        fraction = params.get("fraction", 0.3)
        if not (isinstance(fraction, int | float) and 0 <= fraction < 1):
            raise ConfigError(
                f"sim: fault 'pressure_drop': fraction is the remaining force capacity, "
                f"0 <= fraction < 1, got {fraction!r}"
            )
        flagged = bool(params.get("flagged", False))
        velocities = self._runaway_velocities(targets, params) if kind == "runaway" else ()
        readings = self._out_of_range_readings(targets, params) if kind == "out_of_range" else ()
        fault = Fault(
            kind,
            targets,
            start,
            end,
            float(fraction),
            flagged,
            label=f"{kind}:{channel or 'all'}",
            velocities=velocities,
            readings=readings,
        )
        self.faults.append(fault)
        return fault

    def _runaway_velocities(self, targets: tuple[int, ...], params: dict) -> tuple[float, ...]:
        v = params.get("velocity_m_s")
        if v is None:
            return tuple(RUNAWAY_VELOCITY_FACTOR * self._velocity_limits[j] for j in targets)
        if not (isinstance(v, int | float) and math.isfinite(v) and v != 0):
            raise ConfigError(
                f"sim: fault 'runaway': velocity_m_s is the post's signed speed, finite and "
                f"not 0 m/s, got {v!r}"
            )
        return (float(v),) * len(targets)

    def _out_of_range_readings(
        self,
        targets: tuple[int, ...],
        params: dict,
    ) -> tuple[float, ...]:
        value = params.get("value")
        if value is not None and not (isinstance(value, int | float) and math.isfinite(value)):
            raise ConfigError(
                f"sim: fault 'out_of_range': value must be a finite reading, got {value!r}"
            )
        out = []
        for i in targets:
            rng, name = self._ranges[i], self._channels[i]
            if rng is None:
                raise ConfigError(
                    f"sim: fault 'out_of_range': channel {name!r} has no range to be out of"
                )
            lo, hi = rng
            if value is None:
                out.append(hi + 0.1 * (hi - lo))
            elif lo <= value <= hi:
                raise ConfigError(
                    f"sim: fault 'out_of_range': value {value:g} is inside the range "
                    f"[{lo:g}, {hi:g}] of channel {name!r}"
                )
            else:
                out.append(float(value))
        return tuple(out)

    def prune(self, step: int) -> bool:
        """Forget the faults that ended before ``step``; True if any remain."""
        self.faults = [f for f in self.faults if f.end_step > step]
        return bool(self.faults)

    def clear(self) -> None:
        """Remove every fault (the rig recovers at once)."""
        self.faults.clear()

    # -- physics ------------------------------------------------------------------

    def breakpoints(self, k0: int, k1: int) -> list[int]:
        """Sample indices in ``(k0, k1)`` where a physical fault starts or ends."""
        pts = set()
        for f in self.faults:
            if f.kind in _PHYSICAL_KINDS:
                for k in (f.start_step, f.end_step):
                    if k0 < k < k1:
                        pts.add(int(k))
        return sorted(pts)

    def plant_state(self, step: int) -> PlantFaultState:
        """Physical faults active at ``step``."""
        stalled = [False] * self._n_act
        capacity = [1.0] * self._n_act
        runaway = [0.0] * self._n_act
        comm = False
        status = Status.OK
        for f in self.faults:
            if not f.active(step):
                continue
            if f.kind == "stall":
                for j in f.targets:
                    stalled[j] = True
                if f.flagged:
                    status |= Status.ACTUATOR_FAULT
            elif f.kind == "pressure_drop":
                for j in f.targets:
                    capacity[j] = min(capacity[j], f.fraction)
                status |= Status.PRESSURE_LOW
            elif f.kind == "comm_loss":
                comm = True
                status |= Status.COMM_LOST
            elif f.kind == "runaway":
                for j, v in zip(f.targets, f.velocities, strict=True):
                    runaway[j] = v
        return PlantFaultState(tuple(stalled), tuple(capacity), comm, status, tuple(runaway))

    def stale_rows(self, k0: int, n: int) -> np.ndarray | None:
        """Which of samples ``k0 .. k0+n-1`` a ``stale`` fault repeats the
        last frame for (bool, shape (n,)), or None when none does."""
        mask = None
        for f in self.faults:
            if f.kind == "stale" and f.start_step < k0 + n and f.end_step > k0:
                steps = np.arange(k0, k0 + n)
                hit = (steps >= f.start_step) & (steps < f.end_step)
                mask = hit if mask is None else mask | hit
        return mask

    # -- sensors ------------------------------------------------------------------

    def apply_sensors(
        self, values: np.ndarray, k0: int, previous: np.ndarray, status: np.ndarray
    ) -> None:
        """Apply the sensor faults to readings ``values`` (n, n_channels) of
        samples ``k0 .. k0+n-1`` in place; ``previous`` is the last reading
        delivered before ``k0``; ``status`` (n,) gets the bits OR-ed in."""
        n = values.shape[0]
        steps = np.arange(k0, k0 + n)
        for f in self.faults:
            if f.kind not in _SENSOR_KINDS or f.end_step <= k0 or f.start_step >= k0 + n:
                continue
            mask = (steps >= f.start_step) & (steps < f.end_step)
            cols = list(f.targets)
            # numpy's stub wants one kind for all arguments; ix_ takes a mask with column indices
            cells = np.ix_(mask, cols)  # type: ignore[arg-type]
            if f.kind == "nan":
                values[cells] = np.nan
            elif f.kind == "dropout":
                values[cells] = 0.0
                status[mask] |= int(Status.SENSOR_FAULT)
            elif f.kind == "out_of_range":  # after the sensor chain's clamp: raw, no bit
                values[cells] = f.readings
            else:  # stuck: the reading just before the fault started
                if f.frozen is None:
                    i0 = f.start_step - k0
                    f.frozen = (previous if i0 <= 0 else values[i0 - 1])[cols].copy()
                values[cells] = f.frozen
