"""The programme directory and its state file.

Layout (``DIR/``)::

    programme.json          the state: the programme, its checksum, every step's
                            status and results, rewritten atomically after each step
    loads/<load>/identify/frf.mcap  the rig identified with the vehicle at that load
    loads/<load>/bounce/bounce.json  its bounce test (``rigctl test bounce --json``)
    cases/<load>/<road>-<speed>kmh/   (<road>-table/ for a road with its own speed table)
        target.mcap         the target and model drive from the road at that speed
        session/            the iteration session (``rigctl iterate``)
        result.json         the case's outcome and road-friendliness measures

Steps run in a fixed order (per load: identify, every road at every speed,
the bounce test). A step is marked ``running`` before it starts and
``done`` (with its results) when it has finished, both written with
:func:`rigctl.iteration.session.write_json_atomic`; a ``run`` on the same
directory skips the done steps and starts a step found ``running`` (the
one a crash interrupted) again from scratch, so a crash loses that step only.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rigctl.errors import InputError
from rigctl.iteration.session import read_json, write_json_atomic
from rigctl.programme.config import ProgrammeConfig

__all__ = ["STATE_FILE", "ProgrammeState", "Step", "plan_steps"]

STATE_FILE = "programme.json"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Step:
    """One step of a programme: ``kind`` identify, case or bounce."""

    id: str
    kind: str
    load: str
    road: str | None = None
    speed_kmh: float | None = None

    @property
    def directory(self) -> Path:
        """The step's directory, relative to the programme directory."""
        if self.kind == "case":
            at = "table" if self.speed_kmh is None else f"{self.speed_kmh:g}kmh"
            return Path("cases") / self.load / f"{self.road}-{at}"
        return Path("loads") / self.load / self.kind


def plan_steps(prog: ProgrammeConfig) -> list[Step]:
    """Every step of ``prog`` in the order they run."""
    steps = []
    for load in prog.loads:
        steps.append(Step(f"{load.name}/identify", "identify", load.name))
        for road in prog.roads:
            if road.speed_table is not None:  # its own speeds: one case
                steps.append(Step(f"{load.name}/{road.name}/table", "case", load.name, road.name))
                continue
            for v in prog.speeds_kmh:
                steps.append(
                    Step(f"{load.name}/{road.name}/{v:g}kmh", "case", load.name, road.name, v)
                )
        if prog.bounce.enabled:
            steps.append(Step(f"{load.name}/bounce", "bounce", load.name))
    return steps


class ProgrammeState:
    """The state file of a programme directory (see the module notes)."""

    def __init__(self, path: Path, record: dict[str, Any]) -> None:
        self.path = path
        self.record = record

    @classmethod
    def open(cls, path: str | Path, prog: ProgrammeConfig, rig_digest: str) -> ProgrammeState:
        """The state of ``path``: new, or the one a previous run left.

        ``rig_digest`` is the checksum of the rig configuration: a programme
        is resumed on the rig it started on only.

        Raises
        ------
        InputError
            ``path`` holds another programme, one run on another rig
            configuration, or a damaged state file.
        """
        p = Path(path)
        f = p / STATE_FILE
        if f.exists():
            rec = read_json(f)
            if rec.get("format_version") != FORMAT_VERSION or "steps" not in rec:
                raise InputError(f"{f}: not a programme state file of format {FORMAT_VERSION}")
            if rec.get("digest") != prog.digest():
                raise InputError(
                    f"{p} holds another programme ({rec.get('name')!r}, made from a different "
                    f"programme file): give a new -o DIR, or the programme that made it"
                )
            if rec.get("rig_digest") != rig_digest:
                raise InputError(
                    f"{p} was run on another rig configuration: resume it with the rig it "
                    f"started on (the programme's rig, --config or $RIGCTL_CONFIG), or give "
                    f"a new -o DIR"
                )
            return cls(p, rec)
        if p.exists() and any(p.iterdir()):
            raise InputError(f"{p}: not empty and not a programme directory: give a new -o DIR")
        rec = {
            "format_version": FORMAT_VERSION,
            "name": prog.name,
            "digest": prog.digest(),
            "rig_digest": rig_digest,
            "programme": prog.model_dump(mode="json"),
            "steps": {s.id: {"status": "pending", "kind": s.kind} for s in plan_steps(prog)},
        }
        state = cls(p, rec)
        state.save()
        return state

    def save(self) -> None:
        write_json_atomic(self.path / STATE_FILE, self.record)

    def status(self, step: Step) -> str:
        return str(self.record["steps"][step.id]["status"])

    def result(self, step: Step) -> dict[str, Any]:
        return dict(self.record["steps"][step.id].get("result") or {})

    def begin(self, step: Step) -> Path:
        """Mark ``step`` running and give it an empty directory (what an
        interrupted attempt left is removed: that attempt is the one lost)."""
        d = self.path / step.directory
        if d.exists():
            shutil.rmtree(d)
        d.mkdir(parents=True)
        entry = self.record["steps"][step.id]
        entry["status"] = "running"
        entry["attempts"] = int(entry.get("attempts", 0)) + 1
        self.save()
        return d

    def finish(self, step: Step, status: str, result: dict[str, Any]) -> None:
        entry = self.record["steps"][step.id]
        entry.update(status=status, result=result)
        self.save()
