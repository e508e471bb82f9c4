"""Playing one drive on the rig: pre-flight, ramp in, play, ramp out, record.

:func:`play_drive` is the procedure that ``rigctl play`` and drive iteration
call: it validates the drive (nothing moves on a bad one), runs it through
:class:`rigctl.runtime.loop.DriveLoop` with the safety supervisor, optionally records
the run to MCAP, and returns the response **aligned to the drive's sample 0
with the ramps cut off**: the record iteration compares with its target.

It can create and close its own driver (a one-shot command) or reuse one the
caller owns (``driver=...``, a long-running service): a reused driver is left
INACTIVE after a clean run or an abort, and in FAULT after a trip (the caller
decides when to ``reset()`` it).

The loop runs in a process of its own (:mod:`rigctl.runtime.rtprocess`)
for a real-time clock when ``play_drive`` makes the driver itself
(``process="separate"``), and in this process in virtual time or with a
driver the caller owns (``process="inline"``): virtual time stays as fast
as before, and a driver object cannot move to another process.

The clock comes from the driver's declared capabilities
(:func:`rigctl.runtime.loop.clock_for`), chosen before a driver made here is even
configured: asking virtual time of a driver that cannot run in it raises
:class:`~rigctl.errors.CapabilityError` with the rig untouched.
"""

from __future__ import annotations

import contextlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import State, create_driver
from rigctl.errors import CapabilityError, DriverStateError, InputError
from rigctl.runtime.abort import abort_on_signals
from rigctl.runtime.loop import BlockConsumer, Clock, DriveLoop, clock_for
from rigctl.runtime.record import McapRecorder
from rigctl.runtime.riglock import RigLock
from rigctl.runtime.rtprocess import PROCESS_MODES, RealtimeRunner
from rigctl.runtime.runlog import log_path_for, run_log
from rigctl.runtime.safety import (
    Supervisor,
    TripRecord,
    build_program,
    validate_drive,
)
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from collections.abc import Sequence

    from drivers.base import RigDriver
    from rigctl.config import RigConfig
    from rigctl.runtime.loop import TimingStats
    from rigctl.runtime.safety import Program

