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
  limit; the loop then brings the setpoints to rest from the last commanded
  position and velocity and ramps to home (:func:`trip_ramp`).
* **The sequence as played is checked, not only the drive.**
  :func:`build_program` assembles what the loop commands (ramp in from the
  measured start position, drive, ramp out) and :func:`check_program`
  checks every sample of it with the drive's own definitions, joins
  included, before the driver is activated.

Joins
    A ramp starts and ends at rest, so the sample where it meets the drive
    carries a velocity step equal to the drive's velocity at that end ``v``:
    an acceleration of about ``v * fs`` (0.5 m/s at 1 kHz: 500 m/s^2). The
    rule is that of the whole sequence: a drive end is *at rest* exactly when
    the commanded sequence across its join stays within the velocity and
    acceleration limits, in the pre-flight definitions (first and second
    differences), which in practice means ``|v| <= acceleration_m_s2 / fs``
    (0.06 m/s on the default rig). Drives faded to rest (iteration,
    identification, road drives) always are. An end that is not is handled
    by the join policy (``join=``, ``rigctl play --join``, config
    ``safety.join``): ``"refuse"`` (default) raises
    :class:`~rigctl.errors.DriveJoinError` naming the channel, the end, its
    velocity, the join acceleration and the limit; ``"ramp"`` adds a
    segment (:func:`stop_segment`) that continues from the drive's last
    sample with its velocity (and its acceleration, where the limits allow)
    and brings every actuator to rest within its velocity and acceleration
    limits, before the usual minimum-jerk ramp home; at the start, the time
    reverse: a segment from rest that arrives at the first drive sample with
    its velocity. Such a segment travels about ``0.94 v^2 / a_max`` beyond
    the drive end (``v^2 / 2 a_max`` when the smooth one does not fit); one
    that would leave the stroke is refused. The segments belong to the ramps:
    the response stays aligned to drive sample 0.
Trip ramp
    On a trip or an abort the loop continues from the last commanded position
    *and velocity* (its difference with the one before): each actuator stops
    along :func:`stop_segment` within its velocity and acceleration limits
    (not matching the acceleration: a trip stops as soon as the limits
    allow), then ramps home. Where the smooth stop would leave the stroke,
    the stop at the acceleration limit is taken: it goes no further than the
    checked program itself would have before coming to rest, so it stays
    within the stroke. Computed once, when the trip happens (about 0.1 ms);
    the speculative blocks of the loop replay cycle by cycle up to a trip, so
    the ramp starts from the same cycle either way.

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
Velocity and acceleration
    Checked on an *estimate* from the measured position (:mod:`rigctl.runtime.motion`:
    a critically damped tracking filter with its poles at
    ``safety.motion_filter_hz``, 60 Hz by default: 5 ms of delay in velocity,
    8 ms in acceleration, 0.1 mm of position noise read as 0.011 m/s and
    3.7 m/s^2 RMS), never on a raw difference, which turns transducer noise
    into trips (0.1 mm RMS is 0.14 m/s RMS in a first difference at 1 kHz).
    Without noise the estimate never exceeds the largest difference of the
    motion. The velocity trips at :data:`VELOCITY_TRIP_MARGIN` (1.2) times the
    actuator's ``velocity_m_s``, the acceleration at
    :data:`ACCELERATION_TRIP_MARGIN` (1.5) times its ``acceleration_m_s2``:
    pre-flight already holds the commanded motion to the limits, and a post
    following a drive at its limits stays below the margins (the simulated
    30 Hz post under an acceleration square wave of +/- the limit reaches
    1.07 x the limit in its own second difference, 0.95 x in the estimate),
    so the run-time checks catch a post that moves on its own: a run-away (a
    velocity step to 1.5 x the limit trips in 8 cycles on velocity; a sudden
    one from a standstill trips sooner on acceleration), an unstable servo
    (an oscillation the velocity estimate attenuates has a large
    acceleration: 1.2 m/s at 30 Hz reads 0.96 m/s and 162 m/s^2). The
    estimator starts at the mean position measured at rest before motion,
    at zero velocity and acceleration, so no transient follows the start.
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

