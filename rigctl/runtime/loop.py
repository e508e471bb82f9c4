"""The real-time drive loop: one owner of time that sends setpoints and reads
measurements every cycle, lets the supervisor check each cycle, and hands
sample blocks to non-real-time consumers (recording, monitoring, display).

Design (after ros2_control's controller manager):

* **Clocks.** The loop's time is a :class:`Clock` (real time, hardware
  timed or virtual, :mod:`rigctl.runtime.clock`), chosen by :func:`clock_for`
  from the driver's declared :class:`~drivers.base.Capabilities`; virtual
  time on a driver that does not declare it is refused before anything moves.
* **Speculative blocks (virtual time only).** One exchange and one
  supervisor check per cycle cost ~25 us of Python per cycle, ten times the
  simulated physics. So in virtual time, with a driver that declares the
  ``rewind`` capability (``exchange_block_speculative`` / ``rewind``), the loop
  exchanges up to :data:`SPECULATIVE_ROWS` cycles of the program in one call,
  and :meth:`Supervisor.check_block <rigctl.runtime.safety.Supervisor.check_block>`
  judges them all at once. When every cycle passes, the block stands: the
  readings are bit for bit those of single exchanges, and the supervisor's
  state is what the same checks cycle by cycle leave, so nothing differs
  from the per-cycle run. When any cycle would trip (or an abort is pending,
  or a frame is stale), the rig is rewound to the block's first cycle and the
  block is replayed one cycle at a time through the ordinary path, which
  finds the trip at the very cycle the per-cycle loop finds it and starts
  the trip ramp on the next one. Hence the guarantees hold unchanged: every
  sample is checked, a trip is raised at the same cycle (within two cycles of
  the fault) and followed by the same ramp, and no setpoint the rig honours
  ever differs from the per-cycle run's. (Merely exchanging blocks without
  rewinding would not do: the rest of a block would be played after the
  trip, a step away from the ramp home.) An abort request is applied at the
  first cycle of the block in which it is seen: in virtual time an abort from
  another thread has no defined cycle anyway. Real hardware cannot rewind, so
  the wall clock, and any driver that does not declare ``rewind``, take the
  per-cycle path.
* **No allocation or locks in the cycle.** The whole program of setpoints
  (ramp in, drive, ramp out) and all result buffers are built before the
  first cycle; ``gc.freeze()`` then ``gc.disable()`` for the run (re-enabled
  after); CPU pinning and SCHED_FIFO are tried for a real-time clock and
  quietly skipped when not permitted. The GIL has no priority inheritance,
  so for a real-time run the switch interval is cut to 100 us and the
  consumers' worker threads ask for a SCHED_FIFO priority just below the
  loop's (they sleep nearly all the time).
* **Start-up before the schedule.** Cycle 0 must be on time: a stall where
  motion begins outlasted the CAN heartbeat timeout. So the garbage
  collection of a real-time run (tens to hundreds of ms in a big process,
  holding the GIL) and the response buffer come before the pre-motion reads
  start their schedule; after the reads (the rig held) the ramp in is built
  and the consumers start (they are told where the drive begins: opening a
  recording the first time costs up to hundreds of ms), and only then does
  the motion schedule start, with nothing between it and cycle 0.
  :attr:`LoopResult.lateness_s` records every cycle's lateness.
* **Consumers.** A :class:`BlockConsumer` owns a bounded queue and a worker
  thread. Every ``block_period_s`` the loop calls :meth:`BlockConsumer.offer`,
  which copies the block into one of the consumer's preallocated slots and
  appends it to a deque (atomic, lock-free under the GIL) or, when the queue
  is full, drops it and counts the drop; the loop never waits.
* **Separable.** The loop does not create, configure or close the driver: it
  needs one that is INACTIVE, activates it for the run and leaves it INACTIVE
  (or FAULT after a trip), so a long-running service can keep the rig at rest
  between jobs.
"""

from __future__ import annotations

