"""The service's jobs: what runs on the rig thread, one at a time.

A :class:`Job` is built by the command handler (in a Zenoh thread) once the
request is checked, the drive read and pre-flighted; its ``work`` runs
later on the rig thread, the only thread that touches the driver. The drives
of ``jog`` and ``home`` are built here from minimum-jerk ramps
(:func:`rigctl.runtime.preflight.ramp`) and played through the same
:func:`~rigctl.runtime.play.play_drive` as any drive, pre-flight included.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import InputError
from rigctl.runtime.preflight import ramp
from rigctl.runtime.record import McapRecorder
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.runtime.loop import RunInfo

__all__ = ["HOME_HOLD_S", "Job", "ServiceRecorder", "home_drive", "jog_drive"]

#: Length of the drive of ``home`` (s): the move is the ramp in to it.
HOME_HOLD_S = 0.1
#: Longest dwell of a jog at its target (s).
MAX_DWELL_S = 60.0


@dataclass
class Job:
    """One job of the service.

    Attributes
    ----------
    kind : str
        ``"play"``, ``"jog"``, ``"home"``, ``"identify"``, ``"iterate"``,
        ``"zero"`` or ``"reset"``.
    args : dict
        The job's parameters as accepted (JSON-safe, for the record).
    client : str
        Who submitted it (the request's client name and identity).
    work : callable
        ``work(job) -> dict``, run on the rig thread; its result.
    status : str
        ``"queued"``, ``"running"``, ``"done"``, ``"aborted"`` (a stop or an
        abort ramped the rig home), ``"tripped"``, ``"failed"`` or
        ``"cancelled"`` (stopped before it began).
    """

    kind: str
    args: dict[str, Any]
    client: str
    work: Callable[[Job], dict[str, Any]]
    id: str = field(default_factory=lambda: uuid.uuid4().hex[:12])
    status: str = "queued"
    submitted_s: float = field(default_factory=time.time)
    started_s: float | None = None
    finished_s: float | None = None
    result: dict[str, Any] | None = None
    error: str | None = None
    progress: dict[str, Any] = field(default_factory=dict)

    @property
    def active(self) -> bool:
        return self.status in ("queued", "running")

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "args": self.args, "client": self.client,
                "status": self.status, "submitted_s": self.submitted_s,
                "started_s": self.started_s, "finished_s": self.finished_s,
                "result": self.result, "error": self.error, "progress": dict(self.progress)}


class ServiceRecorder(McapRecorder):
    """The recording of one job: :class:`~rigctl.runtime.record.McapRecorder`
    whose events also hold the commands the service received during the job
    (``offer_event`` from any thread), the job's own command first."""

    def __init__(self, *args: Any, first_events: list[dict[str, Any]] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._first = list(first_events or [])
        self.open = False

    def on_start(self, info: RunInfo) -> None:
        super().on_start(info)
        for ev in self._first:
            self.handle_event(ev)
        self.open = True

    def on_finish(self, summary: dict[str, Any]) -> None:
        self.open = False
        super().on_finish(summary)


def _drive(rig: RigConfig, rows: np.ndarray, source: str) -> TimeHistory:
    chans = rig.setpoint_channels()
    return TimeHistory(rig.sample_rate_hz, chans, rows, {"source": source})


def home_drive(rig: RigConfig) -> TimeHistory:
    """A short drive at home: playing it ramps every actuator from where it
    stands to home (the ramp in) and stops there."""
    home = np.array([a.home_m for a in rig.actuators])
    n = max(3, round(HOME_HOLD_S * rig.sample_rate_hz))
    return _drive(rig, np.tile(home, (n, 1)), "service home")


def jog_drive(rig: RigConfig, offsets_m: Mapping[str, Any], dwell_s: float) -> TimeHistory:
    """A jog: minimum-jerk moves from home to ``home + offset`` of each named
    actuator, ``dwell_s`` there, and back home (every play ends at home).

    Parameters
    ----------
    offsets_m : mapping
        Actuator name (or drive channel) -> offset from home (m); actuators
        not named stay at home.
    dwell_s : float
        Time at the target (s), 0 to :data:`MAX_DWELL_S`.

    Raises
    ------
    InputError
        An unknown actuator, a non-numeric or non-finite offset, an offset
        beyond the stroke, an empty jog.
    """
    if not isinstance(offsets_m, Mapping) or not offsets_m:
        raise InputError("jog needs 'positions_m': {actuator: offset from home (m)}")
    names = {a.name: j for j, a in enumerate(rig.actuators)}
    names.update({a.drive_channel: j for j, a in enumerate(rig.actuators)})
    home = np.array([a.home_m for a in rig.actuators])
    target = home.copy()
    for key, value in offsets_m.items():
        if key not in names:
            raise InputError(f"jog: no actuator {key!r}; actuators are "
                             f"{', '.join(a.name for a in rig.actuators)}")
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(
                value):
            raise InputError(f"jog: offset of {key!r} must be a finite number (m), got {value!r}")
        act = rig.actuators[names[key]]
        if abs(value) > act.stroke_m:
            raise InputError(f"jog: offset {value:g} m of {act.name!r} is beyond its stroke "
                             f"+/-{act.stroke_m:g} m")
        target[names[key]] = act.home_m + float(value)
    if not 0.0 <= dwell_s <= MAX_DWELL_S:
        raise InputError(f"jog: dwell_s must be within [0, {MAX_DWELL_S:g}] s, got {dwell_s:g}")
    out = ramp(rig, home, target)
    hold = np.tile(target, (max(1, round(dwell_s * rig.sample_rate_hz)), 1))
    back = ramp(rig, target, home)
    return _drive(rig, np.vstack((out, hold, back)), "service jog")
