"""What the commands that move the rig share: the correction band option,
the Zenoh monitor of a session and the session's one supervisor."""

from __future__ import annotations

import argparse
import logging
from contextlib import nullcontext
from typing import Any

from rigctl.errors import InputError

__all__ = ["attach_supervisor", "open_monitor_for", "parse_band"]

logger = logging.getLogger(__name__)


def parse_band(text: str | None) -> tuple[float, float] | None:
    """``"LO,HI"`` (Hz) -> a band."""
    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--band: expected LO,HI in Hz (e.g. 0.5,40), got {text!r}") from None
    if not 0 < lo < hi:
        raise InputError(f"--band: need 0 < LO < HI Hz, got {text!r}")
    return lo, hi


def open_monitor_for(rig: Any, args: argparse.Namespace, activity: str):
    """The rig's Zenoh monitor as a context manager (``None`` with ``--no-monitor``
    or ``monitoring.enabled = false``)."""
    if args.no_monitor or not rig.monitoring.enabled:
        return nullcontext(None)
    from rigctl.monitoring.attach import open_monitor

    return open_monitor(rig, True, activity=activity)


def attach_supervisor(monitor: Any, rig: Any, play_options: dict[str, Any]) -> None:
    """One supervisor for the session: a remote abort over Zenoh stops the
    play in progress (controlled ramp) or, between plays, the next one."""
    from rigctl.runtime.safety import Supervisor

    supervisor = Supervisor(rig)
    play_options["supervisor"] = supervisor
    play_options["consumers"] = tuple(getattr(monitor, "consumers", ()) or ())
    if monitor is not None:
        if getattr(monitor, "error", None):
            logger.warning("%s", monitor.error)
        monitor.attach(supervisor)