import gc
import sys
import time
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from drivers.base import State
from rigctl.errors import DriveLimitError, DriverStateError, SafetyError
from rigctl.runtime.blocks import BlockConsumer, RunInfo, SampleBlock
from rigctl.runtime.clock import (
    Clock,
    HardwareClock,
    RealTimeClock,
    VirtualClock,
    clock_for,
    enter_realtime,
    leave_realtime,
)
from rigctl.runtime.premotion import PRE_MOTION_S, read_at_rest
from rigctl.runtime.safety import (
    Supervisor,
    TripRecord,
    build_program,
    longest_trip_rows,
    trip_ramp,
    validate_drive,
)
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from collections.abc import Sequence

    from drivers.base import RigDriver
    from rigctl.config import RigConfig
from rigctl.runtime.results import LoopResult, TimingStats

__all__ = [
    "PRE_MOTION_S",
    "BlockConsumer",
    "Clock",
    "DriveLoop",
    "HardwareClock",
    "LoopResult",
    "RealTimeClock",
    "RunInfo",
    "SampleBlock",
    "TimingStats",
    "VirtualClock",
    "clock_for",
]

#: GIL switch interval during a real-time run (s).
REALTIME_SWITCH_INTERVAL_S = 1e-4
_PHASES = ("ramp_in", "drive", "ramp_out", "trip_ramp")
#: Cycles per speculative block in virtual time (0.5 s at 1 kHz): long
#: enough to spread the fixed cost (~0.2 ms) of a block exchange and a block
#: check (250 rows: ~10 % slower, 1000: ~5 % faster), short enough that the
#: replay after a trip (at most this many single cycles) costs a few ms.
SPECULATIVE_ROWS = 500


# ------------------------------------------------------------------------ loop


