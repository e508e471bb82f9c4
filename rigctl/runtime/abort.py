"""Operator abort: the request flag the supervisor reads every cycle
(:class:`AbortFlag`, a base of :class:`rigctl.runtime.safety.Supervisor`),
and Ctrl-C or SIGTERM turned into a request for a controlled stop (ramp to
rest, then home); a second signal does not skip the ramp."""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TextIO

__all__ = ["AbortFlag", "abort_on_signals"]

logger = logging.getLogger(__name__)


class AbortFlag:
    """An abort request: reason, source and details, or None.

    Set from any thread or a signal handler by :meth:`request_abort`; the
    supervisor's per-cycle check turns it into the abort's trip record.
    """

    def __init__(self) -> None:
        # an instance attribute only (no class default): the per-cycle check
        # reads it on the interpreter's fast instance-attribute path
        self._abort: tuple[str, str, dict[str, Any] | None] | None = None

    def request_abort(
        self,
        reason: str = "operator abort",
        source: str = "operator",
        details: dict[str, Any] | None = None,
    ) -> None:
        """Ask the running loop to stop with a controlled ramp to home.

        Thread-safe and safe in a signal handler; the first request wins and
        later ones are ignored. Never skips a ramp that is already running.
        ``details`` (optional) goes into the abort's :class:`TripRecord`; the
        caller may complete it afterwards with one ``details.update(...)``.
        """
        # One attribute assignment is atomic under the GIL, and a lock could
        # deadlock in a signal handler that interrupts its own holder.
        if self._abort is None:
            self._abort = (str(reason), str(source), details)

    @property
    def abort_requested(self) -> bool:
        return self._abort is not None

    def clear_abort(self) -> None:
        """Forget an abort request (before the next job of a long-running service)."""
        self._abort = None


@contextmanager
def abort_on_signals(
    supervisor: AbortFlag,
    signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM),
    stream: TextIO | None = None,
) -> Iterator[None]:
    """Turn SIGINT/SIGTERM into :meth:`AbortFlag.request_abort` of the supervisor while the
    block runs; the previous handlers are restored afterwards.

    The first signal starts the controlled ramp to home and says so, as a
    warning of this module's logger (the CLI shows it on stderr) and, if
    given, on ``stream``; further signals do **not** skip the ramp, they only
    repeat that it is running. Outside the main thread (where Python cannot
    install handlers) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    count = 0

    def handler(signum: int, _frame: object) -> None:
        nonlocal count
        count += 1
        name = signal.Signals(signum).name
        supervisor.request_abort(f"operator abort ({name})", "signal")
        if count == 1:
            msg = f"{name}: aborting, ramping the actuators to home; please wait"
        else:
            msg = f"{name}: still ramping to home; the ramp is not skipped"
        # Logging from a signal handler is safe here: the handler runs in the
        # main thread and logging's locks are re-entrant.
        logger.warning("%s", msg)
        if stream is not None:
            with contextlib.suppress(OSError, ValueError):  # a closed stream must not stop the ramp
                stream.write(msg + "\n")
                stream.flush()

    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
