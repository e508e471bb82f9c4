"""Which runner moves the rig for the service: :func:`make_runner`.

A driver the service makes from the configuration on a real-time clock lives
in a real-time process of its own for the service's whole life
(:class:`~rigctl.service.rtrunner.RealtimeServiceRunner`), which also holds
the rig at rest between jobs. A driver handed in as an object, a
``process_bound`` one, or virtual time run in the service's process
(:class:`~rigctl.service.runner.InProcessRunner`): an object cannot be moved
to another process, and virtual time gains nothing from one.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from drivers.base import create_driver
from rigctl.errors import CapabilityError, InputError
from rigctl.runtime.clock import clock_for
from rigctl.service.rtrunner import RealtimeServiceRunner
from rigctl.service.runner import InProcessRunner

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import RigConfig
    from rigctl.service.runner import Runner

__all__ = ["make_runner"]


def make_runner(
    rig: RigConfig,
    driver: RigDriver | None,
    clock_request: str | None,
    process: str | None,
    *,
    journal: Path,
) -> Runner:
    """The service's runner (see the module notes).

    Parameters
    ----------
    rig : RigConfig
    driver : RigDriver or None
        A driver handed in as an object (then in process), or None to make
        one from ``rig``.
    clock_request : str or None
        ``"realtime"``, ``"virtual"`` or None (the driver's capabilities choose).
    process : {"inline", "separate"} or None
        Asked for explicitly; None chooses as the module notes say.
    journal : pathlib.Path
        Where the real-time process writes its journal when it ends.

    Raises
    ------
    InputError
        ``process="separate"`` with a driver handed in as an object.
    CapabilityError
        ``process="separate"`` asked of a ``process_bound`` driver, or the
        clock asked for is one the driver cannot keep.
    """
    if driver is not None:
        if process == "separate":
            raise InputError("a driver handed in as an object runs in this process")
        return InProcessRunner(rig, driver, clock_request)
    made = create_driver(rig)  # no I/O until configured
    try:
        clock = clock_for(made, clock_request)
        bound = made.check_capabilities().process_bound
        chosen = process or ("separate" if clock.realtime and not bound else "inline")
        if chosen == "inline":
            return InProcessRunner(rig, made, clock_request)
    except BaseException:
        made.close()
        raise
    made.close()  # this copy only told the clock; the real-time process opens the rig
    if bound:
        raise CapabilityError(
            f"driver {made.driver_name!r} declares process_bound: it cannot run in a "
            f"real-time process of its own (serve it in process)"
        )
    return RealtimeServiceRunner(rig, clock_request, journal=journal)