__all__ = ["PlayResult", "log_trip", "play_drive", "preflight"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlayResult:
    """Outcome of :func:`play_drive`.

    Attributes
    ----------
    response : TimeHistory
        Every measured channel during the drive only, row 0 = drive sample 0,
        ``start_time`` equal to the drive's; shorter than the drive after a
        trip. NaN where a sensor gave none.
    recording : Path or None
        The MCAP recording of the whole run (ramps included), if asked for.
    tripped : bool
        True after a trip or an abort.
    trip : TripRecord or None
    timing : TimingStats
    dropped_blocks : int
        Blocks dropped by slow consumers (a recording with gaps).
    samples : int
        Drive samples played.
    ramp_in_s, ramp_out_s : float
        Ramp durations (s), joining segments included; after a trip
        ``ramp_out_s`` is the trip ramp.
    clock : str
        ``"virtual"``, ``"realtime"`` (the loop slept to wall-clock deadlines)
        or ``"hardware"`` (a hardware-timed driver paced the loop).
    consumer_errors : dict
        Consumer name -> error, for consumers that failed (the run went on).
    join : str
        The join policy (``"refuse"`` or ``"ramp"``).
    join_in_s, join_out_s : float
        Durations (s) of the segments added to join a moving drive start
        and end to rest (within the ramps; 0 where the end is at rest).
    """

    response: TimeHistory
    recording: Path | None
    tripped: bool
    trip: TripRecord | None
    timing: TimingStats
    dropped_blocks: int
    samples: int
    ramp_in_s: float
    ramp_out_s: float
    clock: str
    consumer_errors: dict[str, str]
    join: str = "refuse"
    join_in_s: float = 0.0
    join_out_s: float = 0.0
    static_load_n: np.ndarray | None = None
    process: str = "inline"

    def to_dict(self) -> dict[str, Any]:
        """The ``rigctl play --json`` object."""
        t = self.timing
        return {
            "samples": self.samples,
            "duration_s": self.samples / self.response.sample_rate,
            "tripped": self.tripped,
            "trip": None if self.trip is None else self.trip.to_event(),
            "lateness_us": dict(t.lateness_us),
            "compute_us": dict(t.compute_us),
            "overruns": t.overruns,
            "late_over_1ms": t.late_over_1ms,
            "cycles": t.cycles,
            "dropped_blocks": self.dropped_blocks,
            "ramp_in_s": self.ramp_in_s,
            "ramp_out_s": self.ramp_out_s,
            "join": self.join,
            "join_in_s": self.join_in_s,
            "join_out_s": self.join_out_s,
            "clock": self.clock,
            "process": self.process,
            "output": None if self.recording is None else str(self.recording),
            "consumer_errors": dict(self.consumer_errors),
        }


def preflight(
    rig: RigConfig, drive: TimeHistory, *, join: str | None = None
) -> tuple[np.ndarray, Program]:
    """Everything that can be checked before a driver is configured.

    :func:`~rigctl.runtime.safety.validate_drive`, then the whole commanded sequence
    as the loop will build it (:func:`~rigctl.runtime.safety.build_program`) from
    home, where a rig normally rests: the joins of the drive's ends with the
    ramps do not depend on where the ramp in starts. The loop builds and
    checks it again from the measured start position before activation.

    Returns
    -------
    setpoints : numpy.ndarray, shape (n_samples, n_actuators)
        The drive in the order of ``rig.actuators`` (m).
    program : Program
        The sequence from home.

    Raises
    ------
    DriveLimitError
        As :func:`play_drive`.
    """
    setpoints = validate_drive(rig, drive)
    home = [a.home_m for a in rig.actuators]
    program = build_program(
        rig, setpoints, home, join=join or rig.safety.join, start_time=drive.start_time
    )
    return setpoints, program


def play_drive(
    rig: RigConfig,
    drive: TimeHistory,
    *,
    driver: RigDriver | None = None,
    clock: str | Clock | None = None,
    output: str | Path | None = None,
    consumers: Sequence[BlockConsumer] = (),
    progress: BlockConsumer | None = None,
    supervisor: Supervisor | None = None,
    handle_signals: bool = True,
    metadata: dict[str, Any] | None = None,
    join: str | None = None,
    process: str | None = None,
    runner: RealtimeRunner | None = None,
) -> PlayResult:
    """Validate, ramp in, play, ramp out; record; return the response.

    Parameters
    ----------
    rig : RigConfig
    drive : TimeHistory
        One channel per actuator drive channel (m), at the rig's sample rate.
    driver : RigDriver, optional
        A driver to reuse (UNCONFIGURED ones are configured; it is not
        closed). Default: one made from ``rig.driver``, closed afterwards.
    clock : {"virtual", "realtime"} or Clock, optional
        See :func:`rigctl.runtime.loop.clock_for`; default: virtual time for a driver
        that declares it, the driver's own clock for a hardware-timed one, the
        wall clock otherwise.
    output : path, optional
        MCAP file to record the whole run to; the run's log (settings,
        warnings, the trip) is written beside it, ``OUT.log`` for ``OUT.mcap``
        (:mod:`rigctl.runtime.runlog`).
    consumers : sequence of BlockConsumer
        More receivers of the sample blocks (e.g. a Zenoh publisher).
    progress : BlockConsumer, optional
        A display such as :class:`rigctl.cli.progress.ProgressDisplay`.
    supervisor : Supervisor, optional
        To call ``request_abort`` on from elsewhere while the drive plays.
    handle_signals : bool
        Turn SIGINT/SIGTERM into a controlled abort while playing (main
        thread only).
    join : {"refuse", "ramp"}, optional
        What to do with a drive end that is not at rest (see
        :mod:`rigctl.runtime.safety`, "Joins"); default ``rig.safety.join``.
    process : {"separate", "inline"}, optional
        Where the loop runs: ``"separate"`` in a real-time process of its own
        (:class:`~rigctl.runtime.rtprocess.RealtimeRunner`, which creates the
        driver there; not with ``driver=``), ``"inline"`` in this one. Default:
        separate for a real-time (or hardware) clock when no driver is given
        and the driver is not ``process_bound``, inline otherwise.
        ``supervisor`` then only passes aborts on.
    runner : RealtimeRunner, optional
        A started runner whose real-time process holds the rig (a service):
        the loop runs there (``process="separate"``); not with ``driver=``;
        no rig lock is taken (the runner's owner holds it).

    Raises
    ------
    CapabilityError
        The driver cannot run on the requested clock; a driver made here was
        not configured, a reused one not activated.
    DriveLimitError
        Pre-flight refused the drive (:class:`~rigctl.errors.DriveJoinError`
        for an end that is not at rest); the driver was not activated.
    DriverStateError
        A reused driver in FAULT (reset it first) or ACTIVE.
    RigBusyError
        No ``driver`` given and the rig is open in another process (its lock
        is held, :mod:`rigctl.runtime.riglock`); nothing was touched.
    SafetyError
        The driver reported a fault before motion; nothing moved.
    RealtimeProcessError
        The real-time process died during the run (the recording is closed).
    InputError
        An unknown ``process``, or ``"separate"`` with ``driver=``.
    """
    join = join or rig.safety.join
    if process is not None and process not in PROCESS_MODES:
        raise InputError(f"process must be one of {', '.join(PROCESS_MODES)}, got {process!r}")
    if process == "separate" and driver is not None:
        raise InputError(
            "process='separate' creates the driver in the real-time process (a rig is opened "
            "by one process only): pass no driver, or use process='inline'"
        )
    if runner is not None and (driver is not None or process == "inline"):
        raise InputError(
            "runner= plays in the runner's real-time process: pass no driver and no "
            "process='inline'"
        )
    setpoints, _ = preflight(rig, drive, join=join)
    log = contextlib.nullcontext() if output is None else run_log(log_path_for(output), mode="w")
    with log:
        return _play(
            rig,
            drive,
            setpoints,
            driver=driver,
            clock=clock,
            output=output,
            consumers=consumers,
            progress=progress,
            supervisor=supervisor,
            handle_signals=handle_signals,
            metadata=metadata,
            join=join,
            process=process,
            runner=runner,
        )


def log_trip(trip: TripRecord, log: logging.Logger = logger) -> None:
    """The trip or abort as one warning: reason, channel, value, limit, time."""
    word = "aborted" if trip.kind == "abort" else "tripped"
    log.warning(
        "%s at t = %.3f s (cycle %d): reason %s, channel %s, value %s, limit %s, source %s: %s",
        word,
        trip.time_s,
        trip.cycle,
        trip.reason,
        trip.channel,
        "-" if trip.value is None else f"{trip.value:.6g}",
        "-" if trip.limit is None else f"{trip.limit:.6g}",
        trip.source,
        trip.message,
    )


def _play(
    rig: RigConfig,
    drive: TimeHistory,
    setpoints: np.ndarray,
    *,
    driver: RigDriver | None,
    clock: str | Clock | None,
    output: str | Path | None,
    consumers: Sequence[BlockConsumer],
    progress: BlockConsumer | None,
    supervisor: Supervisor | None,
    handle_signals: bool,
    metadata: dict[str, Any] | None,
    join: str,
    process: str | None,
    runner: RealtimeRunner | None,
) -> PlayResult:
    own = driver is None
    if driver is not None and driver.state in (State.FAULT, State.ACTIVE):
        raise DriverStateError(
            f"driver {driver.driver_name!r} is {driver.state.name}"
            + (f" ({driver.fault_reason})" if driver.fault_reason else "")
            + "; reset() it to INACTIVE before playing a drive"
        )
    lock = None
    if driver is None:
        # A driver made here holds the rig lock while it is open: a rig is never
        # opened by two processes (rigctl.runtime.riglock; a service passes its own).
        # No I/O until configured; a separate run closes this copy unconfigured.
        # A given runner's owner holds the lock, and its process the rig.
        command = str((metadata or {}).get("command", "rigctl play"))
        lock = None if runner is not None else RigLock(rig, command).acquire()
        try:
            driver = create_driver(rig)
        except BaseException:
            if lock is not None:
                lock.release()
            raise
    try:
        clock_obj = clock_for(driver, clock)
        bound = driver.check_capabilities().process_bound
        if runner is not None:
            process = "separate"
        elif process is None:
            process = "separate" if own and clock_obj.realtime and not bound else "inline"
        logger.info(
            "play: drive %s, %d samples at %g Hz (%.3f s), on rig %r, driver %s, clock %s, "
            "process %s, join %s, output %s%s",
            drive.metadata.get("source", "(in memory)"),
            drive.n_samples,
            drive.sample_rate,
            drive.duration,
            rig.name,
            driver.driver_name,
            clock_obj.kind,
            process,
            join,
            output,
            "".join(f", {k} {v}" for k, v in (metadata or {}).items()),
        )
        logger.info("safety settings: %s", json.dumps(rig.safety.model_dump(mode="json")))
        logger.info(
            "actuator limits: %s",
            "; ".join(
                f"{a.name}: stroke +-{a.stroke_m:g} m, velocity {a.velocity_m_s:g} m/s, "
                f"acceleration {a.acceleration_m_s2:g} m/s^2, force {a.force_n:g} N, "
                f"home {a.home_m:g} m"
                for a in rig.actuators
            ),
        )
        if process == "separate":
            if bound:
                raise CapabilityError(
                    f"driver {driver.driver_name!r} declares process_bound: it reaches its rig "
                    f"only from this process, so the loop cannot run in a process of its own "
                    f"(use process='inline'); nothing moved"
                )
            # This copy only told the clock; the real-time process opens the rig.
            driver.close()
        elif driver.state is State.UNCONFIGURED:
            driver.configure()
        sinks: list[BlockConsumer] = []
        recorder = None
        meta = {
            "drive_source": str(drive.metadata.get("source", "")),
            "drive_duration_s": drive.duration,
            **(metadata or {}),
        }
        if output is not None:
            recorder = McapRecorder(
                output,
                chunk_period_s=rig.recording.chunk_period_s,
                capacity=rig.recording.queue_blocks,
                metadata=meta,
            )
            sinks.append(recorder)
        if progress is not None:
            sinks.append(progress)
        sinks.extend(consumers)
        if process == "separate":
            sup = supervisor or Supervisor(rig)
            with contextlib.ExitStack() as stack:
                rt = runner or stack.enter_context(RealtimeRunner(rig, clock=clock_obj))
                clock_kind = rt.child_info["clock"]
                if handle_signals:
                    stack.enter_context(abort_on_signals(sup))
                result = rt.run(setpoints, sinks, join=join, metadata=meta, abort_source=sup)
        else:
            loop = DriveLoop(
                rig, driver, supervisor=supervisor, clock=clock_obj, consumers=sinks, metadata=meta
            )
            clock_kind = loop.clock.kind
            if handle_signals:
                with abort_on_signals(loop.supervisor):
                    result = loop.run(setpoints, join=join)
            else:
                result = loop.run(setpoints, join=join)
    finally:
        if own:
            try:
                driver.close()
            finally:
                if lock is not None:
                    lock.release()
    response = TimeHistory(
        rig.sample_rate_hz,
        rig.measured_channels(),
        result.response,
        {"source": "rigctl play", "drive_source": meta["drive_source"], "rig": rig.name},
        start_time=drive.start_time,
        allow_nonfinite=True,
    )
    fs = float(rig.sample_rate_hz)
    for name, err in result.consumer_errors.items():
        logger.warning("consumer %s failed (the run went on): %s", name, err)
    if result.dropped_blocks:
        # Name who dropped them: a recorder's drops (or the ring's, which every
        # consumer misses) are gaps in the recording; a progress view's or a
        # live publisher's are not (in virtual time the run outpaces them).
        by = [f"{c.name} {c.dropped}" for c in sinks if c.dropped]
        ring = result.dropped_blocks - sum(c.dropped for c in sinks)
        if ring > 0:
            by.append(f"the real-time process's ring {ring}")
        gaps = ring > 0 or (recorder is not None and recorder.dropped > 0)
        logger.log(
            logging.WARNING if gaps else logging.INFO,
            "%d blocks dropped by slow consumers (%s)%s",
            result.dropped_blocks,
            ", ".join(by),
            "" if gaps or output is None else "; the recording is complete",
        )
    if result.trip is not None:
        log_trip(result.trip)
    logger.info(
        "played %d samples (%.3f s); ramp in %.3f s, ramp out %.3f s; %d cycles, %d overruns%s",
        result.drive_samples_played,
        result.drive_samples_played / fs,
        result.ramp_in_samples / fs,
        result.ramp_out_samples / fs,
        result.timing.cycles,
        result.timing.overruns,
        "" if recorder is None else f"; recording {recorder.path}",
    )
    return PlayResult(
        response=response,
        recording=None if recorder is None else recorder.path,
        tripped=result.trip is not None,
        trip=result.trip,
        timing=result.timing,
        dropped_blocks=result.dropped_blocks,
        samples=result.drive_samples_played,
        ramp_in_s=result.ramp_in_samples / fs,
        ramp_out_s=result.ramp_out_samples / fs,
        clock=clock_kind,
        consumer_errors=result.consumer_errors,
        join=result.join,
        join_in_s=result.join_in_samples / fs,
        join_out_s=result.join_out_samples / fs,
        static_load_n=np.asarray(result.static_load_n, dtype=float).copy(),
        process=process,
    )
