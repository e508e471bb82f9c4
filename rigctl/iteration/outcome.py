"""The outcome of an iteration session: :class:`SessionResult` (what
``rigctl iterate --json`` prints and ``summary.json`` holds) and the error
budget of its best iteration assembled from the session's files
(:func:`session_budget`, :mod:`rigctl.iteration.budget`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigctl.iteration import session as ses
from rigctl.iteration.budget import error_budget

if TYPE_CHECKING:
    from rigctl.iteration.update import DriveIterator
    from rigctl.signals import TimeHistory

__all__ = ["BUDGET_FILE", "PROPOSED_FILE", "REPEAT_FILE", "SessionResult", "session_budget"]

#: The unclipped drive an update proposed, kept beside a clipped one.
PROPOSED_FILE = "proposed-drive.mcap"
#: The best drive's second play (for the repeatability floor) and the budget.
REPEAT_FILE = "repeat-response.mcap"
BUDGET_FILE = "budget.json"


@dataclass
class SessionResult:
    """Outcome of a session (also what ``rigctl iterate --json`` prints)."""

    session: Path
    converged: bool
    iterations: int
    history: list[dict[str, Any]]
    best_iteration: int | None
    tripped: bool = False
    stopped: str | None = None
    notices: list[str] = field(default_factory=list)
    initial_drive: dict[str, Any] | None = None
    error_band_hz: tuple[float, float] | None = None
    budget: dict[str, Any] | None = None
    zero: dict[str, Any] | None = None
    #: The clock the plays ran on ("virtual", "realtime", "hardware").
    clock: str | None = None

    @property
    def best_drive(self) -> Path | None:
        if self.best_iteration is None:
            return None
        return ses.iteration_dir(self.session, self.best_iteration) / ses.DRIVE_FILE

    @property
    def rms_error_pct(self) -> dict[str, float]:
        """The best iteration's judged RMS error (in the error band), per channel (%)."""
        if self.best_iteration is None:
            return {}
        return dict(self.history[self.best_iteration - 1]["rms_error_pct"])

    @property
    def rms_error_full_pct(self) -> dict[str, float]:
        """The best iteration's full-band RMS error, per channel (%)."""
        if self.best_iteration is None:
            return {}
        return dict(self.history[self.best_iteration - 1].get("rms_error_full_pct", {}))

    def to_dict(self) -> dict[str, Any]:
        keys = (
            "iteration",
            "rms_error_pct",
            "rms_error_full_pct",
            "gain",
            "peak_error_pct",
            "correlation",
            "next_step",
        )
        return {
            "converged": self.converged, "iterations": self.iterations,
            "rms_error_pct": self.rms_error_pct, "rms_error_full_pct": self.rms_error_full_pct,
            "error_band_hz": None if self.error_band_hz is None else list(self.error_band_hz),
            "history": [{k: h.get(k) for k in keys} for h in self.history],
            "session": str(self.session),
            "best_drive": None if self.best_drive is None else str(self.best_drive),
            "best_iteration": self.best_iteration, "tripped": self.tripped,
            "stopped": self.stopped, "notices": list(self.notices),
            "initial_drive": self.initial_drive, "budget": self.budget, "zero": self.zero,
            "clock": self.clock,
        }  # fmt: skip


def session_budget(
    path: Path, it: DriveIterator, best: int, repeat: TimeHistory | None
) -> dict[str, Any]:
    """The error budget of iteration ``best`` of the session in ``path``,
    written to ``budget.json``.

    Parameters
    ----------
    path : Path
        The session directory.
    it : DriveIterator
        The session's iterator (its target, FRF, zeroing, lift-off settings).
    best : int
        The iteration whose drive and response are judged.
    repeat : TimeHistory, optional
        The response of that drive played once more (raw, as measured).

    Returns
    -------
    dict
        ``iteration``, ``error_band_hz`` and ``channels`` (see
        :func:`rigctl.iteration.budget.error_budget`).
    """
    from rigctl.dsp.filtering import apply_frequency_response
    from rigctl.io.mcap import read_time_history
    from rigctl.iteration.liftoff import liftoff_mask

    s, tgt = it.settings, it.target
    bdir = ses.iteration_dir(path, best)
    drive = read_time_history(bdir / ses.DRIVE_FILE, "/drive")
    response = it.zeroed(read_time_history(bdir / ses.RESPONSE_FILE, "/response"))
    clipped = None
    if (bdir / PROPOSED_FILE).exists():
        # What the limits took away, through the FRF: the response content lost.
        proposed = read_time_history(bdir / PROPOSED_FILE, "/drive").select(drive.names)
        clipped = apply_frequency_response(
            proposed.samples - drive.samples, tgt.sample_rate, it.frf.H, freq_hz=it.frf.freq_hz
        )
    mask, _ = liftoff_mask(
        response, it.load_channels, fraction=s.liftoff_fraction, reference=it.static_loads
    )
    parts = error_budget(
        tgt.samples,
        response.select(tgt.names).samples,
        tgt.names,
        fs_hz=tgt.sample_rate,
        error_band_hz=s.error_band,
        repeat=None if repeat is None else it.zeroed(repeat).select(tgt.names).samples,
        clipped_change=clipped,
        liftoff=mask,
    )
    out = {"iteration": best, "error_band_hz": list(s.error_band), "channels": parts}
    ses.write_json_atomic(path / BUDGET_FILE, out)
    return out
