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
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigctl import __version__
from rigctl.errors import InputError
from rigctl.iteration import session as ses
from rigctl.iteration.identify import IdentifySettings, identify_rig, load_frf, save_identification
from rigctl.iteration.limits import enforce_drive_limits
from rigctl.iteration.outcome import PROPOSED_FILE, REPEAT_FILE, SessionResult, session_budget
from rigctl.iteration.target import IterationTarget, check_target_length, load_target
from rigctl.iteration.update import DriveIterator, IterationSettings, StepResult
from rigctl.runtime.runlog import run_log
from rigctl.runtime.zeroing import RestReading
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import RigConfig

__all__ = ["SessionResult", "resume_session", "run_session"]

Event = Callable[[str, dict[str, Any]], None]

logger = logging.getLogger(__name__)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _write_th(path: Path, topic: str, th: TimeHistory, meta: dict[str, Any] | None = None) -> None:
    from rigctl.io.mcap import write_mcap

    with ses.atomic_path(path) as tmp:
        write_mcap(tmp, {topic: th}, metadata=meta)


def _read_th(path: Path, topic: str) -> TimeHistory:
    from rigctl.io.mcap import read_time_history

    return read_time_history(path, topic)


def _step_record(step: StepResult, extra: dict[str, Any]) -> dict[str, Any]:
    return {
        "iteration": step.iteration,
        "rms_error_pct": step.rms_error_pct(), "rms_error_full_pct": step.rms_error_full_pct(),
        "peak_error_pct": {c: m["peak_error_pct"] for c, m in step.metrics.items()},
        "correlation": {c: m["correlation"] for c, m in step.metrics.items()},
        "metrics": step.metrics, "worst_rms_error_pct": step.worst_rms_error_pct,
        "converged": step.converged, "gain": step.gain, "next_gain": step.next_gain,
        "best_iteration": step.best_iteration, "notices": list(step.notices),
        "stopped": step.stopped, "next_step": step.next_step,
        "predicted_next_rms_error_pct": step.predicted_rms_error_pct, **extra,
    }  # fmt: skip


