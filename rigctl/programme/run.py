"""Run a programme: per load, identify the rig, then every road at every
speed (target from the road, iterate, assess), then the bounce test;
resumable (:mod:`rigctl.programme.state`).

Progress goes to ``on_event(kind, data)`` (the terminal) and, through a
:class:`~rigctl.monitoring.publisher.Monitor`, to Zenoh: the activity
(``programme 3/11 laden/C-1/60kmh``) in the rig's state, one event of type
``programme`` when a step starts and when it ends, and the iteration metrics
of each case on the iteration key, as ``rigctl iterate`` publishes them.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigctl.iteration.session import write_json_atomic
from rigctl.programme.cases import (
    assess_session,
    case_target,
    load_road,
    rig_for_load,
    write_target,
)
from rigctl.programme.config import ProgrammeConfig
from rigctl.programme.state import ProgrammeState, Step, plan_steps

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.signals import TimeHistory

__all__ = ["ProgrammeResult", "check_programme", "run_programme"]

logger = logging.getLogger(__name__)

Event = Callable[[str, dict[str, Any]], None]
FRF_FILE = "frf.mcap"
BOUNCE_FILE = "bounce.json"
RESULT_FILE = "result.json"


@dataclass
class ProgrammeResult:
    """What a run did: the directory, every step's status, why it stopped."""

    directory: Path
    steps: dict[str, dict[str, Any]]
    stopped: str | None = None  # None: every step done

    @property
    def complete(self) -> bool:
        return self.stopped is None and all(s["status"] == "done" for s in self.steps.values())

    @property
    def ok(self) -> bool:
        """Every step done, every case converged, no trip (the run's success;
        the bounce verdict is a result, :attr:`bounce_pass`)."""
        if not self.complete:
            return False
        return all(
            (s.get("result") or {}).get("converged") is True
            for s in self.steps.values()
            if s["kind"] == "case"
        )

    @property
    def bounce_pass(self) -> bool | None:
        """Every bounce test passed (None: none was run)."""
        verdicts = [
            bool((s.get("result") or {}).get("pass"))
            for s in self.steps.values()
            if s["kind"] == "bounce" and s["status"] == "done"
        ]
        return all(verdicts) if verdicts else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "directory": str(self.directory),
            "complete": self.complete,
            "ok": self.ok,
            "bounce_pass": self.bounce_pass,
            "stopped": self.stopped,
            "steps": self.steps,
        }


def _nothing(kind: str, data: dict[str, Any]) -> None:
    pass