class DriveLoop:
    """Runs validated drives through a driver, one cycle per sample.

    Parameters
    ----------
    rig : RigConfig
    driver : RigDriver
        INACTIVE when :meth:`run` is called; it is activated for the motion and
        left INACTIVE afterwards, or in FAULT after a trip (reset it before the
        next run). After an abort it is left INACTIVE.
    supervisor : Supervisor, optional
        Default: a new one for ``rig``.
    clock : {"virtual", "realtime"} or Clock, optional
        Chosen from the driver's capabilities by :func:`clock_for` (default:
        virtual time for a driver that declares ``virtual_time``, its own
        clock for a hardware-timed one, the wall clock otherwise).
    consumers : sequence of BlockConsumer
    block_period_s : float, optional
        Time per block handed to consumers (s); default ``rig.monitoring.block_period_s``.
    realtime_priority : int or None
        SCHED_FIFO priority to ask for with a real-time clock (None: do not ask).
    metadata : dict, optional
        Passed to the consumers in :class:`RunInfo`.
    speculative_rows : int, optional
        Cycles per speculative block in virtual time with a driver that
        declares ``rewind``; default :data:`SPECULATIVE_ROWS`, 0 or 1
        for one exchange per cycle. Ignored otherwise. The run is the same
        bit for bit either way (see "Speculative blocks" in the module notes).

    Raises
    ------
    CapabilityError
        The driver cannot run on the requested clock (raised here, before the
        driver is touched: nothing moved).
    """

    def __init__(
        self,
        rig: RigConfig,
        driver: RigDriver,
        *,
        supervisor: Supervisor | None = None,
        clock: Clock | None = None,
        consumers: Sequence[BlockConsumer] = (),
        block_period_s: float | None = None,
        realtime_priority: int | None = 10,
        metadata: dict[str, Any] | None = None,
        speculative_rows: int | None = None,
    ) -> None:
        self.rig = rig
        self.driver = driver
        self.supervisor = supervisor or Supervisor(rig)
        self.clock = clock = clock_for(driver, clock)
        self.consumers = tuple(consumers)
        period = rig.monitoring.block_period_s if block_period_s is None else block_period_s
        self.block_rows = max(1, round(period * rig.sample_rate_hz))
        self.realtime_priority = realtime_priority
        self.metadata = dict(metadata or {})
        rewindable = driver.capabilities.rewind and isinstance(clock, VirtualClock)
        rows = SPECULATIVE_ROWS if speculative_rows is None else int(speculative_rows)
        #: Cycles per speculative block (0: one exchange per cycle), see the module notes.
        self.speculative_rows = rows if rewindable and rows >= 2 else 0

    def request_abort(self, reason: str = "operator abort", source: str = "operator") -> None:
        """Thread-safe: stop the running drive with a ramp to home."""
        self.supervisor.request_abort(reason, source)

    # -- helpers (not real time) ------------------------------------------------------

    def _event(self, event: dict[str, Any]) -> None:
        for c in self.consumers:
            c.offer_event(event)

    # -- the run ----------------------------------------------------------------------

    def run(self, drive: np.ndarray, *, join: str | None = None) -> LoopResult:
        """Ramp in, play ``drive``, ramp out (or ramp home after a trip).

        Parameters
        ----------
        drive : numpy.ndarray, shape (n_samples, n_actuators)
            Setpoints (m) in the order of ``rig.actuators``, at the rig's rate.
            They are checked again by :func:`rigctl.runtime.safety.validate_drive`,
            and the whole commanded sequence from the measured start position
            by :func:`rigctl.runtime.safety.build_program` (whoever calls the loop,
            nothing moves on a bad drive or a join that breaks a limit).
        join : {"refuse", "ramp"}, optional
            Join policy for a drive end that is not at rest; default
            ``rig.safety.join``.

        Raises
        ------
        DriverStateError
            When the driver is not INACTIVE.
        DriveLimitError
            When the drive breaks a limit (nothing has moved).
        SafetyError
            When the driver reports a fault, or an actuator is outside its
            stroke, before motion (nothing has moved).
        """
        rig, driver, sup, clock = self.rig, self.driver, self.supervisor, self.clock
        if driver.state is not State.INACTIVE:
            raise DriverStateError(
                f"driver {driver.driver_name!r} is {driver.state.name}; the loop needs it "
                f"INACTIVE (configured; reset() it after a fault)"
            )
        drive = np.ascontiguousarray(drive, dtype=np.float64)
        if drive.ndim != 2 or drive.shape[1] != len(rig.actuators):
            raise DriveLimitError(
                f"drive setpoints must have shape (n_samples, {len(rig.actuators)}) for "
                f"actuators {', '.join(a.name for a in rig.actuators)}, got {drive.shape}"
            )
        validate_drive(
            rig, TimeHistory(rig.sample_rate_hz, rig.drive_channels, drive, allow_nonfinite=True)
        )
        fs = float(rig.sample_rate_hz)
        period = 1.0 / fs
        home = np.array([a.home_m for a in rig.actuators])
        response = np.full((len(drive), len(driver.channels)), np.nan)
        if clock.realtime:
            # A full collection costs tens of ms or more in a big process and
            # holds the GIL throughout: before any schedule starts (see
            # "Start-up before the schedule"); not in virtual time, where no
            # deadline is at stake. Nothing is collected during the run (below).
            gc.collect()
        clock.start(period)  # the pre-motion reads' schedule
        last_values, last_ts, start_pos, static = read_at_rest(rig, driver, clock, sup, home)
        sup.static_load_n[:] = static

        # The whole commanded sequence from where the actuators are, checked
        # before activation: a refusal here moves nothing.
        prog = build_program(rig, drive, start_pos, join=join or rig.safety.join)
        program = prog.setpoints
        drive_start, drive_end = prog.drive_start, prog.drive_end
        n_max = len(program) + longest_trip_rows(rig)
        lateness = np.zeros(n_max)
        compute = np.zeros(n_max)
        blk = SampleBlock(self.block_rows, len(driver.channels), len(rig.actuators), fs)
        info = RunInfo(
            rig.name,
            fs,
            tuple(rig.measured_channels()),
            tuple(rig.setpoint_channels()),
            self.block_rows,
            {**self.metadata, "drive_start_s": drive_start * period},
            worker_priority=(
                max(1, self.realtime_priority - 1)
                if clock.realtime and self.realtime_priority is not None
                else None
            ),
        )
        started: list[BlockConsumer] = []
        try:
            for c in self.consumers:
                c.start(info)
                started.append(c)
        except BaseException:
            for c in started:
                c.finish({"error": "run not started: a consumer failed to start"})
            raise

        trip: TripRecord | None = None
        source = program
        bounds = (drive_start, drive_end, len(program))
        phase_i = 0  # ramp() has >= 2 rows, so the ramp in has >= 1
        k = cycle = 0
        gc.freeze()
        gc_was_enabled = gc.isenabled()
        gc.disable()
        saved = (
            enter_realtime(self.realtime_priority)
            if clock.realtime and self.realtime_priority is not None
            else (None, None, "virtual time" if not clock.realtime else "normal scheduling")
        )
        switch_interval = sys.getswitchinterval()
        if clock.realtime:
            # A consumer thread keeps the GIL up to the switch interval (5 ms by
            # default) after the loop asks for it: shorten it for the run.
            sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
        # The motion schedule starts here, with nothing left between it and
        # cycle 0: the start-up above (the consumers' start, a module imported
        # or a file opened the first time) never makes the first cycles late.
        clock.start(period)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        try:
            sup.arm(last_values, program[0], clock.now(), last_ts, rest_position=start_pos)
            if sup.abort_requested:
                # An abort that came before motion (e.g. a remote abort between
                # jobs) stops the run here: the driver is never activated.
                trip = sup.check(last_values, last_ts, 0, program[0], 0.0, cycle=0)
                if trip is None:  # check() reports a pending abort first, always
                    raise SafetyError("a pending abort was not reported by the supervisor")
                source = program[:0]
                self._event(trip.to_event())
            else:
                driver.activate()
                self._event({"type": "state", "time_s": 0.0, "reason": _PHASES[phase_i]})
            blk.phase = _PHASES[phase_i]
            blk.start_time = 0.0
            # bound methods and buffers in locals: the per-cycle path below
            # is the real-time one, where every attribute lookup counts
            perf, wait, now, exchange, check = (
                time.perf_counter,
                clock.wait,
                clock.now,
                driver.exchange,
                sup.check,
            )
            blk_values, blk_setpoints = blk._values, blk._setpoints
            spec = self.speculative_rows
            if spec:
                spec_values = np.zeros((spec, len(driver.channels)))
                spec_stamps = np.zeros(spec)
                spec_status = np.zeros(spec, dtype=np.int64)
            replay_until = 0  # cycles up to here take the per-cycle path
            while k < len(source):
                if spec and trip is None and k >= replay_until:
                    # Virtual time, a rewindable rig: see "Speculative blocks" above for why
                    # this block is the same run as one exchange per cycle.
                    m = min(spec, bounds[phase_i] - k)
                    if m >= 2:
                        t_start = perf()
                        sp_blk = source[k : k + m]
                        vals = spec_values[:m]
                        snap = driver.exchange_block_speculative(
                            sp_blk, vals, spec_stamps[:m], spec_status[:m]
                        )
                        # speculative blocks run in virtual time only (__init__)
                        vclock = cast(VirtualClock, clock)
                        if snap is not None and sup.check_block(
                            vals, spec_stamps[:m], spec_status[:m], sp_blk, vclock.now_after(m)
                        ):
                            vclock.advance(m)
                            if phase_i == 1:
                                response[k - drive_start : k - drive_start + m] = vals
                            blk.append_rows(vals, sp_blk, spec_status[:m], cycle, self.consumers)
                            k += m
                            cycle += m
                            if phase_i < 2 and k == bounds[phase_i]:
                                blk.hand_over(self.consumers)
                                blk.start_time = cycle * period
                                phase_i += 1
                                blk.phase = _PHASES[phase_i]
                                self._event(
                                    {
                                        "type": "state",
                                        "time_s": cycle * period,
                                        "reason": _PHASES[phase_i],
                                    }
                                )
                            compute[cycle - m : cycle] = (perf() - t_start) / m
                            continue
                        if snap is not None:
                            driver.rewind(snap)
                        replay_until = k + m
                late = wait()
                t_start = perf()
                sp = source[k]
                frame = exchange(sp)
                values = frame.values
                row = blk.n
                blk_values[row] = values
                blk_setpoints[row] = sp
                blk.status |= frame.status
                blk.n = row + 1
                if phase_i == 1:
                    response[k - drive_start] = values
                if trip is None:
                    trip = check(
                        values,
                        frame.timestamp,
                        frame.status,
                        sp,
                        cycle * period,
                        cycle=cycle,
                        now_s=now(),
                    )
                    if trip is not None:
                        # From the last commanded position and velocity: stop within
                        # the limits, then smoothly home (rigctl.runtime.safety, "Trip ramp").
                        source = trip_ramp(rig, sp, source[k - 1] if k else sp)
                        if cycle + 1 + len(source) > n_max:  # not for a checked program
                            n_max = cycle + 1 + len(source)
                            lateness = np.resize(lateness, n_max)
                            compute = np.resize(compute, n_max)
                        k = -1
                        blk.hand_over(self.consumers)
                        phase_i = 3
                        blk.phase = _PHASES[3]
                        blk.start_time = (cycle + 1) * period
                        self._event(trip.to_event())
                        self._event({"type": "state", "time_s": trip.time_s, "reason": _PHASES[3]})
                k += 1
                cycle += 1
                if blk.n == self.block_rows:
                    blk.hand_over(self.consumers)
                    blk.start_time = cycle * period
                if trip is None and phase_i < 2 and k == bounds[phase_i]:
                    blk.hand_over(self.consumers)
                    blk.start_time = cycle * period
                    phase_i += 1
                    blk.phase = _PHASES[phase_i]
                    self._event(
                        {"type": "state", "time_s": cycle * period, "reason": _PHASES[phase_i]}
                    )
                lateness[cycle - 1] = late
                compute[cycle - 1] = perf() - t_start
            blk.hand_over(self.consumers)
        except BaseException as exc:
            # A bug, not a trip: hold where we are (deactivate below) and
            # still close the consumers so the recording is finished.
            for c in self.consumers:
                c.finish({"error": f"loop failed: {type(exc).__name__}: {exc}"})
            raise
        finally:
            if driver.state is State.ACTIVE:
                driver.deactivate()
            leave_realtime(saved)
            sys.setswitchinterval(switch_interval)
            if gc_was_enabled:
                gc.enable()
            gc.unfreeze()
        if trip is not None and trip.kind == "trip" and driver.state is not State.FAULT:
            # After the ramp, not before: a driver in FAULT would hold instead of ramping.
            driver.fault(f"supervisor trip: {trip.message}")
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
        played = (
            0
            if cycle == 0
            else min(len(drive), max(0, (trip.cycle + 1 if trip else len(program)) - drive_start))
        )
        timing = TimingStats.from_arrays(
            lateness[:cycle],
            compute[:cycle],
            overruns=clock.overruns,
            realtime=clock.realtime,
            wall_s=wall,
            cpu_s=cpu,
            scheduling=saved[2],
        )
        summary = {
            "samples": played,
            "cycles": cycle,
            "tripped": trip is not None,
            "trip": None if trip is None else trip.to_event(),
            "timing": timing.to_dict(),
            "drive_start_s": drive_start * period,
            "static_load_n": static.tolist(),
            "start_position_m": start_pos.tolist(),
            "join": prog.join_summary(fs),
            "dropped_blocks": sum(c.dropped for c in self.consumers),
        }
        for c in self.consumers:
            c.finish(summary)
        return LoopResult(
            response=response[:played],
            drive_samples_played=played,
            trip=trip,
            timing=timing,
            dropped_blocks=sum(c.dropped for c in self.consumers),
            ramp_in_samples=min(drive_start, cycle),
            ramp_out_samples=max(0, cycle - trip.cycle - 1) if trip else prog.ramp_out_rows,
            start_position_m=start_pos,
            static_load_n=static,
            consumer_errors={c.name: repr(c.error) for c in self.consumers if c.error},
            join=prog.join,
            join_in_samples=prog.join_in_rows,
            join_out_samples=prog.join_out_rows,
            lateness_s=lateness[:cycle].copy(),
        )