import math
import operator
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import Status
from rigctl.errors import ConfigError
from rigctl.runtime.motion import MotionFilter
from rigctl.runtime.preflight import ramp, ramp_duration_s, validate_drive
from rigctl.runtime.program import (
    JOIN_POLICIES,
    Program,
    build_program,
    check_program,
    longest_trip_rows,
    stop_segment,
    trip_ramp,
)

if TYPE_CHECKING:
    from rigctl.config import RigConfig
from rigctl.runtime.trips import TripRecord

__all__ = [
    "ACCELERATION_TRIP_MARGIN",
    "JOIN_POLICIES",
    "VELOCITY_TRIP_MARGIN",
    "Program",
    "Supervisor",
    "TripRecord",
    "build_program",
    "check_program",
    "longest_trip_rows",
    "ramp",
    "ramp_duration_s",
    "stop_segment",
    "trip_ramp",
    "validate_drive",
]

#: The estimated actuator velocity trips at this multiple of the velocity limit.
VELOCITY_TRIP_MARGIN = 1.2
#: The estimated actuator acceleration trips at this multiple of the acceleration limit.
ACCELERATION_TRIP_MARGIN = 1.5
_FAULT_MASK = int(~Status.HELD & 0xFFFF)
_HELD = int(Status.HELD)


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
        self._accel_trip = ACCELERATION_TRIP_MARGIN * np.array(
            [a.acceleration_m_s2 for a in rig.actuators]
        )
        try:
            #: The velocity and acceleration estimator (see :mod:`rigctl.runtime.motion`).
            self.motion_filter = MotionFilter(cfg.motion_filter_hz, self.sample_rate)
        except ValueError as exc:  # a rig built without validation (model_copy)
            raise ConfigError(f"safety.motion_filter_hz: {exc}") from None
        self._range_lo = np.array([c.range[0] if c.range else -np.inf for c in rig.channels])
        self._range_hi = np.array([c.range[1] if c.range else np.inf for c in rig.channels])
        self._stuck_limit = cfg.stuck_samples - 1  # n identical readings = n - 1 repeats
        self._heartbeat_s = cfg.heartbeat_timeout_s
        self._tracking_m = cfg.tracking_error_m
        lag_n = max(1, round(cfg.tracking_lag_s * self.sample_rate)) + 1
        n_ch, n_act = len(names), len(rig.actuators)
        # check() runs once per cycle on plain Python floats: on 2 to 9 values
        # a float comparison costs tens of ns where a numpy call costs about
        # 1 us. Hence the state in lists and the limits in tuples below.
        self._lag_n = lag_n
        self._sp_cols = [[0.0] * lag_n for _ in range(n_act)]  # ring of recent setpoints
        self._sp_head = 0
        self._sp_prev = [0.0] * n_act
        self._prev_values = [math.nan] * n_ch
        self._repeats = [0] * n_ch
        # estimator state per actuator: position (m), velocity (m/s), acceleration (m/s^2)
        self._est_x = [0.0] * n_act
        self._est_v = [0.0] * n_act
        self._est_a = [0.0] * n_act
        self._motion_coeffs = self.motion_filter.coefficients()
        self._ranges = tuple(zip(self._range_lo.tolist(), self._range_hi.tolist(), strict=True))
        self._lo_list, self._hi_list = self._range_lo.tolist(), self._range_hi.tolist()
        self._zero_repeats = [0] * n_ch
        self._pos_list = tuple(self._pos_idx.tolist())
        self._force_list = tuple(self._force_idx.tolist())
        self._home_list = tuple(self._home.tolist())
        self._stroke_list = tuple(self._stroke.tolist())
        self._velocity_list = tuple(self._velocity_trip.tolist())
        self._accel_list = tuple(self._accel_trip.tolist())
        self._force_limit_list = tuple(self._force_limit.tolist())
        self._last_timestamp = math.nan
        self._last_fresh_s = 0.0
        self.static_load_n = np.zeros(n_act)
        self.expect_active = False
        self._abort: tuple[str, str, dict[str, Any] | None] | None = None

    # -- abort (any thread) ----------------------------------------------------------

    def request_abort(
        self,
        reason: str = "operator abort",
        source: str = "operator",
        details: dict[str, Any] | None = None,
    ) -> None:
        """Ask the running loop to stop with a controlled ramp to home.

        Thread-safe and safe in a signal handler; the first request wins and
        later ones are ignored. Never skips a ramp that is already running.
        ``details`` (optional) goes into the abort's :class:`TripRecord`; the
        caller may complete it afterwards with one ``details.update(...)``.
        """
        # One attribute assignment is atomic under the GIL, and a lock could
        # deadlock in a signal handler that interrupts its own holder.
        if self._abort is None:
            self._abort = (str(reason), str(source), details)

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
                return (
                    f"channel {name!r} reads {v:.6g}, outside its range "
                    f"[{self._range_lo[i]:.6g}, {self._range_hi[i]:.6g}]"
                )
        return None

    def arm(
        self,
        values: np.ndarray,
        setpoints: np.ndarray,
        t_s: float,
        timestamp: float,
        *,
        expect_active: bool = True,
        rest_position: np.ndarray | None = None,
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
        rest_position : numpy.ndarray, shape (n_actuators,), optional
            Where the actuators stand at rest (m): the mean of the frames read
            before motion, the start of the velocity and acceleration
            estimates (at zero velocity and acceleration). Default: the
            positions of ``values``.
        """
        sp = [float(x) for x in setpoints]
        self._sp_cols = [[x] * self._lag_n for x in sp]
        self._sp_head = 0
        self._sp_prev = sp
        self._prev_values = [float(x) for x in values]
        self._repeats = [0] * len(self._prev_values)
        if rest_position is None:
            self._est_x = [self._prev_values[i] for i in self._pos_list]
        else:
            self._est_x = [float(x) for x in rest_position]
        self._est_v = [0.0] * len(self._est_x)
        self._est_a = [0.0] * len(self._est_x)
        self._last_timestamp = float(timestamp)
        self._last_fresh_s = float(t_s)
        self.expect_active = expect_active

    def _trip(
        self,
        reason: str,
        message: str,
        t_s: float,
        cycle: int,
        *args: Any,
    ) -> TripRecord:
        # args: channel, value, limit (positional to keep the call sites short).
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
            return TripRecord(
                "abort",
                "abort",
                f"{abort[0]} (from {abort[1]})",
                float(t_s),
                int(cycle),
                source=abort[1],
                details=abort[2],
            )
        st = int(status)
        if st & _FAULT_MASK:
            bits = Status(st).describe()
            return self._trip(
                "driver_status", f"driver reports {bits}", t_s, cycle, None, float(st)
            )
        if st & _HELD and self.expect_active:
            # Not a fault bit, but during motion it means the setpoints are ignored
            # (the driver left ACTIVE behind the loop's back): stop supervising blind.
            return self._trip(
                "driver_held",
                "driver holds the actuators: setpoints are not honoured",
                t_s,
                cycle,
                None,
                float(st),
            )
        now = t_s if now_s is None else now_s
        if timestamp != self._last_timestamp:
            self._last_timestamp = timestamp
            self._last_fresh_s = now
        elif now - self._last_fresh_s > self._heartbeat_s:
            return self._trip(
                "heartbeat",
                f"no new frame from the driver for {now - self._last_fresh_s:.3g} s",
                t_s,
                cycle,
                None,
                now - self._last_fresh_s,
                self._heartbeat_s,
            )
        vals = values.tolist() if isinstance(values, np.ndarray) else [float(v) for v in values]
        # map() over operator functions compares in C; NaN fails both comparisons
        if not (
            all(map(operator.le, self._lo_list, vals))
            and all(map(operator.le, vals, self._hi_list))
        ):
            return self._sensor_trip(vals, t_s, cycle)
        sps = setpoints.tolist() if isinstance(setpoints, np.ndarray) else list(setpoints)
        # Stuck: count repeats while the setpoints move; hold the count at rest.
        moving = max([abs(a - b) for a, b in zip(sps, self._sp_prev, strict=True)]) > 1e-12
        repeats = self._repeats
        if any(map(operator.eq, vals, self._prev_values)):
            for i, (v, p) in enumerate(zip(vals, self._prev_values, strict=True)):
                if v != p:
                    repeats[i] = 0
                elif moving:
                    repeats[i] += 1
        else:  # the usual case in motion: every reading changed
            repeats = self._repeats = self._zero_repeats.copy()
        self._prev_values = vals
        self._sp_prev = sps
        worst = max(repeats)
        if worst >= self._stuck_limit:
            i = repeats.index(worst)
            return self._trip(
                "stuck",
                f"channel {self.channel_names[i]!r} has read {vals[i]:.6g} for "
                f"{repeats[i] + 1} cycles while the rig moves",
                t_s,
                cycle,
                self.channel_names[i],
                vals[i],
                self._stuck_limit + 1,
            )
        pos = [vals[i] for i in self._pos_list]
        excess = [
            abs(p - h) - s for p, h, s in zip(pos, self._home_list, self._stroke_list, strict=True)
        ]
        j = excess.index(max(excess))
        if abs(pos[j] - self._home_list[j]) > self._stroke_list[j]:
            return self._trip(
                "stroke",
                f"actuator {self.rig.actuators[j].name!r} at {pos[j]:.6g} m is outside home "
                f"{self._home[j]:g} +/- {self._stroke[j]:g} m",
                t_s,
                cycle,
                self.rig.actuators[j].position_channel,
                pos[j],
                self._stroke[j],
            )
        # Velocity and acceleration estimates (rigctl.runtime.motion). MotionFilter.run
        # repeats these operations in this order for check_block: keep them paired.
        t, al, bf, pole, g = self._motion_coeffs
        ex, ev, ea = self._est_x, self._est_v, self._est_a
        vlim, alim = self._velocity_list, self._accel_list
        over = False
        for j, z in enumerate(pos):
            v = ev[j]
            xp = ex[j] + v * t
            r = z - xp
            ex[j] = xp + al * r
            vn = v + bf * r
            a = ea[j] = pole * ea[j] + g * (vn - v)
            ev[j] = vn
            if not (-vlim[j] <= vn <= vlim[j] and -alim[j] <= a <= alim[j]):
                over = True
        if over:
            return self._motion_trip(t_s, cycle)
        force = [vals[i] for i in self._force_list]
        excess = [abs(f) - lim for f, lim in zip(force, self._force_limit_list, strict=True)]
        j = excess.index(max(excess))
        if abs(force[j]) > self._force_limit_list[j]:
            act = self.rig.actuators[j]
            return self._trip(
                "force",
                f"load cell {act.force_channel!r} reads {force[j]:.6g} N (static load "
                f"{self.static_load_n[j]:.6g} N), limit +/-{self._force_limit[j]:.6g} N",
                t_s,
                cycle,
                act.force_channel,
                force[j],
                self._force_limit[j],
            )
        # Tracking: distance of the position outside the recent setpoint span.
        head = self._sp_head
        outside = []
        spans = []
        for col, x, p in zip(self._sp_cols, sps, pos, strict=True):
            col[head] = x
            lo, hi = min(col), max(col)
            spans.append((lo, hi))
            outside.append(max(lo - p, p - hi))
        self._sp_head = head + 1 if head + 1 < self._lag_n else 0
        j = outside.index(max(outside))
        if outside[j] > self._tracking_m:
            act = self.rig.actuators[j]
            return self._trip(
                "tracking",
                f"actuator {act.name!r} at {pos[j]:.6g} m is {outside[j]:.6g} m "
                f"outside its setpoints of the last {self.rig.safety.tracking_lag_s:g} s "
                f"[{spans[j][0]:.6g}, {spans[j][1]:.6g}] m",
                t_s,
                cycle,
                act.position_channel,
                outside[j],
                self._tracking_m,
            )
        return None

    def _motion_trip(self, t_s: float, cycle: int) -> TripRecord:
        """The trip for the worst velocity estimate over its level, else the
        worst acceleration estimate (one of them is over)."""
        ev, ea = self._est_v, self._est_a
        excess = [abs(v) - lim for v, lim in zip(ev, self._velocity_list, strict=True)]
        j = excess.index(max(excess))
        if abs(ev[j]) > self._velocity_list[j]:
            return self._trip(
                "velocity",
                f"actuator {self.rig.actuators[j].name!r} moves at {ev[j]:.6g} m/s "
                f"(estimated), over +/-{self._velocity_trip[j]:.6g} m/s "
                f"({VELOCITY_TRIP_MARGIN:g} x the limit)",
                t_s,
                cycle,
                self.rig.actuators[j].position_channel,
                ev[j],
                self._velocity_trip[j],
            )
        excess = [abs(a) - lim for a, lim in zip(ea, self._accel_list, strict=True)]
        j = excess.index(max(excess))
        return self._trip(
            "acceleration",
            f"actuator {self.rig.actuators[j].name!r} accelerates at {ea[j]:.6g} m/s^2 "
            f"(estimated), over +/-{self._accel_trip[j]:.6g} m/s^2 "
            f"({ACCELERATION_TRIP_MARGIN:g} x the limit)",
            t_s,
            cycle,
            self.rig.actuators[j].position_channel,
            ea[j],
            self._accel_trip[j],
        )

    def _sensor_trip(self, vals: list[float], t_s: float, cycle: int) -> TripRecord:
        """The trip for a NaN (first NaN channel) or else the first out-of-range one."""
        for i, v in enumerate(vals):
            if math.isnan(v):
                return self._trip(
                    "nan",
                    f"channel {self.channel_names[i]!r} reads NaN",
                    t_s,
                    cycle,
                    self.channel_names[i],
                    math.nan,
                )
        for i, (v, (lo, hi)) in enumerate(zip(vals, self._ranges, strict=True)):
            if not lo <= v <= hi:
                return self._trip(
                    "out_of_range",
                    f"channel {self.channel_names[i]!r} reads {v:.6g}, outside its range "
                    f"[{lo:.6g}, {hi:.6g}]",
                    t_s,
                    cycle,
                    self.channel_names[i],
                    v,
                    lo if v < lo else hi,
                )
        raise AssertionError("no sensor fault in this frame")  # pragma: no cover

    def check_block(
        self,
        values: np.ndarray,
        timestamps: np.ndarray,
        statuses: np.ndarray,
        setpoints: np.ndarray,
        now_s: float,
    ) -> bool:
        """Whether ``m`` consecutive cycles all pass :meth:`check` (virtual time).

        True: no cycle of the block would trip (nor an abort be pending), and
        the per-cycle state is now exactly what ``m`` calls of :meth:`check`
        would have left. False: the state is untouched and the caller must
        replay the block cycle by cycle with :meth:`check`, which then finds
        the trip at its cycle (the drive loop rewinds the simulated rig for
        that). False may also mean only "not certainly clear" (a frame
        without a new timestamp): the replay decides.

        Every test below is the per-cycle one on the same float operations,
        so the answer is exact; it allocates temporaries, so it is for the
        virtual-time loop, not the real-time one.

        Parameters
        ----------
        values : numpy.ndarray, shape (m, n_channels)
        timestamps : numpy.ndarray, shape (m,)
            Driver timestamps (s).
        statuses : numpy.ndarray of int, shape (m,)
        setpoints : numpy.ndarray, shape (m, n_actuators)
            Setpoints sent (m).
        now_s : float
            The loop clock's time at the last cycle of the block (s).
        """
        m = values.shape[0]
        if self._abort is not None or m == 0:
            return False
        st = int(np.bitwise_or.reduce(statuses))
        if st & _FAULT_MASK or (st & _HELD and self.expect_active):
            return False
        # Heartbeat: a block whose every frame is new cannot trip it, and the
        # last frame is then the fresh one. Anything else: let check() judge.
        if timestamps[0] == self._last_timestamp or not (timestamps[1:] != timestamps[:-1]).all():
            return False
        # NaN fails both comparisons, so this is the NaN and the range check.
        if not ((values >= self._range_lo) & (values <= self._range_hi)).all():
            return False
        # Stuck: the repeat count of check(), cycle by cycle, in closed form:
        # zero on a changed reading, +1 on a repeat while moving, held at rest.
        prev_values = np.vstack((self._prev_values, values[:-1]))
        same = values == prev_values
        prev_sp = np.vstack((self._sp_prev, setpoints[:-1]))
        moving = np.abs(setpoints - prev_sp).max(axis=1) > 1e-12
        counts = np.zeros((m + 1, values.shape[1]), dtype=np.int64)
        np.cumsum(same & moving[:, None], axis=0, out=counts[1:])
        last_change = np.maximum.accumulate(np.where(same, -1, np.arange(m)[:, None]), axis=0)
        repeats = (
            counts[1:]
            - np.take_along_axis(counts, last_change + 1, axis=0)
            + np.where(last_change < 0, self._repeats, 0)
        )
        if repeats.max() >= self._stuck_limit:
            return False
        pos = values[:, self._pos_idx]
        if (np.abs(pos - self._home) > self._stroke).any():
            return False
        # Velocity and acceleration: the estimator's recursion, in Python floats
        # like check() (a numpy filter would round differently).
        motion = []
        run = self.motion_filter.run
        for j, col in enumerate(pos.T.tolist()):
            state = run(
                col,
                (self._est_x[j], self._est_v[j], self._est_a[j]),
                self._velocity_list[j],
                self._accel_list[j],
            )
            if state is None:
                return False
            motion.append(state)
        if (np.abs(values[:, self._force_idx]) > self._force_limit).any():
            return False
        # Tracking: each cycle's window is its setpoint and the lag_n - 1 before.
        hist = np.array(self._sp_cols).T  # (lag_n, n_actuators), ring order
        lag_n, head = hist.shape[0], self._sp_head
        recent = np.vstack((hist[head:], hist[:head]))[1:]  # oldest first, oldest dropped
        joined = np.vstack((recent, setpoints))
        lo = _running(joined, lag_n, np.minimum)
        hi = _running(joined, lag_n, np.maximum)
        outside = np.maximum(lo - pos, pos - hi)
        if (outside > self._tracking_m).any():
            return False
        # Clear: leave the state as m calls of check() would.
        keep = min(m, lag_n)
        hist[(head + np.arange(m - keep, m)) % lag_n] = setpoints[m - keep :]
        self._sp_cols = hist.T.tolist()
        self._sp_head = (head + m) % lag_n
        self._sp_prev = setpoints[-1].tolist()
        self._prev_values = values[-1].tolist()
        self._repeats = repeats[-1].tolist()
        self._est_x = [s[0] for s in motion]
        self._est_v = [s[1] for s in motion]
        self._est_a = [s[2] for s in motion]
        self._last_timestamp = float(timestamps[-1])
        self._last_fresh_s = now_s
        return True


def _running(x: np.ndarray, width: int, op: np.ufunc) -> np.ndarray:
    """``op`` (np.minimum or np.maximum) over every window of ``width``
    consecutive rows of ``x`` (n, k): row ``i`` of the result is over rows
    ``i .. i + width - 1``. Exact, and O(n) (van Herk / Gil-Werman: the
    rows in blocks of ``width``, a window is a block suffix joined to the
    next block's prefix), where a strided window view reduces ``n * width``
    values slowly."""
    n, k = x.shape
    m = n - width + 1
    nb = -(-n // width)
    padded = np.empty((nb * width, k))
    padded[:n] = x
    padded[n:] = x[-1]  # never inside a window: they end by row n - 1
    blocks = padded.reshape(nb, width, k)
    prefix = op.accumulate(blocks, axis=1).reshape(nb * width, k)
    suffix = op.accumulate(blocks[:, ::-1], axis=1)[:, ::-1].reshape(nb * width, k)
    return op(suffix[:m], prefix[width - 1 : width - 1 + m])
