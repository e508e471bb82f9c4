"""The safety supervisor: pre-flight validation of drives, smooth ramps, the
per-cycle limit checks that trip the rig, and operator abort.

The rig carries a 20-tonne vehicle, so three rules hold everywhere here:

* **Nothing moves on a bad drive.** :func:`validate_drive` checks a drive
  before the driver is activated (finite samples, stroke about home, velocity
  and acceleration by finite differences, sample rate, channel mapping) and
  raises :class:`~rigctl.errors.DriveLimitError` naming the channel, the time,
  the value and the limit.
* **Never a step.** Every change of position the loop commands outside the
  validated drive is a minimum-jerk ramp (:func:`ramp`), slow enough for
  ``ramp_velocity_fraction`` of the velocity limit and the acceleration limit,
  and never shorter than ``ramp_min_time_s``.
* **Trip fast, stop smoothly.** :meth:`Supervisor.check` runs every cycle in
  the real-time loop and returns a :class:`TripRecord` on the first violated
  limit; the loop then ramps to home from the last commanded position.

Choices documented here because they are safety decisions:

Force
    The load-cell force is checked **absolute** (``|F| <= force_n``): the
    actuator's rating applies to the whole force it carries, static vehicle
    weight included. The static load measured before motion is reported in
    the trip record for context.
Tracking error
    A servo lags its setpoint by a few milliseconds (a loaded post has a
    20-50 Hz bandwidth), so comparing position with the *current* setpoint
    would trip on any fast drive. The check instead measures how far the
    position lies outside the span ``[min, max]`` of the setpoints commanded
    over the last ``tracking_lag_s``: any response that lags by less than the
    window and does not overshoot stays inside it, whatever the exact delay,
    while a stalled or run-away actuator leaves it at once.
Measured velocity
    Tripped at :data:`VELOCITY_TRIP_MARGIN` times the limit: commanded
    velocity is already held to the limit by pre-flight, and a servo that
    follows a drive at the limit overshoots it slightly; the run-time check
    is there to catch a run-away actuator.
Driver status
    Any fault bit of the frame's status word trips. ``HELD`` alone is no
    fault, but while the supervisor expects motion it trips too: a driver
    that left ACTIVE behind the loop's back ignores the setpoints.
Stuck sensors
    A reading that stays bit-identical for ``stuck_samples`` cycles *while
    the setpoints move* is stuck; while the rig is commanded to stand still
    the count is held (a quiet, quantised sensor at rest may legitimately
    repeat itself).
"""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from drivers.base import Status
from rigctl._preflight import ramp, ramp_duration_s, validate_drive

if TYPE_CHECKING:
    from rigctl.config import RigConfig

__all__ = [
    "VELOCITY_TRIP_MARGIN",
    "Supervisor",
    "TripRecord",
    "abort_on_signals",
    "ramp",
    "ramp_duration_s",
    "validate_drive",
]

#: Measured actuator velocity trips at this multiple of the velocity limit.
VELOCITY_TRIP_MARGIN = 1.2
_FAULT_MASK = int(~Status.HELD & 0xFFFF)
_HELD = int(Status.HELD)


# ------------------------------------------------------------------------ trips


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

    def to_event(self) -> dict[str, Any]:
        """The record as an event dict (``"type"`` is the kind)."""
        d = asdict(self)
        d["type"] = d.pop("kind")
        return d


