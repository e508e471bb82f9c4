"""The log of a run beside its data: ``rigctl play -o OUT.mcap`` writes
``OUT.log``, an iteration session ``SESSION/session.log``.

:func:`run_log` attaches a file handler to the ``rigctl`` and ``drivers``
loggers for the duration of a run: every message of the library at ``info``
and above (the settings, notices, warnings, trips) is written with a UTC
timestamp, whatever the caller configured for the terminal. The loggers'
levels are lowered to ``info`` while it runs (and restored after) so that
``info`` messages reach the file even when nothing else is configured.

The handler sees every thread's messages: two runs at once in one process
write each other's messages too (each file still holds all of its own).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from rigctl.errors import FormatError

__all__ = ["LOGGERS", "file_handler", "log_path_for", "run_log"]

logger = logging.getLogger(__name__)

#: The loggers a run log and the CLI attach to (the library's top-level packages).
LOGGERS = ("rigctl", "drivers")

_FORMAT = "%(asctime)s.%(msecs)03dZ %(levelname)-7s %(name)s: %(message)s"


def log_path_for(output: str | Path) -> Path:
    """The log file beside a recording: same directory and stem, ``.log``."""
    return Path(output).with_suffix(".log")


def file_handler(
    path: str | Path, *, level: int = logging.INFO, mode: str = "a"
) -> logging.FileHandler:
    """A handler writing timestamped lines (UTC, ISO 8601) to ``path``.

    Raises
    ------
    OSError
        When the file cannot be opened.
    """
    handler = logging.FileHandler(path, mode=mode, encoding="utf-8")
    formatter = logging.Formatter(_FORMAT, datefmt="%Y-%m-%dT%H:%M:%S")
    formatter.converter = time.gmtime
    handler.setFormatter(formatter)
    handler.setLevel(level)
    return handler


@contextmanager
def run_log(path: str | Path, *, mode: str = "a", level: int = logging.INFO) -> Iterator[Path]:
    """Write the library's log to ``path`` while the block runs.

    Parameters
    ----------
    path : path-like
        The log file; its directory must exist.
    mode : {"a", "w"}
        Append (a resumed session continues its log) or overwrite.
    level : int
        The least severe level written (default ``logging.INFO``).

    Raises
    ------
    FormatError
        When the file cannot be created (before the block runs).
    """
    path = Path(path)
    try:
        handler = file_handler(path, level=level, mode=mode)
    except OSError as exc:
        raise FormatError(path, f"cannot create the log: {exc.strerror or exc}") from None
    loggers = [logging.getLogger(name) for name in LOGGERS]
    saved = [lg.level for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        if lg.getEffectiveLevel() > level:
            lg.setLevel(level)
    try:
        yield path
    except BaseException as exc:
        # The log says why the run ended early, whoever catches the error.
        logger.error("stopped by %s: %s", type(exc).__name__, exc)
        raise
    finally:
        for lg, lvl in zip(loggers, saved, strict=True):
            lg.removeHandler(handler)
            lg.setLevel(lvl)
        handler.close()