def _rig_digest(rig: RigConfig) -> str:
    import hashlib
    import json

    text = json.dumps(rig.model_dump(mode="json"), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def check_programme(prog: ProgrammeConfig, rig: RigConfig) -> dict[str, TimeHistory]:
    """Refuse a bad programme before anything moves: every load's rig, every
    road's profile and speed table, every case's target (made in memory, long
    enough for the identification's resolution), the bounce drive.

    Returns
    -------
    dict
        Road name -> profile.

    Raises
    ------
    InputError
        Naming the load, road or speed at fault.
    """
    from rigctl.assess.bounce import decay_channels
    from rigctl.assess.bouncedrive import bounce_drive
    from rigctl.iteration.target import check_target_length
    from rigctl.road import read_speed_table
    from rigctl.runtime.play import preflight

    profiles = {r.name: load_road(r, prog.target) for r in prog.roads}
    tables = {r.name: read_speed_table(r.speed_table) for r in prog.roads if r.speed_table}
    for load in prog.loads:
        lrig = rig_for_load(rig, load, prog.iteration)
        for step in plan_steps(prog):
            if step.kind != "case" or step.load != load.name:
                continue
            road = next(r for r in prog.roads if r.name == step.road)
            speed = tables.get(road.name) or step.speed_kmh
            assert speed is not None
            target, _, _ = case_target(
                profiles[road.name], road, rig=lrig, speed=speed, settings=prog.target
            )
            check_target_length(
                target, segment_s=lrig.iteration.identify.segment_s, source=f"case {step.id}"
            )
        if prog.bounce.enabled:
            decay_channels(lrig)
            preflight(
                lrig,
                bounce_drive(
                    lrig,
                    repeats=prog.bounce.repeats,
                    drop_m=prog.bounce.drop_mm / 1e3,
                    settle_s=prog.bounce.settle_s,
                ).drive,
            )
    return profiles


class _Run:
    def __init__(
        self,
        *,
        prog: ProgrammeConfig,
        rig: RigConfig,
        state: ProgrammeState,
        profiles: dict[str, TimeHistory],
        on_event: Event,
        monitor: Any,
        play_options: dict[str, Any],
    ) -> None:
        self.prog, self.rig, self.state, self.profiles = prog, rig, state, profiles
        self.on_event, self.monitor, self.play_options = on_event, monitor, play_options
        self.rigs = {c.name: rig_for_load(rig, c, prog.iteration) for c in prog.loads}

    def publish(self, step: Step, index: int, total: int, status: str, **more: Any) -> None:
        data = {"step": step.id, "kind": step.kind, "index": index, "steps": total}
        data.update(status=status, **more)
        self.on_event("step", data)
        if self.monitor is not None:
            if status == "start":
                self.monitor.set_activity(f"programme {index}/{total} {step.id}")
            self.monitor.publish_event({"type": "programme", **data})

    def identify(self, step: Step, d: Path) -> tuple[str, dict[str, Any]]:
        from rigctl.iteration.identify import IdentifySettings, identify_rig, save_identification

        rig = self.rigs[step.load]
        ident = IdentifySettings.from_config(rig.iteration.identify, fit_level=True)
        self.on_event("identify", {"step": step.id, "settings": ident.to_dict()})
        result = identify_rig(rig, ident, **self.play_options)
        save_identification(d / FRF_FILE, result)
        return "done", {"frf": str(step.directory / FRF_FILE), "notices": list(result.notices)}

    def case(self, step: Step, d: Path) -> tuple[str, dict[str, Any]]:
        from rigctl.iteration.run import run_session
        from rigctl.iteration.update import IterationSettings

        rig = self.rigs[step.load]
        from rigctl.road import read_speed_table

        road = next(r for r in self.prog.roads if r.name == step.road)
        speed = (
            read_speed_table(road.speed_table) if road.speed_table is not None else step.speed_kmh
        )
        assert speed is not None
        target, drive, meta = case_target(
            self.profiles[road.name], road, rig=rig, speed=speed, settings=self.prog.target
        )
        write_target(d / "target.mcap", target, drive, meta)
        frf = self.state.path / Step(f"{step.load}/identify", "identify", step.load).directory
        monitor = self.monitor

        def on_iteration(kind: str, data: dict[str, Any]) -> None:
            if kind == "iteration":
                rec = data["record"]
                keys = ("iteration", "rms_error_pct", "peak_error_pct", "correlation", "gain")
                metrics = {k: rec[k] for k in keys if k in rec}
                if monitor is not None:
                    monitor.publish_iteration({**metrics, "case": step.id})
                self.on_event("iteration", {"step": step.id, **metrics})
            elif kind == "notice":
                self.on_event("notice", {"step": step.id, "message": data["message"]})

        session = run_session(
            rig,
            d / "target.mcap",
            d / "session",
            settings=IterationSettings.from_config(rig.iteration),
            frf_path=frf / FRF_FILE,
            on_event=on_iteration,
            play_options=dict(self.play_options),
        )
        result: dict[str, Any] = {
            "road": road.name,
            "road_class": road.road_class,
            "speed_kmh": step.speed_kmh if step.speed_kmh is not None else meta["speed_kmh"],
            "speed_table": road.speed_table,
            "load": step.load,
            "road_rms_m": meta.get("road_rms_m"),
            "converged": session.converged,
            "tripped": session.tripped,
            "stopped": session.stopped,
            "iterations": session.iterations,
            "best_iteration": session.best_iteration,
            "rms_error_pct": session.rms_error_pct,
            "session": str(step.directory / "session"),
        }
        if session.best_iteration is not None:
            result["assessment"] = assess_session(d / "session", rig)
        write_json_atomic(d / RESULT_FILE, result)
        return ("tripped" if session.tripped else "done"), result

    def bounce(self, step: Step, d: Path) -> tuple[str, dict[str, Any]]:
        from rigctl.assess.bounce import run_bounce_test

        b = self.prog.bounce
        result = run_bounce_test(
            self.rigs[step.load],
            repeats=b.repeats,
            drop_m=b.drop_mm / 1e3,
            settle_s=b.settle_s,
            play_options=dict(self.play_options),
        ).to_dict()
        write_json_atomic(d / BOUNCE_FILE, result)
        return ("tripped" if result["tripped"] else "done"), result


def run_programme(
    prog: ProgrammeConfig,
    rig: RigConfig,
    directory: str | Path,
    *,
    on_event: Event | None = None,
    monitor: Any = None,
    play_options: dict[str, Any] | None = None,
) -> ProgrammeResult:
    """Run (or resume) ``prog`` on ``rig`` into ``directory``.

    Parameters
    ----------
    prog : ProgrammeConfig
    rig : RigConfig
        The rig with the vehicle as configured; each load changes the vehicle.
    directory : path-like
        New, or one a previous run of the same programme left (resumed).
    on_event : callable, optional
        ``on_event(kind, data)``: ``"step"`` (``step``, ``index``, ``steps``,
        ``status`` start/done/tripped/skipped), ``"identify"``, ``"iteration"``,
        ``"notice"``.
    monitor : Monitor, optional
        Publishes the progress on Zenoh (see the module notes).
    play_options : dict, optional
        For every play (``clock``, ``consumers``, ``supervisor``, ``progress``).

    Raises
    ------
    InputError
        A bad programme (before anything moves, nothing in ``directory``
        changed), a directory holding another programme, a run that cannot
        be assessed (the steps done before it are kept).
    """
    emit = on_event or _nothing
    options = dict(play_options or {})
    profiles = check_programme(prog, rig)
    state = ProgrammeState.open(directory, prog, _rig_digest(rig))
    run = _Run(
        prog=prog,
        rig=rig,
        state=state,
        profiles=profiles,
        on_event=emit,
        monitor=monitor,
        play_options=options,
    )
    steps = plan_steps(prog)
    supervisor = options.get("supervisor")
    for i, step in enumerate(steps, start=1):
        if state.status(step) == "done":
            run.publish(step, i, len(steps), "skipped", reason="done in an earlier run")
            continue
        if supervisor is not None and supervisor.abort_requested:
            return ProgrammeResult(state.path, state.record["steps"], "aborted")
        d = state.begin(step)
        run.publish(step, i, len(steps), "start")
        status, result = getattr(run, step.kind)(step, d)
        state.finish(step, status, result)
        run.publish(step, i, len(steps), status)
        if status == "tripped":
            # a tripped rig waits for its operator: the step is run again next time
            return ProgrammeResult(state.path, state.record["steps"], f"tripped in {step.id}")
    return ProgrammeResult(state.path, state.record["steps"])
