"""The service's jobs: what runs on the rig thread, one at a time.

A :class:`Job` is built by the command handler (in a Zenoh thread) once the
request is checked, the drive read and pre-flighted; its ``work`` runs
later on the rig thread, the only thread that touches the driver. The drives
of ``jog`` and ``home`` come from :mod:`rigctl.runtime.moves` (shared with
``rigctl jog`` and ``rigctl home``) and are played through the same
:func:`~rigctl.runtime.play.play_drive` as any drive, pre-flight included.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from rigctl.runtime.moves import HOME_HOLD_S, MAX_DWELL_S, home_drive, jog_drive
from rigctl.runtime.record import McapRecorder

if TYPE_CHECKING:
    from rigctl.runtime.loop import RunInfo

__all__ = ["HOME_HOLD_S", "MAX_DWELL_S", "Job", "ServiceRecorder", "home_drive", "jog_drive"]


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
        return {
            "id": self.id,
            "kind": self.kind,
            "args": self.args,
            "client": self.client,
            "status": self.status,
            "submitted_s": self.submitted_s,
            "started_s": self.started_s,
            "finished_s": self.finished_s,
            "result": self.result,
            "error": self.error,
            "progress": dict(self.progress),
        }


class ServiceRecorder(McapRecorder):
    """The recording of one job: :class:`~rigctl.runtime.record.McapRecorder`
    whose events also hold the commands the service received during the job
    (``offer_event`` from any thread), the job's own command first."""

    def __init__(
        self, *args: Any, first_events: list[dict[str, Any]] | None = None, **kwargs: Any
    ) -> None:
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