class Supervisor:
    """Per-cycle limits of one rig, and the abort flag.

    Parameters
    ----------
    rig : RigConfig
        Channels (order of the measurement frames, with their ranges),
        actuators (limits, position and force channels), safety settings.

    Notes
    -----
    :meth:`arm` before the first cycle, then :meth:`check` once per cycle in
    the real-time loop: it works on preallocated arrays and allocates only
    when it trips. :meth:`request_abort` may be called from any thread or a
    signal handler.
    """

    def __init__(self, rig: RigConfig) -> None:
        self.rig = rig
        cfg = rig.safety
        names = [c.name for c in rig.channels]
        self.channel_names = tuple(names)
        self.sample_rate = float(rig.sample_rate_hz)
        self.period_s = 1.0 / self.sample_rate
        self._pos_idx = np.array([names.index(a.position_channel) for a in rig.actuators])
        self._force_idx = np.array([names.index(a.force_channel) for a in rig.actuators])
        self._home = np.array([a.home_m for a in rig.actuators])
        self._stroke = np.array([a.stroke_m for a in rig.actuators])
        self._force_limit = np.array([a.force_n for a in rig.actuators])
        self._velocity_trip = VELOCITY_TRIP_MARGIN * np.array(
            [a.velocity_m_s for a in rig.actuators]
        )
        self._range_lo = np.array([c.range[0] if c.range else -np.inf for c in rig.channels])
        self._range_hi = np.array([c.range[1] if c.range else np.inf for c in rig.channels])
        self._stuck_limit = cfg.stuck_samples - 1  # n identical readings = n - 1 repeats
        self._heartbeat_s = cfg.heartbeat_timeout_s
        self._tracking_m = cfg.tracking_error_m
        lag_n = max(1, round(cfg.tracking_lag_s * self.sample_rate)) + 1
        n_ch, n_act = len(names), len(rig.actuators)
        # Preallocated state and scratch: check() must not allocate arrays.
        self._sp_hist = np.zeros((lag_n, n_act))
        self._sp_head = 0
        self._sp_prev = np.zeros(n_act)
        self._prev_values = np.full(n_ch, np.nan)
        self._repeats = np.zeros(n_ch, dtype=np.int64)
        self._prev_pos = np.zeros(n_act)
        self._b_ch = np.zeros(n_ch, dtype=bool)
        self._b_ch2 = np.zeros(n_ch, dtype=bool)
        self._f_act = np.zeros(n_act)
        self._f_act2 = np.zeros(n_act)
        self._pos = np.zeros(n_act)
        self._force = np.zeros(n_act)
        self._lo = np.zeros(n_act)
        self._hi = np.zeros(n_act)
        self._last_timestamp = math.nan
        self._last_fresh_s = 0.0
        self.static_load_n = np.zeros(n_act)
        self.expect_active = False
        self._abort: tuple[str, str] | None = None

    # -- abort (any thread) ----------------------------------------------------------

    def request_abort(self, reason: str = "operator abort", source: str = "operator") -> None:
        """Ask the running loop to stop with a controlled ramp to home.

        Thread-safe and safe in a signal handler; the first request wins and
        later ones are ignored. Never skips a ramp that is already running.
        """
        # One attribute assignment is atomic under the GIL, and a lock could
        # deadlock in a signal handler that interrupts its own holder.
        if self._abort is None:
            self._abort = (str(reason), str(source))

    @property
    def abort_requested(self) -> bool:
        return self._abort is not None

    def clear_abort(self) -> None:
        """Forget an abort request (before the next job of a long-running service)."""
        self._abort = None

    # -- real time ---------------------------------------------------------------------

    def sensor_fault(self, values: np.ndarray) -> str | None:
        """A sentence naming the first NaN or out-of-range channel of a frame,
        or None (the pre-motion check: a rig with a bad sensor does not move)."""
        for i, name in enumerate(self.channel_names):
            v = values[i]
            if math.isnan(v):
                return f"channel {name!r} reads NaN"
            if not self._range_lo[i] <= v <= self._range_hi[i]:
                return (f"channel {name!r} reads {v:.6g}, outside its range "
                        f"[{self._range_lo[i]:.6g}, {self._range_hi[i]:.6g}]")
        return None

    def arm(
        self, values: np.ndarray, setpoints: np.ndarray, t_s: float, timestamp: float, *,
        expect_active: bool = True,
    ) -> None:
        """Reset the per-cycle state from the last frame read before motion.

        Parameters
        ----------
        values : numpy.ndarray, shape (n_channels,)
            The last measurements (engineering units).
        setpoints : numpy.ndarray, shape (n_actuators,)
            The setpoint of the first cycle (m), normally the current positions.
        t_s : float
            Run time of that frame (s).
        timestamp : float
            The frame's driver timestamp (s), the heartbeat reference.
        expect_active : bool
            The driver is ACTIVE for motion: a frame marked ``HELD`` trips
            (False for a rig held at rest, e.g. between jobs of a service).
        """
        self._sp_hist[:] = setpoints
        self._sp_head = 0
        self._sp_prev[:] = setpoints
        self._prev_values[:] = values
        self._repeats[:] = 0
        self._prev_pos[:] = values[self._pos_idx]
        self._last_timestamp = float(timestamp)
        self._last_fresh_s = float(t_s)
        self.expect_active = expect_active

    def _trip(
        self, reason: str, message: str, t_s: float, cycle: int, *args: Any,
    ) -> TripRecord:
        # args: channel, value, limit (positional to keep the call sites short).
        channel, value, limit = (*args, None, None, None)[:3]
        return TripRecord(
            "trip", reason, message, float(t_s), int(cycle), channel,
            None if value is None else float(value), None if limit is None else float(limit),
        )

    def check(
        self,
        values: np.ndarray,
        timestamp: float,
        status: int,
        setpoints: np.ndarray,
        t_s: float,
        *,
        cycle: int,
        now_s: float | None = None,
    ) -> TripRecord | None:
        """Check one cycle. Called in the real-time loop.

        Parameters
        ----------
        values : numpy.ndarray, shape (n_channels,)
            This cycle's measurements.
        timestamp : float
            The frame's driver timestamp (s); a timestamp that stops changing
            for ``heartbeat_timeout_s`` of run time trips.
        status : int
            The frame's :class:`~drivers.base.Status` word.
        setpoints : numpy.ndarray, shape (n_actuators,)
            The setpoints sent this cycle (m).
        t_s : float
            Run time of this cycle's sample (s), for the record.
        cycle : int
            Cycle index (for the record).
        now_s : float, optional
            The loop clock's time (s) for the heartbeat (wall time with a
            real-time clock); default ``t_s``.

        Returns
        -------
        TripRecord or None
            The first violated limit, an abort request, or None when all is well.
        """
        abort = self._abort
        if abort is not None:
            return TripRecord("abort", "abort", f"{abort[0]} (from {abort[1]})", float(t_s),
                              int(cycle), source=abort[1])
        st = int(status)
        if st & _FAULT_MASK:
            bits = Status(st).describe()
            return self._trip("driver_status", f"driver reports {bits}", t_s, cycle,
                              None, float(st))
        if st & _HELD and self.expect_active:
            # Not a fault bit, but during motion it means the setpoints are ignored
            # (the driver left ACTIVE behind the loop's back): stop supervising blind.
            return self._trip("driver_held", "driver holds the actuators: setpoints are not "
                              "honoured", t_s, cycle, None, float(st))
        now = t_s if now_s is None else now_s
        if timestamp != self._last_timestamp:
            self._last_timestamp = timestamp
            self._last_fresh_s = now
        elif now - self._last_fresh_s > self._heartbeat_s:
            return self._trip(
                "heartbeat",
                f"no new frame from the driver for {now - self._last_fresh_s:.3g} s",
                t_s, cycle, None, now - self._last_fresh_s, self._heartbeat_s,
            )
        b = self._b_ch
        np.isnan(values, out=b)
        if b.any():
            i = int(b.argmax())
            return self._trip("nan", f"channel {self.channel_names[i]!r} reads NaN", t_s, cycle,
                              self.channel_names[i], math.nan)
        np.less(values, self._range_lo, out=b)
        np.greater(values, self._range_hi, out=self._b_ch2)
        np.logical_or(b, self._b_ch2, out=b)
        if b.any():
            i = int(b.argmax())
            lim = self._range_lo[i] if values[i] < self._range_lo[i] else self._range_hi[i]
            return self._trip(
                "out_of_range",
                f"channel {self.channel_names[i]!r} reads {values[i]:.6g}, outside its range "
                f"[{self._range_lo[i]:.6g}, {self._range_hi[i]:.6g}]",
                t_s, cycle, self.channel_names[i], values[i], lim,
            )
        # Stuck: count repeats while the setpoints move; hold the count at rest.
        np.equal(values, self._prev_values, out=b)
        np.subtract(setpoints, self._sp_prev, out=self._f_act)
        np.abs(self._f_act, out=self._f_act)
        moving = bool(self._f_act.max() > 1e-12)
        np.multiply(self._repeats, b, out=self._repeats)
        if moving:
            np.add(self._repeats, b, out=self._repeats)
        self._prev_values[:] = values
        self._sp_prev[:] = setpoints
        i = int(self._repeats.argmax())
        if self._repeats[i] >= self._stuck_limit:
            return self._trip(
                "stuck",
                f"channel {self.channel_names[i]!r} has read {values[i]:.6g} for "
                f"{self._repeats[i] + 1} cycles while the rig moves",
                t_s, cycle, self.channel_names[i], values[i], self._stuck_limit + 1,
            )
        pos = self._pos
        np.take(values, self._pos_idx, out=pos)
        actuators = self.rig.actuators
        np.subtract(pos, self._home, out=self._f_act)
        np.abs(self._f_act, out=self._f_act)
        j = int(np.argmax(self._f_act - self._stroke))
        if self._f_act[j] > self._stroke[j]:
            return self._trip(
                "stroke",
                f"actuator {actuators[j].name!r} at {pos[j]:.6g} m is outside home "
                f"{self._home[j]:g} +/- {self._stroke[j]:g} m",
                t_s, cycle, actuators[j].position_channel, pos[j], self._stroke[j],
            )
        np.subtract(pos, self._prev_pos, out=self._f_act)
        np.abs(self._f_act, out=self._f_act)
        np.multiply(self._f_act, self.sample_rate, out=self._f_act)
        self._prev_pos[:] = pos
        j = int(np.argmax(self._f_act - self._velocity_trip))
        if self._f_act[j] > self._velocity_trip[j]:
            return self._trip(
                "velocity",
                f"actuator {actuators[j].name!r} moves at {self._f_act[j]:.6g} m/s, over "
                f"{self._velocity_trip[j]:.6g} m/s ({VELOCITY_TRIP_MARGIN:g} x the limit)",
                t_s, cycle, actuators[j].position_channel, self._f_act[j], self._velocity_trip[j],
            )
        force = self._force
        np.take(values, self._force_idx, out=force)
        np.abs(force, out=self._f_act)
        j = int(np.argmax(self._f_act - self._force_limit))
        if self._f_act[j] > self._force_limit[j]:
            return self._trip(
                "force",
                f"load cell {actuators[j].force_channel!r} reads {force[j]:.6g} N (static load "
                f"{self.static_load_n[j]:.6g} N), limit +/-{self._force_limit[j]:.6g} N",
                t_s, cycle, actuators[j].force_channel, force[j], self._force_limit[j],
            )
        # Tracking: distance of the position outside the recent setpoint span.
        self._sp_hist[self._sp_head] = setpoints
        self._sp_head = (self._sp_head + 1) % self._sp_hist.shape[0]
        np.min(self._sp_hist, axis=0, out=self._lo)
        np.max(self._sp_hist, axis=0, out=self._hi)
        np.subtract(self._lo, pos, out=self._f_act)
        np.subtract(pos, self._hi, out=self._f_act2)
        np.maximum(self._f_act, self._f_act2, out=self._f_act)
        j = int(self._f_act.argmax())
        if self._f_act[j] > self._tracking_m:
            return self._trip(
                "tracking",
                f"actuator {actuators[j].name!r} at {pos[j]:.6g} m is {self._f_act[j]:.6g} m "
                f"outside its setpoints of the last {self.rig.safety.tracking_lag_s:g} s "
                f"[{self._lo[j]:.6g}, {self._hi[j]:.6g}] m",
                t_s, cycle, actuators[j].position_channel, self._f_act[j], self._tracking_m,
            )
        return None


# ---------------------------------------------------------------------- signals


@contextmanager
def abort_on_signals(
    supervisor: Supervisor,
    signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM),
    stream: TextIO | None = None,
) -> Iterator[None]:
    """Turn SIGINT/SIGTERM into :meth:`Supervisor.request_abort` while the
    block runs; the previous handlers are restored afterwards.

    The first signal starts the controlled ramp to home and says so on
    ``stream`` (default stderr); further signals do **not** skip the ramp, they
    only repeat that it is running. Outside the main thread (where Python
    cannot install handlers) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    out = sys.stderr if stream is None else stream
    count = 0

    def handler(signum: int, _frame: object) -> None:
        nonlocal count
        count += 1
        name = signal.Signals(signum).name
        supervisor.request_abort(f"operator abort ({name})", "signal")
        if count == 1:
            msg = f"rigctl: {name}: aborting, ramping the actuators to home; please wait"
        else:
            msg = f"rigctl: {name}: still ramping to home; the ramp is not skipped"
        with contextlib.suppress(OSError, ValueError):  # a closed stream must not stop the ramp
            print(msg, file=out, flush=True)

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
