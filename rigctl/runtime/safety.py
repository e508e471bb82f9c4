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
    A ramp starts and ends at rest, so where it meets a moving drive end the
    velocity steps by the drive's velocity there ``v``: an acceleration of
    about ``v * fs`` (0.5 m/s at 1 kHz: 500 m/s^2). A drive end is *at rest*
    exactly when the sequence across its join stays within the velocity and
    acceleration limits in the pre-flight definitions, in practice
    ``|v| <= acceleration_m_s2 / fs`` (0.06 m/s on the default rig); drives
    faded to rest always are. Any other end follows the join policy
    (``join=``, ``rigctl play --join``, ``safety.join``): ``"refuse"``
    (default) raises :class:`~rigctl.errors.DriveJoinError` naming the
    channel, the end, its velocity, the join acceleration and the limit;
    ``"ramp"`` joins it to rest within the limits by
    :func:`stop_segment` (its travel and the time-reversed start are
    documented in :mod:`rigctl.runtime.program`); a segment that would leave
    the stroke is refused. The segments belong to the ramps: the response
    stays aligned to drive sample 0.
Trip ramp
    On a trip or an abort the loop continues from the last commanded position
    *and velocity*: each actuator stops along :func:`stop_segment` as soon as
    its limits allow, or at the acceleration limit where the smooth stop
    would leave the stroke (never further than the checked program would
    have gone), then ramps home (:func:`trip_ramp`, computed once when the
    trip happens). The speculative blocks of the loop replay cycle by cycle
    up to a trip, so the ramp starts from the same cycle either way.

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
    Checked on an *estimate* from the measured position, never on a raw
    difference, which turns transducer noise into trips (0.1 mm RMS is
    0.14 m/s RMS in a first difference at 1 kHz): the critically damped
    tracking filter of :mod:`rigctl.runtime.motion`, poles at
    ``safety.motion_filter_hz`` (60 Hz by default), whose delays, noise
    gains and cycles to a trip are worked out there. Without noise the
    estimate never exceeds the largest difference of the motion. The
    velocity trips at :data:`VELOCITY_TRIP_MARGIN` (1.2) times the
    actuator's ``velocity_m_s``, the acceleration at
    :data:`ACCELERATION_TRIP_MARGIN` (1.5) times its ``acceleration_m_s2``:
    pre-flight already holds the commanded motion to the limits, and a post
    following a drive at its limits stays below the margins (the simulated
    30 Hz post under an acceleration square wave of +/- the limit reaches
    1.07 x the limit in its own second difference, 0.95 x in the estimate),
    so the run-time checks catch a post that moves on its own: a run-away,
    an unstable servo (an oscillation the velocity estimate attenuates has a
    large acceleration: 1.2 m/s at 30 Hz reads 0.96 m/s and 162 m/s^2). The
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
from typing import TYPE_CHECKING

import numpy as np

from drivers.base import Status
from rigctl.errors import ConfigError
from rigctl.runtime.abort import AbortFlag
from rigctl.runtime.blockcheck import BlockCheck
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
from rigctl.runtime.trips import (
    ACCELERATION_TRIP_MARGIN,
    FAULT_MASK,
    HELD_BIT,
    VELOCITY_TRIP_MARGIN,
    TripRecord,
    limit_trip,
    motion_trip,
    sensor_trip,
)

if TYPE_CHECKING:
    from rigctl.config import RigConfig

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


class Supervisor(AbortFlag, BlockCheck):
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
        super().__init__()  # the abort flag (AbortFlag), none requested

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
        if st & FAULT_MASK:
            bits = Status(st).describe()
            return limit_trip(
                "driver_status", f"driver reports {bits}", t_s, cycle, None, float(st)
            )
        if st & HELD_BIT and self.expect_active:
            # Not a fault bit, but during motion it means the setpoints are ignored
            # (the driver left ACTIVE behind the loop's back): stop supervising blind.
            return limit_trip(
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
            return limit_trip(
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
            return sensor_trip(self.channel_names, self._ranges, vals, t_s, cycle)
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
            return limit_trip(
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
            return limit_trip(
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
            return motion_trip(
                self.rig.actuators,
                ev,
                ea,
                self._velocity_list,
                self._accel_list,
                t_s=t_s,
                cycle=cycle,
            )
        force = [vals[i] for i in self._force_list]
        excess = [abs(f) - lim for f, lim in zip(force, self._force_limit_list, strict=True)]
        j = excess.index(max(excess))
        if abs(force[j]) > self._force_limit_list[j]:
            act = self.rig.actuators[j]
            return limit_trip(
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
            return limit_trip(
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
