"""Operator abort by signal: Ctrl-C or SIGTERM asks the supervisor for a
controlled stop (ramp to rest, then home); a second signal does not skip the ramp."""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from rigctl.runtime.safety import Supervisor

__all__ = ["abort_on_signals"]

logger = logging.getLogger(__name__)


@contextmanager
def abort_on_signals(
    supervisor: Supervisor,
    signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM),
    stream: TextIO | None = None,
) -> Iterator[None]:
    """Turn SIGINT/SIGTERM into :meth:`Supervisor.request_abort` while the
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
