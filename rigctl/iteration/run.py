"""Run an iteration session on a rig: identify, first drive, play, compare,
update, until the target is met; written to a session directory that
survives a crash and can be resumed (:mod:`rigctl.iteration.session`).

One driver is configured for the whole session (identification and every
iteration) and held at rest between plays; plays go through
:func:`rigctl.runtime.play.play_drive` (pre-flight, ramps, supervisor). Before the
first motion the rig is zeroed at rest (:mod:`rigctl.runtime.zeroing`): the LVDTs'
offsets from ride height and the static wheel loads are kept in
``session.json`` (reused on resume) and applied to every response the
iteration sees. Each drive is brought within the actuator limits first
(:mod:`rigctl.iteration.limits`); when that clips it, the drive the update
proposed is kept beside it (``proposed-drive.mcap``). At the end the best
drive is played once more (``repeat_best``) and the remaining error is
split into its parts (:mod:`rigctl.iteration.budget`, ``budget.json``).
This module sets a session up (new or resumed); the loop that plays and
records is :class:`rigctl.iteration.runner.SessionRunner`.

A session can also run with the rig held in a real-time process of its
own (``play_options["runner"]``, a started
:class:`~rigctl.runtime.rtprocess.RealtimeRunner`, as a service keeps one):
no driver object is made or given here, every play goes to that process,
the zeroing reads the process's supervised hold through a
:class:`~rigctl.runtime.zeroing.RestSource`, and no driver state snapshots
are taken (the session says so; a resume continues from the stored
drives). Its clock is the process's.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigctl import __version__
from rigctl.errors import InputError
from rigctl.iteration import session as ses
from rigctl.iteration.identify import IdentifySettings, identify_rig, load_frf, save_identification
from rigctl.iteration.limits import enforce_drive_limits
from rigctl.iteration.outcome import SessionResult
from rigctl.iteration.runner import Event, SessionRunner, read_th, sha256
from rigctl.iteration.target import check_target_length, load_target
from rigctl.iteration.update import DriveIterator, IterationSettings
from rigctl.runtime.runlog import run_log
from rigctl.runtime.zeroing import RestReading, RestSource
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import RigConfig

__all__ = ["SessionResult", "resume_session", "run_session"]

logger = logging.getLogger(__name__)


def _session_record(
    rig: RigConfig,
    settings: IterationSettings,
    ident: IdentifySettings,
    target_path: Path | None,
    frf_source: str | None,
) -> dict[str, Any]:
    return {
        "format_version": ses.FORMAT_VERSION, "created_by": f"rigctl iterate {__version__}",
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "settings": settings.to_dict(), "identify": ident.to_dict(),
        "rig": rig.model_dump(mode="json"),
        "target_source": None if target_path is None else str(target_path),
        "target_sha256": None if target_path is None else sha256(target_path),
        "frf_source": frf_source,
        "driver_seed": rig.driver.settings.get("seed", 0),
    }  # fmt: skip


def _prepare_frf(
    runner: SessionRunner, driver: RigDriver | None, ident: IdentifySettings, frf_path: Path | None
):
    """The FRF: copied from ``frf_path`` or identified now; saved in the session."""
    dest = runner.path / ses.FRF_FILE
    if dest.exists():
        return load_frf(dest)
    if frf_path is not None:
        frf = load_frf(frf_path)
        with ses.atomic_path(dest) as tmp:
            tmp.write_bytes(Path(frf_path).read_bytes())
        return frf
    runner.emit("identify", settings=ident.to_dict())
    result = identify_rig(runner.rig, ident, driver=driver, **runner.play_options)
    for n in result.notices:
        runner.emit("notice", message=n)
    save_identification(dest, result)
    if driver is not None:
        ses.write_state(runner.path / "rig-state-0.pkl", ses.snapshot_driver_state(driver))
    return result.frf


def _iterator(
    rig: RigConfig, frf, target, settings: IterationSettings, *, zero: RestReading | None = None
) -> DriveIterator:
    """The drive iterator with what the rig configuration and the zeroing
    tell about the rig."""
    from rigctl.errors import ModelError
    from rigctl.vehicle.onrig import RigVehicleModel

    try:
        vehicle = RigVehicleModel.from_config(rig.vehicle)
    except ModelError:
        vehicle = None  # the newton update says so and takes the Anderson step

    def limit(drive: TimeHistory) -> TimeHistory:
        # The drive as it will be played (a clip; 'stop' stops at the play).
        return enforce_drive_limits(drive.select(rig.drive_channels), rig, "clip")[0]

    return DriveIterator(
        frf,
        target,
        settings,
        rig.drive_channels,
        [c.name for c in rig.channels if c.kind == "load"],
        vehicle=vehicle,
        lvdt_channels=[c.name for c in rig.channels if c.kind == "lvdt"],
        actuator_channels=[a.position_channel for a in rig.actuators],
        offsets=None if zero is None else zero.offsets(("lvdt",)),
        static_loads=None if zero is None else zero.offsets(("load",)),
        limit=limit,
    )


def _zero(
    runner: SessionRunner, driver: RigDriver | None, completed: list[int], rest: RestSource | None
) -> RestReading | None:
    """The session's zeroing: the stored one, or (a new session) one made now,
    before anything moves, and stored in ``session.json``: read by ``driver``
    held here, or without one from ``rest`` (a rig held elsewhere)."""
    from rigctl.runtime.zeroing import read_at_rest, read_rest_rows

    rec = ses.read_json(runner.path / ses.SESSION_FILE)
    if rec.get("zero") is not None:
        return RestReading.from_dict(rec["zero"])
    s = runner.settings
    if completed or s.zero_s <= 0:
        return None  # a session made without zeroing stays so on resume
    if driver is not None:
        zero = read_at_rest(
            runner.rig,
            driver,
            duration_s=s.zero_s,
            drift_limit=s.zero_drift_limit,
            clock=runner.play_options.get("clock"),
        )
    elif rest is not None:
        zero = read_rest_rows(runner.rig, rest, duration_s=s.zero_s, drift_limit=s.zero_drift_limit)
    else:
        raise InputError(
            "the session zeroes the rig at rest (zero_s > 0) but has neither a driver "
            "nor a source of readings at rest (rest=) for a rig held in another process"
        )
    ses.write_json_atomic(runner.path / ses.SESSION_FILE, {**rec, "zero": zero.to_dict()})
    runner.emit("zero", reading=zero.to_dict(), message=zero.message())
    return zero


def run_session(
    rig: RigConfig,
    target_path: str | Path,
    session_dir: str | Path,
    *,
    settings: IterationSettings | None = None,
    identify: IdentifySettings | None = None,
    frf_path: str | Path | None = None,
    driver: RigDriver | None = None,
    on_event: Event | None = None,
    play_options: dict[str, Any] | None = None,
    rest: RestSource | None = None,
) -> SessionResult:
    """Start a new session in ``session_dir`` and run it to the end.

    Parameters
    ----------
    rig : RigConfig
    target_path : path-like
        The target file (see :func:`rigctl.iteration.target.load_target`).
    session_dir : path-like
        Must not hold a session already (use :func:`resume_session`).
    settings : IterationSettings, optional
        Default: from ``rig.iteration``.
    identify : IdentifySettings, optional
        Default: from ``rig.iteration.identify`` with the level fitted to the limits.
    frf_path : path-like, optional
        An FRF file from ``rigctl identify``; otherwise the rig is identified first.
    driver : RigDriver, optional
        A driver to use (configured if needed, not closed); default one made
        here, or none with ``play_options["runner"]``.
    on_event : callable, optional
        ``on_event(kind, data)`` for progress: ``"zero"`` (data ``reading``,
        ``message``), ``"identify"``, ``"play"``, ``"iteration"`` (data
        ``record``), ``"notice"`` (data ``message``).
    play_options : dict, optional
        More keyword arguments for :func:`rigctl.runtime.play.play_drive` (``progress``,
        ``consumers``, ``handle_signals``, ``clock``, ``supervisor``). With
        ``runner`` (a started :class:`~rigctl.runtime.rtprocess.RealtimeRunner`)
        the rig is the one held in its real-time process (see the module notes):
        no ``driver`` then, and no ``clock`` (the process has its own).
    rest : RestSource, optional
        The readings at rest of the runner's rig, for the zeroing (needed with
        ``runner`` unless ``settings.zero_s`` is 0).

    Raises
    ------
    CapabilityError
        The driver cannot run on the requested clock (nothing moved).
    InputError
        ``driver`` or ``clock`` with ``runner``, or ``runner`` with zeroing
        but no ``rest``; a bad target (unknown channel, wrong rate, NaN, too short), a bad FRF
        file, a session directory already in use; a
        :class:`~rigctl.runtime.zeroing.ZeroingError` when a channel reads NaN or
        drifts while the rig is held at rest (nothing has moved).
    """
    settings = settings or IterationSettings.from_config(rig.iteration)
    ident = identify or IdentifySettings.from_config(rig.iteration.identify, fit_level=True)
    target = load_target(target_path, rig)
    path = Path(session_dir)
    if (path / ses.SESSION_FILE).exists():
        raise InputError(f"{path} already holds a session; resume it with --resume {path}")
    frf_file = None if frf_path is None else Path(frf_path)
    if frf_file is not None:
        check_target_length(target.target, load_frf(frf_file), source=str(target_path))
    else:
        check_target_length(target.target, segment_s=ident.segment_s, source=str(target_path))
    options = dict(play_options or {})
    _check_remote(driver, options, rest, settings)
    with _session_driver(rig, driver, options) as drv:
        path.mkdir(parents=True, exist_ok=True)
        with run_log(path / ses.LOG_FILE):
            _log_start(
                "new session",
                path,
                rig,
                settings=settings,
                ident=ident,
                target_path=target_path,
                frf=frf_file,
            )
            from rigctl.io.mcap import write_mcap

            topics = {"/target": target.target}
            if target.model_drive is not None:
                topics["/drive"] = target.model_drive
            with ses.atomic_path(path / ses.TARGET_FILE) as tmp:
                write_mcap(tmp, topics, metadata={"source": str(target_path)})
            frf_source = None if frf_file is None else str(frf_file)
            ses.write_json_atomic(
                path / ses.SESSION_FILE,
                _session_record(rig, settings, ident, Path(target_path), frf_source),
            )
            runner = SessionRunner(
                rig, path, target, settings=settings, on_event=on_event, play_options=options
            )
            return _drive(runner, drv, ident, frf_file, completed=[], rest=rest)


def _log_start(
    what: str,
    path: Path,
    rig: RigConfig,
    *,
    settings: IterationSettings,
    ident: IdentifySettings,
    target_path: str | Path,
    frf: Path | None,
) -> None:
    """The session's settings in its log."""
    logger.info(
        "%s %s: rigctl %s, target %s, FRF %s",
        what,
        path,
        __version__,
        target_path,
        "identified in the session" if frf is None else frf,
    )
    logger.info("iteration settings: %s", json.dumps(settings.to_dict()))
    logger.info("identification settings: %s", json.dumps(ident.to_dict()))
    logger.info(
        "rig %r: driver %s, %g Hz, drives %s",
        rig.name,
        rig.driver.name,
        rig.sample_rate_hz,
        ", ".join(rig.drive_channels),
    )