class _Runner:
    """The state of one session while it runs (new or resumed)."""

    def __init__(
        self,
        rig: RigConfig,
        path: Path,
        target: IterationTarget,
        *,
        settings: IterationSettings,
        on_event: Event | None,
        play_options: dict[str, Any],
    ) -> None:
        self.rig, self.path, self.target, self.settings = rig, path, target, settings
        self.on_event = on_event or (lambda kind, data: None)
        self.play_options = play_options
        self.history: list[dict[str, Any]] = []
        self.notices: list[str] = []
        self.initial_info: dict[str, Any] | None = None
        self.zero: RestReading | None = None
        self.budget: dict[str, Any] | None = None
        self.repeat_tripped = False
        self.clock: str | None = None

    def emit(self, kind: str, **data: Any) -> None:
        if kind == "notice":
            self.notices.append(data["message"])
            logger.info("notice: %s", data["message"])
        elif kind == "identify":
            logger.info("identifying the rig: %s", json.dumps(data["settings"]))
        elif kind == "play":
            logger.info("playing %s (%.3f s)", data["label"], data["duration_s"])
        elif kind == "iteration":
            rec = data["record"]
            logger.info(
                "iteration %d: RMS error %s; gain %.4g, next gain %s%s",
                rec["iteration"],
                ", ".join(f"{c} {v:.3f}%" for c, v in rec["rms_error_pct"].items()),
                rec["gain"],
                rec["next_gain"],
                " (converged)" if rec["converged"] else "",
            )
        self.on_event(kind, data)

    def play(self, driver: RigDriver, drive: TimeHistory, label: str):
        from rigctl.runtime.play import play_drive

        self.emit("play", label=label, duration_s=drive.duration)
        return play_drive(
            self.rig,
            drive,
            driver=driver,
            metadata={"command": "rigctl iterate", "iteration": label},
            **self.play_options,
        )

    def limit(self, drive: TimeHistory, k: int) -> tuple[TimeHistory, list[dict[str, Any]]]:
        drive, reports = enforce_drive_limits(
            drive.select(self.rig.drive_channels), self.rig, self.settings.drive_limit_action
        )
        for r in reports:
            self.emit("notice", message=f"iteration {k}: {r.message()}", clip=r.to_dict())
        return drive, [r.to_dict() for r in reports]

    def summary(
        self, it: DriveIterator | None, done: bool, stopped: str | None, tripped: bool = False
    ) -> SessionResult:
        best = it.best[0] if it is not None and it.best is not None else None
        converged = bool(self.history) and stopped == "converged"
        res = SessionResult(
            self.path,
            converged,
            len(self.history),
            self.history,
            best,
            tripped,
            stopped,
            list(self.notices),
            self.initial_info,
            self.settings.error_band,
            self.budget,
            None if self.zero is None else self.zero.to_dict(),
            self.clock,
        )
        if done:
            logger.info(
                "session %s: %s after %d iterations (stopped: %s), best iteration %s",
                self.path,
                "converged" if converged else "not converged",
                len(self.history),
                stopped,
                best,
            )
        ses.write_json_atomic(
            self.path / ses.SUMMARY_FILE,
            {**res.to_dict(), "finished": done, "updated": time.time()},
        )
        return res

    def iterate(
        self, driver: RigDriver, it: DriveIterator, k0: int, drive: TimeHistory | None
    ) -> SessionResult:
        """Iterations ``k0``.. from ``drive`` (None at k0 = 1: the initial drive)."""
        s = self.settings
        k = k0
        while k <= s.max_iterations:
            sup = self.play_options.get("supervisor")
            if sup is not None and sup.abort_requested:
                # A remote abort between plays: nothing moves any more.
                self.emit("notice", message=f"aborted before iteration {k}")
                return self.finish(driver, it, "aborted", tripped=True)
            part = ses.begin_iteration(self.path, k)
            extra: dict[str, Any] = {}
            if k == 1:
                drive, extra, alt, proposed = self.first_drive(driver, it)
                if alt is not None:
                    _write_th(part / "alt-drive.mcap", "/drive", alt[0])
                    _write_th(part / "alt-response.mcap", "/response", alt[1])
                played = self._played
            else:
                assert drive is not None
                proposed = drive
                drive, clips = self.limit(drive, k)
                extra["clipped"] = clips
                played = self.play(driver, drive, f"iteration {k}")
            if extra.get("clipped"):
                _write_th(part / PROPOSED_FILE, "/drive", proposed)
            response = played.response
            _write_th(part / ses.DRIVE_FILE, "/drive", drive)
            _write_th(part / ses.RESPONSE_FILE, "/response", response)
            if played.tripped:
                trip = played.trip.to_event() if played.trip is not None else {}
                ses.write_json_atomic(part / "trip.json", trip)
                self.emit(
                    "notice",
                    message=f"iteration {k}: the rig tripped ({trip.get('reason')}"
                    f" on {trip.get('channel')}); stopping",
                )
                return self.finish(driver, it, "tripped", tripped=True)
            step = it.step(k, drive, response)
            # the load cells read at rest before this play: the static wheel
            # loads of rigctl assess (actuator name -> N)
            if played.static_load_n is not None:
                extra["static_load_n"] = {
                    a.name: float(v)
                    for a, v in zip(self.rig.actuators, played.static_load_n, strict=True)
                }
            for n in step.notices:
                self.emit("notice", message=n)
            rec = _step_record(step, extra)
            ses.write_json_atomic(part / ses.METRICS_FILE, rec)
            ses.write_state(part / ses.STATE_FILE, ses.snapshot_driver_state(driver))
            ses.commit_iteration(self.path, k)
            self.history.append(rec)
            self.emit("iteration", record=rec)
            done = step.next_drive is None or k == s.max_iterations
            stopped = step.stopped or ("max_iterations" if done else None)
            if done:
                return self.finish(driver, it, stopped)
            self.summary(it, False, stopped)
            drive = step.next_drive
            k += 1
        return self.finish(driver, it, "max_iterations")

    def finish(
        self, driver: RigDriver, it: DriveIterator, stopped: str | None, tripped: bool = False
    ) -> SessionResult:
        """The end of a session: the error budget (after a second play of the
        best drive when asked for and nothing tripped), then the summary."""
        if it.best is not None:
            self.budget = self.error_budget(driver, it, it.best[0], replay=not tripped)
        return self.summary(it, True, stopped, tripped or self.repeat_tripped)

    def error_budget(
        self, driver: RigDriver, it: DriveIterator, best: int, *, replay: bool
    ) -> dict[str, Any]:
        """The best iteration's error budget, after the best drive's second play."""
        bdir = ses.iteration_dir(self.path, best)
        repeat = None
        if replay and self.repeat_wanted(driver):
            repeat = self.repeat(driver, _read_th(bdir / ses.DRIVE_FILE, "/drive"), best)
        return session_budget(self.path, it, best, repeat)

    def repeat_wanted(self, driver: RigDriver) -> bool:
        """``repeat_best``: always, never, or in virtual time only (auto)."""
        from rigctl.runtime.loop import clock_for

        if self.settings.repeat_best != "auto":
            return self.settings.repeat_best == "always"
        return not clock_for(driver, self.play_options.get("clock")).realtime

    def repeat(self, driver: RigDriver, drive: TimeHistory, best: int) -> TimeHistory | None:
        """The best drive's second play (kept in the session; reused when it is
        of the same iteration); None when it tripped or could not be played."""
        path = self.path / REPEAT_FILE
        if path.exists():
            from rigctl.io.mcap import read_metadata

            if str(read_metadata(path).get("iteration")) == str(best):
                return _read_th(path, "/response")
        sup = self.play_options.get("supervisor")
        if sup is not None and sup.abort_requested:
            return None
        played = self.play(driver, drive, f"repeat of iteration {best} (repeatability)")
        if played.tripped:
            trip = played.trip.to_event() if played.trip is not None else {}
            ses.write_json_atomic(self.path / "repeat-trip.json", trip)
            self.repeat_tripped = True
            self.emit(
                "notice",
                message=f"the repeat of iteration {best} tripped the rig "
                f"({trip.get('reason')} on {trip.get('channel')}); the error budget has "
                "no repeatability floor",
            )
            return None
        _write_th(path, "/response", played.response, {"iteration": str(best)})
        return played.response

    def first_drive(self, driver: RigDriver, it: DriveIterator):
        """Iteration 1: the FRF-inverse drive, the model drive, or both (auto)."""
        choice = self.settings.initial_drive
        model = self.target.model_drive
        if choice == "model" and model is None:
            raise InputError(
                f"--initial-drive model: the target file {self.target.path} has no /drive "
                "(make it with `rigctl target from-road`, or use --initial-drive frf)"
            )
        candidates: dict[str, TimeHistory] = {}
        if choice in ("frf", "auto"):
            candidates["frf"] = it.frf_initial_drive()
        if choice == "model" or (choice == "auto" and model is not None):
            candidates["model"] = model  # type: ignore[assignment]
        results: dict[str, tuple[TimeHistory, Any, dict[str, dict[str, float]] | None]] = {}
        clips: dict[str, list[dict[str, Any]]] = {}
        for name, d in candidates.items():
            d, clips[name] = self.limit(d, 1)
            played = self.play(driver, d, f"iteration 1 ({name} initial drive)")
            m = None if played.tripped else it.metrics(played.response)
            results[name] = (d, played, m)
            if played.tripped:
                break
        ok = {n: r[2] for n, r in results.items() if r[2] is not None}
        tripped = [n for n, r in results.items() if r[1].tripped]
        if tripped:
            # A trip on any candidate ends the session as tripped: the driver is in
            # FAULT, and nothing plays on after a trip without the operator.
            chosen = tripped[0]
        elif ok:
            chosen = min(ok, key=lambda n: max(v["rms_error_pct"] for v in ok[n].values()))
        else:
            chosen = next(iter(results))
        info: dict[str, Any] = {
            "choice": choice, "chosen": chosen,
            "first_iteration_rms_error_pct": {
                n: None if r[2] is None else {c: v["rms_error_pct"] for c, v in r[2].items()}
                for n, r in results.items()},
        }  # fmt: skip
        if len(results) > 1:
            self.emit(
                "notice",
                message="initial drives, first-iteration RMS error: "
                + "; ".join(
                    f"{n} " + (", ".join(f"{c} {v:.2f}%" for c, v in e.items()) if e else "tripped")
                    for n, e in info["first_iteration_rms_error_pct"].items()
                )
                + f" -> {chosen}",
            )
        self.initial_info = info
        drive, self._played, _ = results[chosen]
        others = [(r[0], r[1].response) for n, r in results.items() if n != chosen]
        return (
            drive,
            {"initial_drive": info, "clipped": clips[chosen]},
            (others[0] if others else None),
            candidates[chosen],
        )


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
        "target_sha256": None if target_path is None else _sha256(target_path),
        "frf_source": frf_source,
        "driver_seed": rig.driver.settings.get("seed", 0),
    }  # fmt: skip


