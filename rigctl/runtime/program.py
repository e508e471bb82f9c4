"""The commanded sequence of one run, checked as a whole: ramp in, drive,
ramp out, and the segments that join a moving drive end or a trip to rest
(re-exported by :mod:`rigctl.runtime.safety`, which documents the rules).

:func:`build_program` assembles what the loop will command, from the
actuators' start position to home, and :func:`check_program` checks every
sample of it with the definitions of :func:`~rigctl.runtime.preflight.limit_violation`
(the drive's own), so the joins between the ramps and the drive are checked
too. A minimum-jerk ramp starts and ends at rest; a drive whose end moves
at ``v`` makes a velocity step of about ``v`` there, i.e. an acceleration of
``v * fs`` in one sample (500 m/s^2 for 0.5 m/s at 1 kHz).

:func:`stop_segment` brings one actuator from a position and a velocity to
rest within its velocity and acceleration limits: the joining segment of the
``"ramp"`` join policy (and, time-reversed, its start from rest) and the
first part of :func:`trip_ramp`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import DriveJoinError, DriveLimitError, InputError
from rigctl.runtime.preflight import LIMIT_RTOL, Positions, limit_violation, ramp

if TYPE_CHECKING:
    from rigctl.config import ActuatorConfig, RigConfig

__all__ = [
    "JOIN_POLICIES",
    "Program",
    "build_program",
    "check_program",
    "longest_trip_rows",
    "stop_segment",
    "trip_ramp",
]

logger = logging.getLogger(__name__)

#: ``"refuse"``: a drive end that is not at rest is refused. ``"ramp"``: it
#: is joined to rest by :func:`stop_segment`.
JOIN_POLICIES = ("refuse", "ramp")
# Peak |s'| of the minimum-jerk step s(x) = 10x^3 - 15x^4 + 6x^5 on [0, 1].
_MJ_PEAK_SLOPE = 1.875
# Tries at matching the drive's end acceleration, each 25 % longer.
_MATCH_TRIES = 8


# ---------------------------------------------------------------- stop segment


def _smooth_velocity(v: float, a0: float, m: int, fs: float) -> np.ndarray:
    """Velocities u_1..u_m (m/s) from u_0 = v to rest: ``v (1 - s(j/m))``
    plus, to start at acceleration ``a0``, ``c h(j/m)`` with h(x) = x (1 - x)^3
    (h(0) = 0, h'(0) = 1; h, h', h'' zero at 1) and ``c`` such that the first
    step is exactly ``(u_1 - v) fs = a0`` (``c`` is about ``a0 m / fs``)."""
    x = np.arange(1, m + 1) / m
    s = x**3 * (10.0 + x * (-15.0 + 6.0 * x))
    u = v * (1.0 - s)
    if a0 and m >= 2:
        h = x * (1.0 - x) ** 3
        u += (a0 / fs + v * s[0]) / h[0] * h
    u[-1] = 0.0
    return u


def _within(u: np.ndarray, v: float, act: ActuatorConfig, fs: float) -> bool:
    """Whether velocities u (following u_0 = v) meet the velocity limit and,
    by their differences, the acceleration limit (the pre-flight tolerance)."""
    if np.abs(u).max() > act.velocity_m_s * (1 + LIMIT_RTOL):
        return False
    steps = np.abs(np.diff(u, prepend=v)) * fs
    return bool(steps.max() <= act.acceleration_m_s2 * (1 + LIMIT_RTOL))


def _in_stroke(y: np.ndarray, act: ActuatorConfig) -> bool:
    return bool(np.abs(y - act.home_m).max() <= act.stroke_m)


def stop_segment(
    position: float,
    velocity: float,
    act: ActuatorConfig,
    fs: float,
    *,
    acceleration: float | None = None,
) -> np.ndarray:
    """Setpoints that bring one actuator from ``position`` moving at
    ``velocity`` to rest, within its velocity and acceleration limits.

    The segment follows a sample ``position`` reached at ``velocity``
    (its first difference times ``fs``); its first row is the next sample
    and its last two rows are equal (at rest), so a minimum-jerk ramp can
    follow. In the pre-flight definitions (first and second differences),
    the whole sequence ``..., position, segment`` stays within the limits
    when ``|velocity|`` does.

    The velocity falls along a minimum-jerk profile ``v (1 - s(t / T))``
    with the shortest ``T`` the acceleration limit allows (``T = 1.875
    |v| / a_max``; it travels ``v T / 2 = 0.94 v^2 / a_max``). With
    ``acceleration`` it also starts at that acceleration (the drive's own
    at its end, so the commanded acceleration is continuous), lengthened as
    needed to stay within the limits; when no such segment fits, or it
    leaves the stroke, the acceleration is not matched (the limits have no
    jerk term). Where even that would leave the stroke, the velocity falls
    at the acceleration limit instead: the shortest stop there is (``v^2 /
    2 a_max``). A result outside the stroke is returned all the same (the
    caller decides: :func:`build_program` refuses, :func:`trip_ramp` logs).

    Parameters
    ----------
    position : float
        The last setpoint (m).
    velocity : float
        The velocity it was reached at (m/s), within the actuator's limit.
    act : ActuatorConfig
        Limits: ``velocity_m_s``, ``acceleration_m_s2``, stroke about ``home_m``.
    fs : float
        Sample rate (Hz).
    acceleration : float, optional
        The acceleration to start at (m/s^2); None: not matched.

    Returns
    -------
    numpy.ndarray, shape (m,)
        Setpoints (m); empty when ``velocity`` is 0.
    """
    v = float(velocity)
    if v == 0.0:
        return np.zeros(0)
    a_max = float(act.acceleration_m_s2)
    m0 = max(1, math.ceil(_MJ_PEAK_SLOPE * abs(v) * fs / a_max - 1e-9))
    candidates = []
    if acceleration:
        m = m0
        for _ in range(_MATCH_TRIES):
            candidates.append(_smooth_velocity(v, float(acceleration), m, fs))
            m = math.ceil(m * 1.25) + 1
    # Unmatched: each step of u is |v| (s((j)/m) - s((j-1)/m)) <= |v| 1.875 / m <= a_max / fs.
    candidates.append(_smooth_velocity(v, 0.0, m0, fs))
    for u in candidates:
        if _within(u, v, act, fs):
            y = position + np.cumsum(u) / fs
            if _in_stroke(y, act):
                return y
    # The fastest stop: |u| falls by a_max / fs every sample, then to 0 (a smaller step).
    step = a_max / fs
    n = math.ceil(abs(v) / step - 1e-12) - 1
    u = np.append(v - math.copysign(step, v) * np.arange(1, n + 1), 0.0)
    return position + np.cumsum(u) / fs


def _start_segment(
    position: float, velocity: float, act: ActuatorConfig, fs: float, acceleration: float | None
) -> np.ndarray:
    """Setpoints from rest that arrive at ``position`` with ``velocity``
    (the forward difference of the drive's first samples): the time reverse
    of a stop from ``position`` at ``-velocity`` (the second difference, and
    so the acceleration, keeps its sign under time reversal)."""
    return stop_segment(position, -velocity, act, fs, acceleration=acceleration)[::-1]


def _stack(columns: list[np.ndarray], rest: np.ndarray, *, before: bool) -> np.ndarray:
    """One segment per actuator padded to a common length with its rest
    value (before the segment for a start, after it for a stop)."""
    n = max(len(c) for c in columns)
    out = np.empty((n, len(columns)))
    for j, c in enumerate(columns):
        pad = np.full(n - len(c), rest[j] if not len(c) else (c[0] if before else c[-1]))
        out[:, j] = np.concatenate([pad, c] if before else [c, pad])
    return out


def longest_trip_rows(rig: RigConfig) -> int:
    """An upper bound on the rows of a :func:`trip_ramp` from anywhere in a
    checked program (the stop from the velocity limit, then a ramp home
    across the whole stroke)."""
    fs = float(rig.sample_rate_hz)
    stop = max(
        math.ceil(_MJ_PEAK_SLOPE * a.velocity_m_s * fs / a.acceleration_m_s2) + 1
        for a in rig.actuators
    )
    home = np.array([a.home_m for a in rig.actuators])
    edge = home + np.array([a.stroke_m for a in rig.actuators])
    return stop + len(ramp(rig, edge, home))


def trip_ramp(rig: RigConfig, setpoint: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """The setpoints after a trip or an abort: from the last commanded
    ``setpoint``, reached from ``previous`` one cycle before (so moving at
    ``(setpoint - previous) * fs``), each actuator stops within its limits
    (:func:`stop_segment`, the acceleration not matched: a trip stops as
    soon as the limits allow), then a minimum-jerk ramp takes them home.

    Called once, when the trip happens, in the real-time loop; allocates
    only the rows it returns and their stop segments (tens of rows).

    Returns
    -------
    numpy.ndarray, shape (n, n_actuators)
        The rows to command after ``setpoint``; the last one is home.
    """
    fs = float(rig.sample_rate_hz)
    cols = []
    for j, act in enumerate(rig.actuators):
        seg = stop_segment(
            float(setpoint[j]), (float(setpoint[j]) - float(previous[j])) * fs, act, fs
        )
        if seg.size and not _in_stroke(seg, act):
            # Not for a checked program: its own continuation stops within the stroke,
            # and the fastest stop goes no further (see stop_segment).
            logger.error(
                "trip ramp of actuator %r leaves the stroke (to %.6g m)",
                act.name,
                float(seg[np.argmax(np.abs(seg - act.home_m))]),
            )
        cols.append(seg)
    home = np.array([a.home_m for a in rig.actuators])
    sp = np.asarray(setpoint, dtype=np.float64)
    if max(len(c) for c in cols) == 0:
        return ramp(rig, sp, home)[1:]
    stop = _stack(cols, sp, before=False)
    return np.concatenate([stop, ramp(rig, stop[-1], home)[1:]])


# --------------------------------------------------------------------- program


@dataclass(frozen=True)
class Program:
    """What the loop commands in one run, cycle by cycle.

    Attributes
    ----------
    setpoints : numpy.ndarray, shape (n, n_actuators)
        Ramp in (from the start position), drive, ramp out (to home), m.
    drive_start, drive_end : int
        Rows of drive sample 0 and one past the last drive sample.
    join : str
        The join policy it was built with.
    join_in_rows, join_out_rows : int
        Rows of the segments that join a moving drive start (the end of the
        ramp in) and a moving drive end (the start of the ramp out) to rest;
        0 where the drive end is at rest.
    """

    setpoints: np.ndarray
    drive_start: int
    drive_end: int
    join: str = "refuse"
    join_in_rows: int = 0
    join_out_rows: int = 0

    @property
    def ramp_in_rows(self) -> int:
        return self.drive_start

    @property
    def ramp_out_rows(self) -> int:
        return len(self.setpoints) - self.drive_end

    def join_summary(self, fs: float) -> dict[str, Any]:
        """``{"policy", "join_in_s", "join_out_s"}`` for summaries (s)."""
        return {
            "policy": self.join,
            "join_in_s": self.join_in_rows / fs,
            "join_out_s": self.join_out_rows / fs,
        }


def _end_state(drive: np.ndarray, end: str, fs: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity (m/s) and acceleration (m/s^2) at a drive end, by the
    differences of its two or three outermost samples (start: forward, end:
    backward), per actuator; zero where the drive is too short."""
    x = drive if end == "end" else drive[::-1]
    n = len(x)
    # at the start, time runs backwards: the velocity is the negated forward difference
    v = (x[-1] - x[-2]) * fs if n >= 2 else np.zeros(x.shape[1])
    a = (x[-1] - 2 * x[-2] + x[-3]) * fs * fs if n >= 3 else np.zeros(x.shape[1])
    return (v if end == "end" else -v), a


def _join_breaks(rig: RigConfig, window: np.ndarray, fs: float) -> list[tuple[int, Any]]:
    """(actuator index, violation) for every actuator whose sequence across
    a join (a few samples either side) breaks a limit."""
    out = []
    for j, act in enumerate(rig.actuators):
        found = limit_violation(window[:, j], act, fs)
        if found is not None:
            out.append((j, found))
    return out


def _join_error(
    rig: RigConfig, j: int, end: str, *, velocity: float, found: Any, time_s: float
) -> DriveJoinError:
    act = rig.actuators[j]
    fs = float(rig.sample_rate_hz)
    quantity, _, value, limit = found
    unit = "m/s^2" if quantity == "acceleration" else "m/s"
    side = "ramp in ends" if end == "start" else "ramp out starts"
    return DriveJoinError(
        f"drive channel {act.drive_channel!r} {end}s moving at {velocity:.3g} m/s "
        f"(t = {time_s:.6g} s): the {side} at rest, so the join would command "
        f"{value:.3g} {unit}, limit +/-{limit:g} {unit}. A drive must {end} at rest: "
        f"here |velocity| <= about {act.acceleration_m_s2 / fs:.3g} m/s (acceleration "
        f"limit / sample rate). Fade the drive's {end}, or join it with a ramp within "
        f'the limits (--join ramp, or safety.join = "ramp")',
        channel=act.drive_channel,
        time_s=time_s,
        value=value,
        limit=limit,
        end=end,
        velocity_m_s=velocity,
    )


def _stroke_error(
    rig: RigConfig,
    j: int,
    end: str,
    *,
    velocity: float,
    position: float,
    seg: np.ndarray,
    time_s: float,
) -> DriveJoinError:
    act = rig.actuators[j]
    far = float(seg[np.argmax(np.abs(seg - act.home_m))])
    how = (
        "stopping it within the acceleration limit would take it to"
        if end == "end"
        else "a start from rest within the acceleration limit would have to begin at"
    )
    return DriveJoinError(
        f"drive channel {act.drive_channel!r} {end}s moving at {velocity:.3g} m/s at "
        f"{position:.6g} m (t = {time_s:.6g} s): {how} {far:.6g} m, outside home "
        f"{act.home_m:g} +/- {act.stroke_m:g} m (acceleration limit "
        f"{act.acceleration_m_s2:g} m/s^2). The drive must {end} at rest or further "
        f"from the end of the stroke",
        channel=act.drive_channel,
        time_s=time_s,
        value=far,
        limit=act.stroke_m,
        end=end,
        velocity_m_s=velocity,
    )


def build_program(
    rig: RigConfig,
    drive: np.ndarray,
    start_position: Positions,
    *,
    join: str = "refuse",
    start_time: float = 0.0,
) -> Program:
    """The whole commanded sequence of a run, checked.

    Parameters
    ----------
    rig : RigConfig
    drive : numpy.ndarray, shape (n_samples, n_actuators)
        Setpoints (m) that passed :func:`~rigctl.runtime.preflight.validate_drive`.
    start_position : sequence of float
        Where the actuators are (m): the ramp in starts there.
    join : {"refuse", "ramp"}
        What to do with a drive end that is not at rest (see
        :mod:`rigctl.runtime.safety`, "Joins").
    start_time : float
        The drive's start time (s), for the messages.

    Raises
    ------
    DriveJoinError
        A drive end that is not at rest, with ``join="refuse"``; or whose
        joining segment would leave the stroke.
    DriveLimitError
        Any other sample of the sequence over a limit.
    InputError
        An unknown join policy.
    """
    if join not in JOIN_POLICIES:
        raise InputError(f"join must be one of {', '.join(JOIN_POLICIES)}, got {join!r}")
    fs = float(rig.sample_rate_hz)
    drive = np.asarray(drive, dtype=np.float64)
    start = np.asarray(start_position, dtype=np.float64)
    home = np.array([a.home_m for a in rig.actuators])
    n = len(drive)
    times = {"start": start_time, "end": start_time + (n - 1) / fs}
    ramp_in = ramp(rig, start, drive[0])[:-1]
    ramp_out = ramp(rig, drive[-1], home)[1:]
    seg_in = np.zeros((0, len(home)))
    seg_out = np.zeros((0, len(home)))
    for end in ("start", "end"):
        # The at-rest rule: the sequence across the join, in the drive's own
        # definitions, stays within every limit (drive centres next to the join
        # included: they are second differences across it too).
        window = (
            np.concatenate([ramp_in[-2:], drive[:3]])
            if end == "start"
            else np.concatenate([drive[-3:], ramp_out[:2]])
        )
        breaks = _join_breaks(rig, window, fs)
        if not breaks:
            continue
        velocity, acceleration = _end_state(drive, end, fs)
        if join == "refuse":
            j, found = breaks[0]
            raise _join_error(
                rig, j, end, velocity=float(velocity[j]), found=found, time_s=times[end]
            )
        position = drive[0] if end == "start" else drive[-1]
        cols = []
        for j, act in enumerate(rig.actuators):
            if end == "end":
                seg = stop_segment(position[j], velocity[j], act, fs, acceleration=acceleration[j])
            else:
                seg = _start_segment(position[j], velocity[j], act, fs, acceleration[j])
            if seg.size and not _in_stroke(seg, act):
                raise _stroke_error(
                    rig,
                    j,
                    end,
                    velocity=float(velocity[j]),
                    position=float(position[j]),
                    seg=seg,
                    time_s=times[end],
                )
            cols.append(seg)
        if end == "start":
            seg_in = _stack(cols, position, before=True)
            ramp_in = np.concatenate([ramp(rig, start, seg_in[0])[:-1], seg_in])
        else:
            seg_out = _stack(cols, position, before=False)
            ramp_out = np.concatenate([seg_out, ramp(rig, seg_out[-1], home)[1:]])
    program = Program(
        np.concatenate([ramp_in, drive, ramp_out]),
        len(ramp_in),
        len(ramp_in) + n,
        join,
        len(seg_in),
        len(seg_out),
    )
    check_program(rig, program, start_time=start_time)
    return program


def check_program(rig: RigConfig, program: Program, *, start_time: float = 0.0) -> None:
    """Check every commanded sample of ``program`` (stroke, velocity and
    acceleration, as :func:`~rigctl.runtime.preflight.limit_violation` defines them).

    Raises
    ------
    DriveJoinError
        At a join of a ramp with a drive end that is not at rest.
    DriveLimitError
        Anywhere else; the message names the channel, the part of the run
        (ramp in, drive, ramp out, with the drive time) and the value.
    """
    fs = float(rig.sample_rate_hz)
    x = program.setpoints
    a, b = program.drive_start, program.drive_end
    for j, act in enumerate(rig.actuators):
        found = limit_violation(x[:, j], act, fs)
        if found is None:
            continue
        quantity, i, value, limit = found
        t = start_time + (i - a) / fs  # drive time; negative in the ramp in
        if i in (a - 1, a) or i in (b - 1, b):
            end = "start" if i in (a - 1, a) else "end"
            velocity, _ = _end_state(x[a:b], end, fs)
            raise _join_error(
                rig,
                j,
                end,
                velocity=float(velocity[j]),
                found=found,
                time_s=start_time + (0 if end == "start" else b - 1 - a) / fs,
            )
        part = "ramp in" if i < a else "drive" if i < b else "ramp out"
        unit = {"stroke": "m", "velocity": "m/s", "acceleration": "m/s^2"}[quantity]
        raise DriveLimitError(
            f"the commanded sequence of channel {act.drive_channel!r} exceeds the {quantity} "
            f"limit in the {part} (t = {t:.6g} s of drive time): {value:.6g} {unit}, limit "
            f"+/-{limit:g} {unit}",
            channel=act.drive_channel,
            time_s=t,
            value=value,
            limit=limit,
        )