def _check_remote(
    driver: RigDriver | None,
    options: dict[str, Any],
    rest: RestSource | None,
    settings: IterationSettings,
    *,
    new: bool = True,
) -> None:
    """Refuse, before anything is written, a session with the rig in a
    real-time process (``options["runner"]``) that is also given a driver or
    a clock, or (``new``) that must zero with no readings at rest."""
    if options.get("runner") is None:
        return
    if driver is not None:
        raise InputError(
            "play_options runner= holds the rig in its real-time process: pass no driver"
        )
    if options.get("clock") is not None:
        raise InputError("play_options runner= runs on its real-time process's clock: no clock")
    if new and rest is None and settings.zero_s > 0:
        raise InputError(
            "a session with the rig in a real-time process zeroes it from readings of the "
            "process's hold at rest: pass rest= (or set the zeroing time to 0)"
        )


@contextlib.contextmanager
def _session_driver(
    rig: RigConfig, driver: RigDriver | None, play_options: dict[str, Any]
) -> Iterator[RigDriver | None]:
    """The session's driver, made here (and closed after) unless given, with
    one clock for the whole session chosen into ``play_options["clock"]``:
    a driver that cannot run on the clock asked for is refused before
    anything is written, configured or moved. None with
    ``play_options["runner"]``: the rig is in the runner's process, and the
    runner's owner holds its lock."""
    from drivers.base import create_driver
    from rigctl.runtime.loop import clock_for
    from rigctl.runtime.riglock import RigLock

    if play_options.get("runner") is not None:
        yield None
        return
    own = driver is None
    # A driver made here holds the rig lock for the session (never two processes).
    lock = RigLock(rig, "rigctl iterate").acquire() if own else None
    try:
        drv = create_driver(rig) if driver is None else driver
        try:
            play_options["clock"] = clock_for(drv, play_options.get("clock"))
            yield drv
        finally:
            if own:
                drv.close()
    finally:
        if lock is not None:
            lock.release()


