"""What ``rigctl assess`` and ``rigctl report`` read: an iteration session's
best iteration, or a recording (an MCAP file of ``rigctl play -o``, or any
file :func:`rigctl.io.read_time_history` reads), with the static loads
measured at rest where the run recorded them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from rigctl.errors import InputError

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.signals import TimeHistory

__all__ = ["AssessInput", "load_assess_input", "load_session_run"]


@dataclass(frozen=True)
class AssessInput:
    """A run to assess: its measured channels during the drive, its rig, the
    static loads at rest (actuator name -> N, or None) and what it is."""

    history: TimeHistory
    rig: RigConfig
    static_n: dict[str, float] | None
    source: str


def load_session_run(session: Path, iteration: int | None = None) -> AssessInput:
    """The best (or the given) iteration of an iteration session.

    Raises
    ------
    InputError
        Not a session, no completed iteration.
    """
    from rigctl.config import RigConfig
    from rigctl.io.mcap import read_time_history
    from rigctl.iteration import session as ses

    if not (session / ses.SESSION_FILE).exists():
        raise InputError(f"{session}: not an iteration session (no {ses.SESSION_FILE})")
    rec = ses.read_json(session / ses.SESSION_FILE)
    ks = ses.completed_iterations(session)
    if not ks:
        raise InputError(f"{session}: no completed iteration to assess")
    if iteration is None:
        summary = (
            ses.read_json(session / ses.SUMMARY_FILE)
            if (session / ses.SUMMARY_FILE).exists()
            else {}
        )
        iteration = summary.get("best_iteration") or ks[-1]
    if iteration not in ks:
        raise InputError(f"{session}: no completed iteration {iteration} (have {ks})")
    d = ses.iteration_dir(session, iteration)
    metrics = ses.read_json(d / ses.METRICS_FILE)
    try:
        rig = RigConfig.model_validate(rec["rig"])
    except (KeyError, ValueError) as exc:
        raise InputError(
            f"{session}: the session's rig configuration is unreadable: {exc}"
        ) from None
    history = read_time_history(d / ses.RESPONSE_FILE, "/response")
    static = metrics.get("static_load_n")
    return AssessInput(
        history,
        rig,
        dict(static) if isinstance(static, dict) else None,
        f"session {session}, iteration {iteration}",
    )


def _recording(path: Path, rig: RigConfig) -> AssessInput:
    from rigctl.io import read_time_history
    from rigctl.io.mcap import list_topics, read_records

    if path.suffix.lower() != ".mcap":
        return AssessInput(read_time_history(path), rig, None, f"recording {path}")
    topics = list_topics(path)
    if "/samples" not in topics:
        return AssessInput(read_time_history(path), rig, None, f"recording {path}")
    history = read_time_history(path, "/samples")
    summaries = read_records(path, "/summary", missing_ok=True)
    static = None
    if summaries:
        s = summaries[-1]
        fs = history.sample_rate
        start = round(float(s.get("drive_start_s", 0.0)) * fs)
        n = int(s.get("samples", history.n_samples - start))
        # the drive only: the ramps in and out are the rig's, not the road's
        if n > 0 and start + n <= history.n_samples:
            history = history.replace(
                samples=history.samples[start : start + n],
                start_time=history.start_time + start / fs,
            )
        loads = s.get("static_load_n")
        if loads is not None and len(loads) == len(rig.actuators):
            static = {a.name: float(v) for a, v in zip(rig.actuators, loads, strict=True)}
    return AssessInput(history, rig, static, f"recording {path}")


def load_assess_input(path: str | Path, rig: RigConfig | None) -> AssessInput:
    """A session directory (its best iteration; its own rig) or a recording (``rig``,
    required for one).

    Raises
    ------
    InputError
        A missing path, a directory that is not a session, an unreadable file.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such session or recording")
    if p.is_dir():
        return load_session_run(p)
    if rig is None:
        raise InputError(f"{p}: a recording needs the rig configuration")
    return _recording(p, rig)
