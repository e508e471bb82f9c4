"""File formats: every time-history file rigctl reads or writes, chosen by
extension.

==================  ==============================================  ====================
extension           format                                          module
==================  ==============================================  ====================
``.mcap``           MCAP (recordings, targets, drives, sessions)     :mod:`rigctl.io.mcap`
``.rsp .drv .tim``  RPC III time history                             :mod:`rigctl.io.rpc3`
``.csv``            time column + channel columns, unit row          :mod:`rigctl.io.csv`
``.erd``            ERD road profile (samples per metre)             :mod:`rigctl.io.erd`
==================  ==============================================  ====================

All of them convert to and from :class:`~rigctl.signals.TimeHistory`. The
MCAP module is imported only when an MCAP file is touched, so the other
formats work without it.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rigctl.errors import FormatError
from rigctl.io._rates import interval_text, snap_rate
from rigctl.signals import TimeHistory

__all__ = [
    "DEFAULT_MCAP_TOPIC",
    "EXTENSIONS",
    "format_of",
    "interval_text",
    "read_time_history",
    "snap_rate",
    "write_time_history",
]

#: Extension -> format name.
EXTENSIONS = {
    ".mcap": "mcap",
    ".rsp": "rpc3",
    ".drv": "rpc3",
    ".tim": "rpc3",
    ".csv": "csv",
    ".erd": "erd",
}
#: Topic an MCAP file gets from :func:`write_time_history` unless told otherwise.
DEFAULT_MCAP_TOPIC = "/samples"


def format_of(path: str | os.PathLike[str]) -> str:
    """The format name (``mcap``, ``rpc3``, ``csv``, ``erd``) for a path.

    Raises
    ------
    FormatError
        For an extension no reader knows; the message lists the known ones.
    """
    p = Path(path)
    ext = p.suffix.lower()
    try:
        return EXTENSIONS[ext]
    except KeyError:
        raise FormatError(
            p, f"unknown file extension {ext or '(none)'!r}; known: {', '.join(EXTENSIONS)}"
        ) from None


def read_time_history(path: str | os.PathLike[str], topic: str | None = None) -> TimeHistory:
    """Read a time history from any supported file.

    Parameters
    ----------
    path : path-like
        The file; its extension selects the format.
    topic : str, optional
        MCAP only: the time-history topic (default: the only one in the file).

    Raises
    ------
    FormatError
        For an unknown extension, a malformed file, or ``topic`` given for a
        format that has no topics.
    """
    fmt = format_of(path)
    if fmt == "mcap":
        from rigctl.io import mcap

        return mcap.read_time_history(os.fspath(path), topic=topic)
    if topic is not None:
        raise FormatError(path, f"topic {topic!r} given, but {fmt} files have no topics")
    reader: Callable[[Any], TimeHistory]
    if fmt == "rpc3":
        from rigctl.io.rpc3 import read_rpc3 as reader
    elif fmt == "csv":
        from rigctl.io.csv import read_csv as reader
    else:
        from rigctl.io.erd import read_erd as reader
    return reader(path)


def write_time_history(path: str | os.PathLike[str], th: TimeHistory, **opts: Any) -> None:
    """Write a time history to a file whose extension selects the format.

    Parameters
    ----------
    path : path-like
        Output file.
    th : TimeHistory
        The data.
    **opts
        Options of the format's writer: RPC III ``data_type`` (``"int16"`` or
        ``"float32"``), ``byteorder``, ``pts_per_frame``...; ERD ``title``;
        MCAP ``topic`` (default ``"/samples"``) and ``metadata``.

    Raises
    ------
    FormatError
        For an unknown extension, an option the format does not take, or data
        the format cannot hold.
    """
    fmt = format_of(path)
    if fmt == "mcap":
        from rigctl.io import mcap

        _check_options(path, fmt, opts, {"topic", "metadata"})
        topic = opts.get("topic") or DEFAULT_MCAP_TOPIC
        mcap.write_mcap(os.fspath(path), {topic: th}, metadata=opts.get("metadata"))
        return
    writer: Callable[..., None]
    if fmt == "rpc3":
        from rigctl.io.rpc3 import write_rpc3 as writer
    elif fmt == "csv":
        from rigctl.io.csv import write_csv as writer
    else:
        from rigctl.io.erd import write_erd as writer
    params = list(inspect.signature(writer).parameters)[2:]
    _check_options(path, fmt, opts, set(params))
    writer(path, th, **opts)


def _check_options(path: Any, fmt: str, opts: dict[str, Any], allowed: set[str]) -> None:
    unknown = sorted(set(opts) - allowed)
    if unknown:
        raise FormatError(
            path,
            f"option(s) {', '.join(unknown)} do not apply to {fmt} files; "
            f"options are {', '.join(sorted(allowed)) or '(none)'}",
        )