def _drive(
    runner: SessionRunner,
    drv: RigDriver | None,
    ident: IdentifySettings,
    frf_path: Path | None,
    *,
    completed: list[int],
    rest: RestSource | None = None,
) -> SessionResult:
    from drivers.base import State

    rt = runner.play_options.get("runner")
    if drv is None:
        runner.clock = str(rt.child_info.get("clock")) if rt is not None else None
        runner.emit(
            "notice",
            message="the rig runs in a real-time process of its own: no rig state "
            "snapshots are taken (a resume continues from the stored drives)",
        )
    else:
        runner.clock = runner.play_options["clock"].kind
        if drv.state is State.UNCONFIGURED:
            drv.configure()
    runner.zero = _zero(runner, drv, completed, rest)
    if completed:
        blob = ses.read_state(ses.iteration_dir(runner.path, completed[-1]) / ses.STATE_FILE)
    elif (runner.path / ses.FRF_FILE).exists():
        blob = ses.read_state(runner.path / "rig-state-0.pkl")
    else:
        blob = None
    frf = _prepare_frf(runner, drv, ident, frf_path)
    if blob is not None and drv is not None and not ses.restore_driver_state(drv, blob):
        runner.emit(
            "notice",
            message=f"driver {drv.driver_name!r} cannot restore the "
            "saved rig state (no state_snapshot capability): continuing from the "
            "stored drives",
        )
    tgt = runner.target.target
    check_target_length(tgt, frf, source=str(runner.target.path))
    it = _iterator(runner.rig, frf, tgt, runner.settings, zero=runner.zero)
    drive = None
    for k in completed:  # replay: rebuild the iterator's state from the stored pairs
        d = read_th(ses.iteration_dir(runner.path, k) / ses.DRIVE_FILE, "/drive")
        r = read_th(ses.iteration_dir(runner.path, k) / ses.RESPONSE_FILE, "/response")
        step = it.step(k, d, r)
        rec = ses.read_json(ses.iteration_dir(runner.path, k) / ses.METRICS_FILE)
        runner.history.append(rec)
        runner.notices.extend(n for n in rec.get("notices", []))
        if k == 1 and rec.get("initial_drive"):
            runner.initial_info = rec["initial_drive"]
        drive = step.next_drive
        if drive is None or k == runner.settings.max_iterations:
            return runner.finish(drv, it, step.stopped or "max_iterations")
    if completed:
        runner.emit("notice", message=f"resumed after iteration {completed[-1]}")
    return runner.iterate(drv, it, len(completed) + 1, drive)