def _prepare_frf(
    runner: _Runner, driver: RigDriver, ident: IdentifySettings, frf_path: Path | None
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


def _zero(runner: _Runner, driver: RigDriver, completed: list[int]) -> RestReading | None:
    """The session's zeroing: the stored one, or (a new session) one made now,
    before anything moves, and stored in ``session.json``."""
    from rigctl.runtime.zeroing import read_at_rest

    rec = ses.read_json(runner.path / ses.SESSION_FILE)
    if rec.get("zero") is not None:
        return RestReading.from_dict(rec["zero"])
    s = runner.settings
    if completed or s.zero_s <= 0:
        return None  # a session made without zeroing stays so on resume
    zero = read_at_rest(
        runner.rig,
        driver,
        duration_s=s.zero_s,
        drift_limit=s.zero_drift_limit,
        clock=runner.play_options.get("clock"),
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
        A driver to use (configured if needed, not closed); default one made here.
    on_event : callable, optional
        ``on_event(kind, data)`` for progress: ``"zero"`` (data ``reading``,
        ``message``), ``"identify"``, ``"play"``, ``"iteration"`` (data
        ``record``), ``"notice"`` (data ``message``).
    play_options : dict, optional
        More keyword arguments for :func:`rigctl.runtime.play.play_drive` (``progress``,
        ``consumers``, ``handle_signals``, ``clock``).

    Raises
    ------
    CapabilityError
        The driver cannot run on the requested clock (nothing moved).
    InputError
        A bad target (unknown channel, wrong rate, NaN, too short), a bad FRF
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
            runner = _Runner(
                rig, path, target, settings=settings, on_event=on_event, play_options=options
            )
            return _drive(runner, drv, ident, frf_file, completed=[])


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


@contextlib.contextmanager
def _session_driver(
    rig: RigConfig, driver: RigDriver | None, play_options: dict[str, Any]
) -> Iterator[RigDriver]:
    """The session's driver, made here (and closed after) unless given, with
    one clock for the whole session chosen into ``play_options["clock"]``:
    a driver that cannot run on the clock asked for is refused before
    anything is written, configured or moved."""
    from drivers.base import create_driver
    from rigctl.runtime.loop import clock_for
    from rigctl.runtime.riglock import RigLock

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
    runner: _Runner,
    drv: RigDriver,
    ident: IdentifySettings,
    frf_path: Path | None,
    completed: list[int],
) -> SessionResult:
    from drivers.base import State

    runner.clock = runner.play_options["clock"].kind
    if drv.state is State.UNCONFIGURED:
        drv.configure()
    runner.zero = _zero(runner, drv, completed)
    if completed:
        blob = ses.read_state(ses.iteration_dir(runner.path, completed[-1]) / ses.STATE_FILE)
    elif (runner.path / ses.FRF_FILE).exists():
        blob = ses.read_state(runner.path / "rig-state-0.pkl")
    else:
        blob = None
    frf = _prepare_frf(runner, drv, ident, frf_path)
    if blob is not None and not ses.restore_driver_state(drv, blob):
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
        d = _read_th(ses.iteration_dir(runner.path, k) / ses.DRIVE_FILE, "/drive")
        r = _read_th(ses.iteration_dir(runner.path, k) / ses.RESPONSE_FILE, "/response")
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
) -> SessionResult:
    """Continue a session from its last completed iteration.

    The rig configuration, settings and target stored in the session are
    used (not the current ones), so the result is the one an uninterrupted
    run gives. ``max_iterations`` may extend a finished session. The rig's
    state saved after the last play is restored when the driver declares
    ``state_snapshot``; otherwise the session continues from the stored
    drives (with a notice).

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
        runner = _Runner(
            rig, path, target, settings=settings, on_event=on_event, play_options=options
        )
        return _drive(
            runner,
            drv,
            ident,
            None if frf_src is None else Path(frf_src),
            completed=ses.completed_iterations(path),
        )
