"""Live monitoring for procedures: one call opens the rig's Zenoh session.

Usage in a procedure (``rigctl play``, ``identify``, ``iterate``)::

    from rigctl.monitoring.attach import open_monitor
    from rigctl.runtime.play import play_drive
    from rigctl.runtime.safety import Supervisor

    supervisor = Supervisor(rig)
    with open_monitor(rig, enabled=not args.no_monitor, activity="iterate") as monitor:
        if monitor.error:                      # monitoring is never required to move
            logger.warning("%s", monitor.error)
        monitor.attach(supervisor)             # <prefix>/cmd/abort -> controlled ramp
        for i in range(n_iterations):
            if supervisor.abort_requested:     # a remote abort between plays stops too
                break
            result = play_drive(rig, drive, supervisor=supervisor,
                                consumers=monitor.consumers)
            monitor.publish_iteration({"iteration": i + 1, "iterations": n_iterations,
                                       "rms_error": ...})
        monitor.publish_event({"type": "warning", "reason": "...", "time_s": None})

``open_monitor`` returns a :class:`~rigctl.monitoring.publisher.Monitor` or,
when monitoring is disabled (``enabled=False``, ``--no-monitor``,
``monitoring.enabled = false``) or the session cannot be opened (an endpoint
already in use), a :class:`NullMonitor` with the same methods that does
nothing; its ``error`` says why it is not publishing. A supervisor passed to
``play_drive`` is armed per run; an abort that arrives between runs stays
pending and stops the next run at its first cycle, before any motion.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from rigctl.errors import ConfigError

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.monitoring.publisher import Monitor
    from rigctl.runtime.loop import BlockConsumer
    from rigctl.runtime.safety import Supervisor

__all__ = ["NullMonitor", "open_monitor"]


class NullMonitor:
    """The do-nothing stand-in for :class:`~rigctl.monitoring.publisher.Monitor`.

    Attributes
    ----------
    error : str or None
        Why monitoring is off when it was wanted (None when it was disabled
        on purpose).
    """

    enabled = False
    consumers: tuple[BlockConsumer, ...] = ()
    consumer = None

    def __init__(self, error: str | None = None) -> None:
        self.error = error

    def attach(self, supervisor: Supervisor | None) -> None:
        """Nothing to attach: no remote abort without a session."""

    def add_abort_handler(self, handler: Callable[[str, str], None]) -> None:
        """No remote aborts arrive."""

    def set_activity(self, activity: str) -> None:
        """Not published."""

    def publish_state(self, **changes: Any) -> None:
        """Not published."""

    def publish_event(self, event: Mapping[str, Any]) -> None:
        """Not published."""

    def publish_iteration(self, metrics: Mapping[str, Any]) -> None:
        """Not published."""

    def close(self) -> None:
        """Nothing to close."""

    def __enter__(self) -> NullMonitor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_monitor(
    rig: RigConfig,
    enabled: bool = True,
    *,
    activity: str = "",
    supervisor: Supervisor | None = None,
    required: bool = False,
) -> Monitor | NullMonitor:
    """Open the rig's monitoring session, or a :class:`NullMonitor`.

    Parameters
    ----------
    rig : RigConfig
        ``rig.monitoring`` gives the session settings and ``enabled``.
    enabled : bool
        False (``--no-monitor``) gives a :class:`NullMonitor` at once.
    activity : str
        What the process does, published in the state (``"play"``...).
    supervisor : Supervisor, optional
        Receives remote aborts (see ``Monitor.attach``).
    required : bool
        Raise instead of returning a :class:`NullMonitor` when the session
        cannot be opened.

    Raises
    ------
    ConfigError
        For invalid monitoring settings (always), or an unopenable session
        when ``required``.
    """
    if not (enabled and rig.monitoring.enabled):
        return NullMonitor()
    import zenoh

    from rigctl.monitoring.publisher import Monitor
    from rigctl.monitoring.session import zenoh_error_message

    try:
        mon = Monitor(rig, activity=activity, supervisor=supervisor)
    except zenoh.ZError as exc:
        why = zenoh_error_message(exc)
        message = f"monitoring is off: cannot open the Zenoh session ({why})"
        if required:
            raise ConfigError(message) from None
        return NullMonitor(message)
    return mon