def resume_session(
    session_dir: str | Path,
    *,
    driver: RigDriver | None = None,
    on_event: Event | None = None,
    play_options: dict[str, Any] | None = None,
    max_iterations: int | None = None,
    rest: RestSource | None = None,
) -> SessionResult:
    """Continue a session from its last completed iteration.

    The rig configuration, settings and target stored in the session are
    used (not the current ones), so the result is the one an uninterrupted
    run gives. ``max_iterations`` may extend a finished session. The rig's
    state saved after the last play is restored when the driver declares
    ``state_snapshot``; otherwise the session continues from the stored
    drives (with a notice). ``driver``, ``play_options`` and ``rest`` as
    :func:`run_session` takes them (a stored zeroing is reused, so ``rest``
    is only read when the session has none and nothing has been played).

    Raises
    ------
    CapabilityError
        The driver cannot run on the requested clock (nothing moved).
    InputError
        When ``session_dir`` holds no session or its files are damaged.
    """
    from pydantic import ValidationError

    from rigctl.config import RigConfig

    path = Path(session_dir)
    if not path.is_dir():
        raise InputError(f"--resume {path}: no such session directory")
    rec = ses.read_json(path / ses.SESSION_FILE)
    if rec.get("format_version") != ses.FORMAT_VERSION:
        raise InputError(
            f"{path}: session format {rec.get('format_version')!r} is not {ses.FORMAT_VERSION}"
        )
    try:
        rig = RigConfig.model_validate(rec["rig"])
        settings = IterationSettings.from_dict(rec["settings"])
        stored = rec["identify"]
        ident = IdentifySettings(**{**stored, "band_hz": tuple(stored["band_hz"])})
    except (KeyError, TypeError, ValidationError) as exc:
        raise InputError(f"{path / ses.SESSION_FILE}: damaged session record: {exc}") from None
    if max_iterations is not None:
        settings = IterationSettings.from_dict(
            {**settings.to_dict(), "max_iterations": max_iterations}
        )
    target = load_target(path / ses.TARGET_FILE, rig)
    options = dict(play_options or {})
    _check_remote(driver, options, rest, settings, new=False)
    with _session_driver(rig, driver, options) as drv, run_log(path / ses.LOG_FILE):
        frf_src = rec.get("frf_source")
        _log_start(
            "resuming session",
            path,
            rig,
            settings=settings,
            ident=ident,
            target_path=path / ses.TARGET_FILE,
            frf=None if frf_src is None else Path(frf_src),
        )
        runner = SessionRunner(
            rig, path, target, settings=settings, on_event=on_event, play_options=options
        )
        return _drive(
            runner,
            drv,
            ident,
            None if frf_src is None else Path(frf_src),
            completed=ses.completed_iterations(path),
            rest=rest,
        )
