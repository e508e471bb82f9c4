"""One iteration session while it runs: play each drive within the limits,
record the pair, step the iterator, write the session directory, and at the
end play the best drive once more and split the remaining error.

:class:`SessionRunner` is the loop of :func:`rigctl.iteration.run.run_session`
and :func:`~rigctl.iteration.run.resume_session` (they set it up: target,
FRF, zeroing, the iterator); it owns what a session writes per iteration
(``iter-NNN/``: drive, response, metrics, driver state) and the summary.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigctl.errors import InputError
from rigctl.iteration import session as ses
from rigctl.iteration.limits import enforce_drive_limits
from rigctl.iteration.outcome import PROPOSED_FILE, REPEAT_FILE, SessionResult, session_budget
from rigctl.iteration.target import IterationTarget
from rigctl.iteration.update import DriveIterator, IterationSettings, StepResult
from rigctl.runtime.zeroing import RestReading
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import RigConfig

__all__ = ["Event", "SessionRunner", "read_th", "sha256", "write_th"]

Event = Callable[[str, dict[str, Any]], None]

logger = logging.getLogger(__name__)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_th(path: Path, topic: str, th: TimeHistory, meta: dict[str, Any] | None = None) -> None:
    from rigctl.io.mcap import write_mcap

    with ses.atomic_path(path) as tmp:
        write_mcap(tmp, {topic: th}, metadata=meta)


def read_th(path: Path, topic: str) -> TimeHistory:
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


class SessionRunner:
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

    def play(self, driver: RigDriver | None, drive: TimeHistory, label: str):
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
        self, driver: RigDriver | None, it: DriveIterator, k0: int, drive: TimeHistory | None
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
                    write_th(part / "alt-drive.mcap", "/drive", alt[0])
                    write_th(part / "alt-response.mcap", "/response", alt[1])
                played = self._played
            else:
                assert drive is not None
                proposed = drive
                drive, clips = self.limit(drive, k)
                extra["clipped"] = clips
                played = self.play(driver, drive, f"iteration {k}")
            if extra.get("clipped"):
                write_th(part / PROPOSED_FILE, "/drive", proposed)
            response = played.response
            write_th(part / ses.DRIVE_FILE, "/drive", drive)
            write_th(part / ses.RESPONSE_FILE, "/response", response)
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
            if driver is not None:  # a rig in a real-time process: no snapshot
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
        self,
        driver: RigDriver | None,
        it: DriveIterator,
        stopped: str | None,
        tripped: bool = False,
    ) -> SessionResult:
        """The end of a session: the error budget (after a second play of the
        best drive when asked for and nothing tripped), then the summary."""
        if it.best is not None:
            self.budget = self.error_budget(driver, it, it.best[0], replay=not tripped)
        return self.summary(it, True, stopped, tripped or self.repeat_tripped)

    def error_budget(
        self, driver: RigDriver | None, it: DriveIterator, best: int, *, replay: bool
    ) -> dict[str, Any]:
        """The best iteration's error budget, after the best drive's second play."""
        bdir = ses.iteration_dir(self.path, best)
        repeat = None
        if replay and self.repeat_wanted(driver):
            repeat = self.repeat(driver, read_th(bdir / ses.DRIVE_FILE, "/drive"), best)
        return session_budget(self.path, it, best, repeat)

    def repeat_wanted(self, driver: RigDriver | None) -> bool:
        """``repeat_best``: always, never, or in virtual time only (auto)."""
        from rigctl.runtime.loop import clock_for

        if self.settings.repeat_best != "auto":
            return self.settings.repeat_best == "always"
        if driver is None:  # the rig in a real-time process: its clock's kind
            return self.clock == "virtual"
        return not clock_for(driver, self.play_options.get("clock")).realtime

    def repeat(self, driver: RigDriver | None, drive: TimeHistory, best: int) -> TimeHistory | None:
        """The best drive's second play (kept in the session; reused when it is
        of the same iteration); None when it tripped or could not be played."""
        path = self.path / REPEAT_FILE
        if path.exists():
            from rigctl.io.mcap import read_metadata

            if str(read_metadata(path).get("iteration")) == str(best):
                return read_th(path, "/response")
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
        write_th(path, "/response", played.response, {"iteration": str(best)})
        return played.response

    def first_drive(self, driver: RigDriver | None, it: DriveIterator):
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
