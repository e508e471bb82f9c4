"""Reading a drive file: the one rule for ``rigctl play``, the service's
uploaded drives and lab scripts."""

from __future__ import annotations

from pathlib import Path

from rigctl.errors import InputError
from rigctl.signals import TimeHistory

__all__ = ["DRIVE_TOPIC", "read_drive"]

#: Topic of the drive in MCAP files made by ``rigctl target from-road``.
DRIVE_TOPIC = "/drive"


def read_drive(path: str | Path) -> TimeHistory:
    """Read a drive file in any format :func:`rigctl.io.read_time_history`
    reads; for MCAP the topic ``"/drive"`` if there is one, else the only
    time-history topic.

    Raises
    ------
    InputError
        For a missing file or one that cannot be read as a drive.
    """
    from rigctl.io import read_time_history

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such drive file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, not a drive file")
    if p.suffix.lower() == ".mcap":
        from rigctl.io.mcap import describe_topics

        series = [t.topic for t in describe_topics(p) if t.kind == "time_history"]
        if DRIVE_TOPIC not in series and len(series) > 1:
            raise InputError(
                f"{p}: no {DRIVE_TOPIC} topic and {len(series)} time-history "
                f"topics ({', '.join(series)}); write the drive as {DRIVE_TOPIC} "
                "(rigctl convert --topic ... --out-topic /drive)"
            )
        return read_time_history(p, DRIVE_TOPIC if DRIVE_TOPIC in series else None)
    return read_time_history(p)
