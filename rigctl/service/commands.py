"""The command handlers of the service API (one method per command).

Each handler runs in a Zenoh thread, checks its request, and either answers
at once (``status``, the lease, ``drives/*``, ``stop``, ``abort``) or queues
a :class:`~rigctl.service.jobs.Job` for the rig thread and answers with its
id. A handler raises :class:`~rigctl.service.protocol.RequestError` or
:class:`~rigctl.errors.InputError` to refuse; :meth:`CommandHandlers.dispatch`
turns that into the reply, so a malformed request gets a refusal that says
what was wrong and never an exception in the service.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from drivers.base import State
from rigctl.errors import DriveLimitError, InputError
from rigctl.iteration.identify import IdentifySettings, identify_rig, save_identification
from rigctl.iteration.run import run_session
from rigctl.iteration.update import IterationSettings
from rigctl.runtime.play import preflight
from rigctl.service.access import authentication, lease_identity
from rigctl.service.jobs import Job, ServiceRecorder, home_drive, jog_drive
from rigctl.service.lease import LeaseManager
from rigctl.service.protocol import (
    MOVING_COMMANDS,
    Request,
    RequestError,
    optional_number,
    optional_str,
)
from rigctl.service.zero import measure_rest

if TYPE_CHECKING:
    from rigctl.signals import TimeHistory

__all__ = ["CommandHandlers"]

_JOINS = ("refuse", "ramp")


class CommandHandlers:
    """The API of one :class:`~rigctl.service.service.RigService`."""

    def __init__(self, service: Any) -> None:  # RigService (which imports this module)
        self.service = service
        self.rig = service.rig
        self.lease = LeaseManager(service.rig.service.lease_timeout_s)

    def dispatch(self, req: Request) -> dict[str, Any]:
        """The reply to ``req`` (never raises for a bad request)."""
        svc = self.service
        name = req.command.replace("/", "_")
        try:
            if req.command in MOVING_COMMANDS:
                ok, why = self.lease.check(req.token)
                if not ok:
                    return svc.reply(req.command, False, why)
            accepted, reason, result = getattr(self, f"cmd_{name}")(req)
        except (RequestError, InputError) as exc:
            return svc.reply(req.command, False, str(exc))
        return svc.reply(req.command, accepted, reason, result)

    # -- watching ------------------------------------------------------------------

    def cmd_status(self, req: Request) -> tuple[bool, str, dict[str, Any]]:
        svc = self.service
        runner = svc.runner
        job_id = optional_str(req.body, "job", 64)
        hold = {} if runner is None else runner.hold_info()
        with svc.lock:
            jobs = [j.to_dict() for j in svc.jobs.values()]
            current = None if svc.job is None else svc.job.to_dict()
        result: dict[str, Any] = {
            "rig": self.rig.name,
            "state": svc.state,
            "lifecycle": None if runner is None else runner.state().name,
            "fault_reason": None if runner is None else runner.fault_reason() or None,
            "clock": None if runner is None else runner.clock_kind,
            "process": None if runner is None else runner.process,
            "lease": self.lease.describe(),
            "job": current,
            "zero": svc.zero,
            "positions_m": None if runner is None else hold["positions_m"],
            "hold_cycles": None if runner is None else hold["cycles"],
            "authentication": authentication(self.rig),
            "started_s": svc.started_s,
        }
        if job_id:
            match = [j for j in jobs if j["id"] == job_id]
            if not match:
                return False, f"no job {job_id!r} (the last {len(jobs)} are kept)", result
            result["job"] = match[0]
        else:
            result["jobs"] = jobs[-10:]
        return True, svc.state, result

    def cmd_drives_list(self, req: Request) -> tuple[bool, str, dict[str, Any]]:
        drives = self.service.store.list()
        return True, f"{len(drives)} drive(s)", {"drives": drives}

    # -- the lease -------------------------------------------------------------------

    def cmd_lease_acquire(self, req: Request) -> tuple[bool, str, dict[str, Any] | None]:
        svc = self.service
        assert svc.monitor is not None
        claimed = optional_str(req.body, "identity", 120)
        identity, why = lease_identity(self.rig, svc.monitor.session, req.client, claimed)
        if identity is None:
            return False, why, None
        lease, why = self.lease.acquire(req.client, identity)
        if lease is None:
            return False, why, {"lease": self.lease.describe()}
        return (
            True,
            f"lease granted to {req.client!r} ({identity})",
            {
                "token": lease.token,
                "timeout_s": self.lease.timeout_s,
                "holder": lease.holder,
                "identity": identity,
            },
        )

    def cmd_lease_renew(self, req: Request) -> tuple[bool, str, dict[str, Any] | None]:
        ok, why = self.lease.renew(req.token)
        return ok, why or "renewed", {"lease": self.lease.describe()} if ok else None

    def cmd_lease_release(self, req: Request) -> tuple[bool, str, None]:
        ok, why = self.lease.release(req.token)
        return ok, why or "released", None

    # -- files ---------------------------------------------------------------------

    def cmd_drives_put(self, req: Request) -> tuple[bool, str, dict[str, Any]]:
        limit = self.rig.service.max_upload_bytes
        name = optional_str(req.body, "name", 100)
        if not name:
            raise RequestError("drives/put needs 'name' (the file name, with its extension)")
        data = req.attachment
        if not data:
            raise RequestError("drives/put needs the file as the query's attachment")
        if len(data) > limit:
            raise RequestError(
                f"upload of {len(data)} bytes is over service.max_upload_bytes ({limit})"
            )
        _, th = self.service.store.put(name, data)
        join = self._join(req)
        try:
            preflight(self.rig, th, join=join)
            check: dict[str, Any] = {"ok": True, "error": None}
        except DriveLimitError as exc:
            check = {"ok": False, "error": str(exc)}
        result = {
            "name": name,
            "bytes": len(data),
            "samples": th.n_samples,
            "duration_s": th.duration,
            "channels": th.names,
            "preflight": check,
        }
        word = "passes" if check["ok"] else "FAILS"
        return True, f"stored {name}; it {word} pre-flight as a drive", result

    # -- motion --------------------------------------------------------------------

    def _join(self, req: Request) -> str | None:
        join = optional_str(req.body, "join", 16) or None
        if join is not None and join not in _JOINS:
            raise RequestError(f"'join' must be one of {', '.join(_JOINS)}, got {join!r}")
        return join

    def _ready(self, *, allow_fault: bool = False) -> str | None:
        svc = self.service
        busy = svc.busy_reason()
        if busy:
            return busy
        runner = svc.runner
        if runner is None:
            return "the service has no driver"
        if runner.state() is State.FAULT and not allow_fault:
            return f"the rig is in FAULT ({runner.fault_reason()}); send 'reset' when it is safe"
        return None

    def _queue(self, req: Request, kind: str, args: dict[str, Any], work) -> tuple:
        job = Job(kind, args, req.client, work)
        with self.service.lock:
            why = self._ready(allow_fault=kind == "reset")
            if why:
                return False, why, None
            self.service.submit(job)
        return True, f"job {job.id} ({kind}) queued", {"job": job.id}

    def _play_job(
        self, req: Request, kind: str, drive: TimeHistory, args: dict[str, Any], join: str | None
    ) -> tuple:
        preflight(self.rig, drive, join=join)  # DriveLimitError: refused, nothing queued
        svc = self.service

        def work(job: Job) -> dict[str, Any]:
            assert svc.runner is not None and svc.monitor is not None
            path = svc.store.recordings / f"{job.id}.mcap"
            meta = {
                "command": f"rigctl serve {kind}",
                "job": job.id,
                "client": job.client,
                **{k: str(v) for k, v in args.items()},
            }
            first = {
                "type": "command",
                "time_s": None,
                "command": kind,
                "job": job.id,
                "client": job.client,
                "request": args,
                "accepted": True,
            }
            rec = ServiceRecorder(
                path,
                chunk_period_s=self.rig.recording.chunk_period_s,
                capacity=self.rig.recording.queue_blocks,
                metadata=meta,
                first_events=[first],
            )
            svc.recorder = rec
            result = svc.runner.run(
                drive, consumers=(rec, *svc.monitor.consumers), metadata=meta, join=join
            )
            out = result.to_dict()
            out["output"] = str(path)
            return out

        return self._queue(req, kind, args, work)

    def cmd_play(self, req: Request) -> tuple:
        name = optional_str(req.body, "drive", 100)
        if not name:
            raise RequestError("play needs 'drive' (a name from drives/list)")
        join = self._join(req)
        why = self._ready()
        if why:
            return False, why, None
        drive = self.service.store.load(name)
        try:
            return self._play_job(req, "play", drive, {"drive": name, "join": join}, join)
        except DriveLimitError as exc:
            return False, f"pre-flight refused {name}: {exc}", None

    def cmd_home(self, req: Request) -> tuple:
        return self._play_job(req, "home", home_drive(self.rig, source="service home"), {}, None)

    def cmd_jog(self, req: Request) -> tuple:
        offsets = req.body.get("positions_m")
        dwell = optional_number(req.body, "dwell_s", 0.0, 60.0, 0.5)
        assert dwell is not None
        drive = jog_drive(
            self.rig, offsets if isinstance(offsets, dict) else {}, dwell, source="service jog"
        )
        args = {"positions_m": offsets, "dwell_s": dwell}
        try:
            return self._play_job(req, "jog", drive, args, None)
        except DriveLimitError as exc:
            return False, f"pre-flight refused the jog: {exc}", None

    def cmd_zero(self, req: Request) -> tuple:
        frames = optional_number(req.body, "frames", 10, 100_000, self.rig.service.zero_frames)
        svc = self.service

        def work(job: Job) -> dict[str, Any]:
            assert svc.runner is not None
            svc.zero = measure_rest(self.rig, svc.runner, int(frames))
            return svc.zero

        return self._queue(req, "zero", {"frames": int(frames)}, work)

    def cmd_reset(self, req: Request) -> tuple:
        svc = self.service

        def work(job: Job) -> dict[str, Any]:
            assert svc.runner is not None
            runner = svc.runner
            if runner.state() is not State.FAULT:
                return {"reset": False, "lifecycle": runner.state().name}
            # DriverStateError when the backend refuses: the job fails
            return {"reset": True, "lifecycle": runner.reset()}

        return self._queue(req, "reset", {}, work)

    def cmd_identify(self, req: Request) -> tuple:
        changes = {
            "duration_s": optional_number(req.body, "duration_s", 1.0, 3600.0),
            "level_rms_m": optional_number(req.body, "level_rms_m", 1e-6, 0.5),
        }
        settings = IdentifySettings.from_config(self.rig.iteration.identify, **changes)
        svc = self.service

        def work(job: Job) -> dict[str, Any]:
            assert svc.runner is not None and svc.monitor is not None
            ident = identify_rig(
                self.rig,
                settings,
                consumers=svc.monitor.consumers,
                **svc.runner.identify_options(),
            )
            path = save_identification(svc.store.identify / f"{job.id}.mcap", ident)
            return {
                "frf": str(path),
                "notices": list(ident.notices),
                "n_averages": ident.frf.n_averages,
                "clock": ident.clock,
            }

        return self._queue(
            req, "identify", {k: v for k, v in changes.items() if v is not None}, work
        )

    def cmd_iterate(self, req: Request) -> tuple:
        svc = self.service
        target = optional_str(req.body, "target", 100)
        if not target:
            raise RequestError("iterate needs 'target' (a name from drives/list)")
        target_path = svc.store.path(target)
        frf_job = optional_str(req.body, "frf_job", 64)
        frf_path = None
        if frf_job:
            frf_path = svc.store.identify / f"{frf_job}.mcap"
            if not frf_path.is_file():
                raise RequestError(f"no FRF of an identify job {frf_job!r}")
        n = optional_number(req.body, "max_iterations", 1, 100)
        assert svc.runner is not None
        options = svc.runner.session_options()
        settings = IterationSettings.from_config(
            self.rig.iteration, max_iterations=None if n is None else int(n)
        )

        def work(job: Job) -> dict[str, Any]:
            assert svc.runner is not None and svc.monitor is not None
            monitor = svc.monitor

            def on_event(kind: str, data: dict[str, Any]) -> None:
                if kind == "iteration":
                    rec = data.get("record", {})
                    job.progress = {
                        "iteration": rec.get("iteration"),
                        "iterations": settings.max_iterations,
                    }
                    monitor.publish_iteration(
                        {**rec, "iterations": settings.max_iterations, "job": job.id}
                    )
                elif kind == "play":
                    job.progress = {**job.progress, "playing": data.get("label")}
                    monitor.set_activity(f"serve: iterate {job.id}: {data.get('label')}")

            res = run_session(
                self.rig,
                target_path,
                svc.store.sessions / job.id,
                settings=settings,
                frf_path=frf_path,
                driver=options["driver"],
                on_event=on_event,
                play_options={**options["play_options"], "consumers": monitor.consumers},
                rest=options["rest"],
            )
            return res.to_dict()

        args = {
            "target": target,
            "frf_job": frf_job or None,
            "max_iterations": settings.max_iterations,
        }
        return self._queue(req, "iterate", args, work)

    def cmd_stop(self, req: Request) -> tuple:
        what = self.service.abort_job(f"stop from {req.client!r}", "service")
        return True, what, None

    def cmd_abort(self, req: Request) -> tuple:
        # Not reached: RigService._on_query aborts first, before reading the
        # message, and replies itself (from anyone, always).
        return True, self.service.abort_job("abort on api/abort", "service"), None
