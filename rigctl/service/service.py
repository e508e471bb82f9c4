"""``rigctl serve``: the rig as a long-running service.

:class:`RigService` takes the rig lock, configures the one driver, measures
the rest readings (``zero``), arms the supervised hold at rest and serves
the command API (:mod:`rigctl.service.protocol`) on the rig's monitoring
session, next to the state, samples and events of :mod:`rigctl.monitoring`.

Runner. The rig moves in a real-time process of its own, or in this one,
as :func:`rigctl.service.choice.make_runner` chooses.

Threads. The *rig thread* (the main thread, :meth:`RigService.serve_forever`)
is the only one that drives the runner: it runs one job at a time and,
between jobs, calls the runner's hold every ``service.hold_period_s`` (a
supervised hold cycle in process; a look at the real-time process's own
hold otherwise).
Zenoh's threads run the command handlers: they parse, check the lease,
read and pre-flight drives and queue a job, or ask for an abort, and reply
at once. A watchdog thread expires leases: a lease that is not renewed
stops a running job with the controlled ramp home, and the rig holds.

Shutdown. SIGINT/SIGTERM stop a running job with the controlled ramp home
(a second signal does not skip it), then the service closes the driver and
the session and releases the lock.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import signal
import threading
import time
from collections import OrderedDict
from typing import TYPE_CHECKING, Any

from drivers.base import State
from rigctl.errors import InputError, RigctlError
from rigctl.jsonsafe import to_jsonable
from rigctl.monitoring.payload import encode_json
from rigctl.monitoring.publisher import Monitor
from rigctl.monitoring.session import rig_keys
from rigctl.runtime.riglock import RigLock
from rigctl.service.access import authentication, check_endpoints
from rigctl.service.choice import make_runner
from rigctl.service.commands import CommandHandlers
from rigctl.service.protocol import COMMANDS, REPLY_FORMAT, api_key, parse_request
from rigctl.service.store import ServiceStore
from rigctl.service.zero import measure_rest

if TYPE_CHECKING:
    import zenoh

    from drivers.base import RigDriver
    from rigctl.config import RigConfig
    from rigctl.service.jobs import Job, ServiceRecorder
    from rigctl.service.runner import Runner

__all__ = ["RigService"]

_log = logging.getLogger(__name__)
#: Jobs kept for ``status`` after they finished.
KEEP_JOBS = 50
#: How often the watchdog looks at the lease (s).
WATCHDOG_S = 0.05


class RigService:
    """The service of one rig.

    Parameters
    ----------
    rig : RigConfig
    clock : {"virtual", "realtime"}, optional
        The drive loop's clock (see :func:`rigctl.runtime.loop.clock_for`).
    driver : RigDriver, optional
        A driver object to serve (in this process); default: one made from
        ``rig.driver``.
    process : {"separate", "inline"}, optional
        Where a driver made from the configuration lives: ``"separate"`` (a
        real-time process) by default on a real-time clock, ``"inline"`` in
        virtual time or for a ``process_bound`` driver.

    Raises
    ------
    ConfigError
        From :meth:`start`: endpoints off the machine without authentication.
    RigBusyError
        From :meth:`start`: the rig is open in another process.
    """

    def __init__(
        self,
        rig: RigConfig,
        *,
        clock: str | None = None,
        driver: RigDriver | None = None,
        process: str | None = None,
    ) -> None:
        if process not in (None, "separate", "inline"):
            raise InputError(f"process must be 'separate' or 'inline', got {process!r}")
        self.rig = rig
        self.driver = driver
        self.process = process
        self.keys = rig_keys(rig)
        self.clock_request = clock
        self.store = ServiceStore(rig.service.state_dir)
        self.state = "starting"
        self.zero: dict[str, Any] | None = None
        self.started_s = time.time()
        self.lock = threading.RLock()
        self.job: Job | None = None
        self.jobs: OrderedDict[str, Job] = OrderedDict()
        self.recorder: ServiceRecorder | None = None
        self.shutdown_requested = threading.Event()
        self.runner: Runner | None = None
        self.monitor: Monitor | None = None
        self._riglock: RigLock | None = None
        self._queryables: list[Any] = []
        self._watchdog: threading.Thread | None = None
        self._signals = 0
        self.handlers = CommandHandlers(self)

    # -- life cycle ------------------------------------------------------------------

    def start(self) -> None:
        """Lock the rig, configure the driver, open the session, zero and hold."""
        rig = self.rig
        check_endpoints(rig)
        self._riglock = RigLock(
            rig,
            "rigctl serve",
            {
                "service": True,
                "key_prefix": self.keys.prefix,
                "listen": list(rig.monitoring.listen),
                "state_dir": str(self.store.root),
            },
        ).acquire()
        try:
            # The session first: opening it can hold the GIL for a while, which
            # a configured driver's heartbeat thread (CAN) must not wait out.
            self.monitor = Monitor(rig, activity="serve")
            self.monitor.add_abort_handler(self._on_remote_abort)
            self.runner = make_runner(
                self.rig, self.driver, self.clock_request, self.process,
                journal=self.store.root / "rt-journal.json",
            )  # fmt: skip
            self.monitor.attach(self.runner.supervisor)
            self.runner.settle()
            session = self.monitor.session
            for command in COMMANDS:
                key = api_key(self.keys.prefix, command)
                self._queryables.append(
                    session.declare_queryable(key, functools.partial(self._on_query, command))
                )
            self.zero = measure_rest(rig, self.runner, rig.service.zero_frames)
            self._set_state("holding", "rig zeroed and held at rest")
        except BaseException:
            self.close()
            raise
        self._watchdog = threading.Thread(
            target=self._watch, name="rigctl-service-watchdog", daemon=True
        )
        self._watchdog.start()
        self.log(
            {
                "command": "serve",
                "client": "service",
                "accepted": True,
                "reason": f"serving on {', '.join(rig.monitoring.listen)}",
                "clock": self.runner.clock_kind,
                "process": self.runner.process,
                "rt_pid": getattr(self.runner, "pid", None),
                "authentication": authentication(rig),
                "zero": self.zero,
            }
        )

    def install_signal_handlers(self) -> None:
        """SIGINT/SIGTERM: ramp home if moving, then exit (main thread only)."""

        def handler(signum: int, _frame: object) -> None:
            self._signals += 1
            name = signal.Signals(signum).name
            first = self._signals == 1
            self.request_shutdown(f"operator abort ({name})")
            msg = (
                f"rigctl serve: {name}: stopping; a moving rig ramps to home first"
                if first
                else f"rigctl serve: {name}: still ramping to home; the ramp is not skipped"
            )
            # logging's handler lock is re-entrant, so a signal arriving while
            # this thread logs does not deadlock; the CLI shows warnings on stderr
            with contextlib.suppress(OSError, ValueError):
                _log.warning(msg)

        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, handler)

    def request_shutdown(self, reason: str) -> None:
        """Stop serving: a running job ramps home, a queued one is cancelled."""
        self.shutdown_requested.set()
        self.abort_job(reason, "signal")

    def serve_forever(self) -> None:
        """The rig thread: jobs, and the supervised hold between them, until shutdown."""
        assert self.runner is not None
        period = self.rig.service.hold_period_s
        next_t = time.monotonic()
        while not self.shutdown_requested.is_set():
            job = self._take_job()
            if job is not None:
                self._run(job)
                next_t = time.monotonic()
                continue
            trip = self.runner.hold_step()
            runner = self.runner
            if trip is None and runner.state() is State.FAULT and self.state != "fault":
                # The driver faulted by itself (a lost link): no supervisor trip to report.
                why = runner.fault_reason()
                self._set_state("fault", f"driver fault at rest: {why}")
                self.publish_event(
                    {
                        "type": "warning",
                        "reason": "driver_fault",
                        "message": why,
                        "time_s": None,
                        "at_rest": True,
                    }
                )
                self.log(
                    {
                        "command": "hold",
                        "client": "service",
                        "accepted": False,
                        "reason": f"driver fault at rest: {why}",
                    }
                )
            if trip is not None:
                self._set_state("fault", f"tripped at rest: {trip.message}")
                self.publish_event({**trip.to_event(), "at_rest": True})
                self.log(
                    {
                        "command": "hold",
                        "client": "service",
                        "accepted": False,
                        "reason": f"supervisor trip at rest: {trip.message}",
                    }
                )
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()
        self._set_state("stopping", "shutdown")

    def close(self) -> None:
        """Undeclare the API, close the session and the driver, release the lock."""
        for q in self._queryables:
            with contextlib.suppress(Exception):
                q.undeclare()
        self._queryables = []
        self.shutdown_requested.set()
        if self.monitor is not None:
            with contextlib.suppress(Exception):
                self.monitor.close()
        if self.runner is not None:
            with contextlib.suppress(Exception):
                self.runner.close()
        if self._riglock is not None:
            self._riglock.release()
        if self.state != "stopped":
            self.state = "stopped"
            with contextlib.suppress(Exception):
                self.log(
                    {"command": "serve", "client": "service", "accepted": True, "reason": "stopped"}
                )

    # -- jobs ------------------------------------------------------------------------

    def busy_reason(self) -> str | None:
        """Why no new job can start now, or None."""
        job = self.job
        if self.shutdown_requested.is_set():
            return "the service is shutting down"
        if job is not None and job.active:
            return f"busy: job {job.id} ({job.kind}) is {job.status}; wait for it or stop it"
        return None

    def submit(self, job: Job) -> None:
        with self.lock:
            self.job = job
            self.jobs[job.id] = job
            while len(self.jobs) > KEEP_JOBS:
                self.jobs.popitem(last=False)

    def _take_job(self) -> Job | None:
        with self.lock:
            job = self.job
            if job is None or job.status != "queued":
                return None
            assert self.runner is not None
            # Under the lock that abort_job takes: an abort after this line
            # reaches this job; one before it cancelled the job.
            self.runner.supervisor.clear_abort()
            job.status = "running"
            job.started_s = time.time()
            return job

    def abort_job(self, reason: str, source: str, details: dict[str, Any] | None = None) -> str:
        """Stop the current job with the controlled ramp home; what happened."""
        with self.lock:
            job = self.job
            if job is None or not job.active:
                return "nothing is moving: the rig is held at rest"
            if job.status == "queued":
                job.status = "cancelled"
                job.finished_s = time.time()
                job.error = reason
                return f"job {job.id} ({job.kind}) cancelled before it started"
            assert self.runner is not None
            self.runner.abort(reason, source, details)
            return f"job {job.id} ({job.kind}): ramping to home"

    def _run(self, job: Job) -> None:
        assert self.runner is not None
        self._set_state("running", f"job {job.id} ({job.kind})")
        self.publish_event({"type": "job", "job": job.id, "kind": job.kind, "status": "running"})
        try:
            job.result = to_jsonable(job.work(job))
            trip = (job.result or {}).get("trip") or {}
            job.status = {"abort": "aborted", "trip": "tripped"}.get(trip.get("type", ""), "done")
            if job.result and job.result.get("stopped") in ("aborted", "tripped"):
                job.status = job.result["stopped"]
        except RigctlError as exc:
            job.status, job.error = "failed", f"{type(exc).__name__}: {exc}"
        except Exception as exc:
            job.status, job.error = "failed", f"internal error: {type(exc).__name__}: {exc}"
            _log.exception("job %s (%s) failed", job.id, job.kind)
        finally:
            self.recorder = None
            job.finished_s = time.time()
        self.runner.settle()  # the hold armed again (a failed arm faults the driver)
        if self.runner.state() is State.FAULT:
            self._set_state("fault", self.runner.fault_reason())
        else:
            self._set_state("holding", f"job {job.id} {job.status}")
        record = {
            "type": "job",
            "job": job.id,
            "kind": job.kind,
            "status": job.status,
            "error": job.error,
        }
        self.publish_event(record)
        self.log(
            {
                "command": f"job/{job.status}",
                "client": job.client,
                "accepted": True,
                "reason": job.error or job.status,
                "job": job.id,
                "kind": job.kind,
            }
        )

    # -- lease watchdog, remote abort --------------------------------------------------

    def _watch(self) -> None:
        while not self.shutdown_requested.wait(WATCHDOG_S):
            lost = self.handlers.lease.expire()
            if lost is None:
                continue
            what = self.abort_job(f"lease of {lost.holder!r} expired", "lease")
            self.log(
                {
                    "command": "lease/expired",
                    "client": lost.holder,
                    "accepted": True,
                    "reason": what,
                    "identity": lost.identity,
                }
            )
            self.publish_event(
                {
                    "type": "warning",
                    "reason": "lease_expired",
                    "holder": lost.holder,
                    "message": what,
                    "time_s": None,
                }
            )

    def _on_remote_abort(self, sender: str, reason: str) -> None:
        # cmd/abort already asked the supervisor; cancel a job not yet started.
        self.abort_job(f"remote abort on cmd/abort from {sender!r}", "zenoh")

    # -- queries ---------------------------------------------------------------------

    def _on_query(self, command: str, query: zenoh.Query) -> None:
        """A command (Zenoh thread). Nothing escapes: every request gets a reply."""
        t = time.time()
        aborted = None
        if command == "abort":
            # From anyone, always, before anything of the message is read.
            aborted = self.abort_job("abort on api/abort", "service")
        try:
            payload = b"" if query.payload is None else query.payload.to_bytes()
            attachment = b"" if query.attachment is None else query.attachment.to_bytes()
            req = parse_request(command, payload, attachment)
            if aborted is not None:
                client = "unknown" if isinstance(req, str) else req.client
                reply = self.reply(
                    command, True, aborted, {"parse_error": req if isinstance(req, str) else None}
                )
                summary: dict[str, Any] = (
                    {}
                    if isinstance(req, str)
                    else {k: v for k, v in req.body.items() if k != "token"}
                )
            elif isinstance(req, str):
                reply = self.reply(command, False, req)
                client = "unknown"
                summary = {"bytes": len(payload)}
            else:
                client = req.client
                summary = {k: v for k, v in req.body.items() if k != "token"}
                if attachment:
                    summary["attachment_bytes"] = len(attachment)
                reply = self.handlers.dispatch(req)
        except Exception as exc:
            _log.exception("command %s failed", command)
            reply = self.reply(
                command,
                aborted is not None,
                aborted or f"internal error: {type(exc).__name__}: {exc}",
            )
            client, summary = "unknown", {}
        with contextlib.suppress(Exception):
            query.reply(query.key_expr, encode_json(reply))
        record = {
            "command": command,
            "client": client,
            "request": summary,
            "accepted": reply["accepted"],
            "reason": reply["reason"],
            "received_s": t,
            "reply": reply.get("result"),
        }
        with contextlib.suppress(Exception):
            self.log(record)

    def reply(
        self, command: str, accepted: bool, reason: str, result: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        return {
            "format": REPLY_FORMAT,
            "command": command,
            "accepted": bool(accepted),
            "reason": reason,
            "wall_time_s": time.time(),
            "result": to_jsonable(result),
        }

    # -- records ---------------------------------------------------------------------

    def log(self, record: dict[str, Any]) -> None:
        """Every command: in the service log, the log file, the events and the
        recording of the job that runs."""
        full = {"wall_time_s": time.time(), **record}
        self.store.log(full)
        _log.info(
            "%s from %s: %s (%s)",
            record.get("command"),
            record.get("client"),
            "accepted" if record.get("accepted") else "refused",
            record.get("reason"),
        )
        event = {"type": "command", "time_s": None, **full}
        rec = self.recorder
        if rec is not None and rec.open:
            rec.offer_event(event)
        self.publish_event(event)

    def publish_event(self, event: dict[str, Any]) -> None:
        if self.monitor is not None:
            with contextlib.suppress(Exception):
                self.monitor.publish_event(event)

    def _set_state(self, state: str, reason: str) -> None:
        self.state = state
        if self.monitor is not None:
            with contextlib.suppress(Exception):
                self.monitor.publish_state(activity=f"serve: {state}", reason=reason)
