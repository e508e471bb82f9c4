"""The iteration session directory: crash-safe files and resume.

Layout (``SESSION/``)::

    session.json        settings, seeds, the rig configuration, the target's checksum,
                        the zeroing at rest (offsets, static loads; rigctl.runtime.zeroing)
    target.mcap         copy of the target file (the session is self-contained)
    frf.mcap            the FRF used (identification or --frf), with its raw data
    rig-state-0.pkl     the rig's state after identification (drivers with state_snapshot)
    iter-001/           one directory per completed iteration:
        drive.mcap        the drive played (/drive)
        response.mcap     the response, aligned to the drive (/response)
        metrics.json      per-channel metrics, gain, notices, clipping
        proposed-drive.mcap  the drive the update proposed, when the limits clipped it
        rig-state.pkl     the rig's state after the play (drivers with state_snapshot)
    repeat-response.mcap  the best drive played once more (repeatability)
    budget.json         the best iteration's error budget (rigctl.iteration.budget)
    summary.json        the latest summary, rewritten after every iteration
    session.log         the session's log: settings, notices, plays, trips, with UTC
                        timestamps (appended to on resume)

Crash safety: every file is written to a temporary name, flushed with
``fsync`` and renamed; an iteration is written into ``iter-NNN.partial/``
and the directory renamed to ``iter-NNN/`` only when complete, then the
summary. A SIGKILL at any moment therefore loses at most the iteration in
progress, and :func:`completed_iterations` never sees half an iteration.

Determinism: resuming replays the stored drive/response pairs through the
(pure, deterministic) update to rebuild its state, and, for a driver that
declares the ``state_snapshot`` capability (``snapshot_state() -> bytes`` /
``restore_state(bytes)``, e.g. a simulation's plant and noise generator),
restores the rig's state saved after the last completed play, so a resumed
session gives the same drives and errors as an uninterrupted one. Hardware
has no such state: a resumed session on a real rig continues from the
stored drives, which is what an operator expects.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigctl.errors import InputError

if TYPE_CHECKING:
    from drivers.base import RigDriver

__all__ = [
    "SESSION_FILE",
    "SUMMARY_FILE",
    "atomic_path",
    "completed_iterations",
    "default_session_dir",
    "iteration_dir",
    "read_json",
    "restore_driver_state",
    "snapshot_driver_state",
    "write_json_atomic",
]

SESSION_FILE = "session.json"
SUMMARY_FILE = "summary.json"
TARGET_FILE = "target.mcap"
FRF_FILE = "frf.mcap"
DRIVE_FILE = "drive.mcap"
RESPONSE_FILE = "response.mcap"
METRICS_FILE = "metrics.json"
STATE_FILE = "rig-state.pkl"
LOG_FILE = "session.log"
FORMAT_VERSION = 1


def _fsync_dir(path: Path) -> None:
    # The rename is durable only once the directory entry is on disk.
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path``; on success it is fsynced and renamed
    over ``path``, on error removed.

    Examples
    --------
    >>> with atomic_path("out.mcap") as tmp:  # doctest: +SKIP
    ...     write_mcap(tmp, ...)
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, final)
        _fsync_dir(final.parent)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as JSON (NaN as null), crash-safe (see :func:`atomic_path`)."""
    from rigctl.jsonsafe import to_jsonable

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(to_jsonable(obj), indent=1) + "\n")


def read_json(path: str | Path) -> dict[str, Any]:
    """Read a session JSON file.

    Raises
    ------
    InputError
        For a missing or unreadable file.
    """
    p = Path(path)
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{p}: not found (is {p.parent} an iteration session?)") from None
    except (OSError, ValueError, RecursionError) as exc:  # ValueError: bad UTF-8 or JSON
        raise InputError(f"{p}: cannot read: {exc}") from None
    if not isinstance(obj, dict):
        raise InputError(f"{p}: expected a JSON object, got {type(obj).__name__}")
    return obj


def default_session_dir(base: str | Path = "sessions") -> Path:
    """``base/<UTC timestamp>/``, made unique with a suffix if it exists."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    path = Path(base) / stamp
    n = 1
    while path.exists():
        path = Path(base) / f"{stamp}-{n}"
        n += 1
    return path


def iteration_dir(session: Path, k: int, *, partial: bool = False) -> Path:
    """The directory of iteration ``k`` (1-based)."""
    return session / (f"iter-{k:03d}" + (".partial" if partial else ""))


def completed_iterations(session: Path) -> list[int]:
    """Iterations whose directory is complete, in order; a gap ends the list
    (a later one cannot be trusted without the earlier)."""
    found = set()
    for p in session.glob("iter-[0-9][0-9][0-9]"):
        if p.is_dir() and (p / METRICS_FILE).exists():
            found.add(int(p.name[5:]))
    out: list[int] = []
    k = 1
    while k in found:
        out.append(k)
        k += 1
    return out


def begin_iteration(session: Path, k: int) -> Path:
    """A fresh ``iter-k.partial/`` (a leftover from a crash is discarded)."""
    part = iteration_dir(session, k, partial=True)
    if part.exists():
        shutil.rmtree(part)
    part.mkdir(parents=True)
    return part


def commit_iteration(session: Path, k: int) -> Path:
    """Rename ``iter-k.partial/`` to ``iter-k/`` atomically (after fsyncing it)."""
    part = iteration_dir(session, k, partial=True)
    final = iteration_dir(session, k)
    for f in part.iterdir():
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    _fsync_dir(part)
    if final.exists():
        shutil.rmtree(final)
    os.replace(part, final)
    _fsync_dir(session)
    return final


def snapshot_driver_state(driver: RigDriver) -> bytes | None:
    """The driver's internal state as bytes (its ``snapshot_state()``), or
    None when it does not declare the ``state_snapshot`` capability."""
    if not driver.capabilities.state_snapshot:
        return None
    return driver.snapshot_state()


def restore_driver_state(driver: RigDriver, blob: bytes) -> bool:
    """Put back a state from :func:`snapshot_driver_state` (driver configured).

    Only load states from sessions you made: a driver's state may be a
    pickle (the sim's is).

    Returns
    -------
    bool
        False, with the driver untouched, when it does not declare the
        ``state_snapshot`` capability (the session then continues from its
        stored drives, as on hardware).
    """
    if not driver.capabilities.state_snapshot:
        return False
    driver.restore_state(blob)
    return True


def write_state(path: Path, blob: bytes | None) -> None:
    """Write a driver state (nothing when there is none)."""
    if blob is None:
        return
    with atomic_path(path) as tmp:
        tmp.write_bytes(blob)


def read_state(path: Path) -> bytes | None:
    return path.read_bytes() if path.exists() else None
