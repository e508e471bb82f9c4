"""``rigctl play DRIVE --service``: play a drive through a running ``rigctl serve``.

The drive is read and pre-flighted here first (a bad drive exits 2 before
anything is sent), then, with :class:`~rigctl.client.RigClient`: take the
lease, upload the file (the service runs the same pre-flight on it), play
it, follow the job until it ends, and print the service's result as
``rigctl play`` prints its own (``--json``: the same object, its
``output`` the recording on the service's machine). Ctrl-C asks the service
to stop the drive with the controlled ramp home and waits for it; a second
Ctrl-C sends an abort (no lease needed), never a skipped ramp.

Exit codes as ``rigctl play``: 0 a clean run, 1 tripped, aborted or failed
(or no service), 2 a drive refused by pre-flight.
"""

from __future__ import annotations

import argparse
import logging
import time
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any

from rigctl.errors import DriveLimitError, RigctlError

if TYPE_CHECKING:
    from rigctl.client import RigClient
    from rigctl.config import RigConfig

__all__ = ["play_through_service", "service_client", "summary_view"]

logger = logging.getLogger(__name__)
#: How often the job is looked at while it runs (s).
POLL_S = 0.2


def service_client(rig: RigConfig, args: argparse.Namespace) -> RigClient:
    """The client for ``--connect``/``--rig``, else where the rig file listens."""
    from rigctl.client import RigClient
    from rigctl.monitoring.session import resolve_prefix

    mon = rig.monitoring
    prefix = resolve_prefix(mon.key_prefix, args.rig or rig.name)
    connect = args.connect or list(mon.listen)
    return RigClient(
        connect,
        prefix,
        client="rigctl play",
        timeout_s=10.0,
        user=mon.user,
        password=mon.password,
        tls=mon.tls,
    )


def _follow(client: RigClient, job: str) -> dict[str, Any]:
    """The job's final record; progress on the log; Ctrl-C stops, a second aborts."""
    from rigctl.client import FINAL

    interrupts, last = 0, None
    while True:
        try:
            rec = client.status(job)["job"]
            if rec["status"] != last:
                last = rec["status"]
                logger.info("job %s: %s", job, last)
            if rec["status"] in FINAL:
                return rec
            time.sleep(POLL_S)
        except KeyboardInterrupt:
            interrupts += 1
            if interrupts == 1:
                logger.warning("Ctrl-C: asking the service to ramp the rig home")
                client.stop()
            else:
                logger.warning("Ctrl-C again: abort sent; the ramp home is not skipped")
                client.abort("Ctrl-C on rigctl play --service")


def play_through_service(
    rig: RigConfig, args: argparse.Namespace, client: RigClient | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Upload, lease, play and follow ``args.drive``; the job record and its result.

    Raises
    ------
    DriveLimitError
        The service's pre-flight refused the uploaded drive.
    RigctlError
        No service, the lease or the play refused, or the job failed.
    """
    from pathlib import Path

    from rigctl.client import CommandRefused

    path = Path(args.drive)
    with client or service_client(rig, args) as c:
        c.acquire()
        check = c.upload(path, join=args.join)
        if not check["preflight"]["ok"]:
            raise DriveLimitError(
                f"the service's pre-flight refused {path.name}: {check['preflight']['error']}"
            )
        try:
            job = c.play(check["name"], join=args.join)
        except CommandRefused as exc:
            if "pre-flight" in str(exc.reply.get("reason")):
                raise DriveLimitError(str(exc.reply.get("reason"))) from None
            raise
        logger.info("job %s queued on %s", job, c.prefix)
        rec = _follow(c, job)
    if rec["result"] is None:
        raise RigctlError(f"job {rec['id']} {rec['status']}: {rec.get('error') or 'no result'}")
    return rec, rec["result"]


def summary_view(result: dict[str, Any], sample_rate_hz: float) -> Any:
    """The service's result dict as the attributes ``rigctl play``'s summary reads."""
    from rigctl.runtime.trips import TripRecord

    trip = result.get("trip")
    tr = None
    if trip:
        tr = TripRecord(
            trip.get("type", "trip"),
            str(trip.get("reason")),
            str(trip.get("message")),
            float(trip.get("time_s") or 0.0),
            int(trip.get("cycle") or 0),
            trip.get("channel"),
            trip.get("value"),
            trip.get("limit"),
            str(trip.get("source", "supervisor")),
            trip.get("details"),
        )
    return SimpleNamespace(
        samples=result["samples"],
        response=SimpleNamespace(sample_rate=sample_rate_hz),
        clock=result["clock"],
        ramp_in_s=result["ramp_in_s"],
        ramp_out_s=result["ramp_out_s"],
        join_in_s=result.get("join_in_s", 0.0),
        join_out_s=result.get("join_out_s", 0.0),
        timing=SimpleNamespace(
            cycles=result["cycles"],
            overruns=result["overruns"],
            lateness_us=result["lateness_us"],
            compute_us=result["compute_us"],
        ),
        dropped_blocks=result["dropped_blocks"],
        recording=result.get("output"),
        consumer_errors=result.get("consumer_errors") or {},
        trip=tr,
    )
