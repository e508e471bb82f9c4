"""A Python client of ``rigctl serve`` for lab scripts.

Example (the test sequence of ``docs/service.md``)::

    from rigctl.client import RigClient

    with RigClient.for_rig("rig.toml", client="durability-lab") as rig:
        rig.acquire()                             # the lease, renewed in the background
        rig.upload("drives/pave-3.mcap")          # pre-flighted on the service
        job = rig.play("pave-3.mcap")
        done = rig.wait(job, timeout_s=600)
        print(done["status"], rig.results(job)["output"])

Every call sends one request to ``<prefix>/api/<command>`` and returns the
reply's ``result``; a refusal raises :class:`CommandRefused` with the
service's reason, no reply at all raises :class:`ServiceUnavailable`.
:meth:`RigClient.abort` never needs the lease.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rigctl.errors import RigctlError

__all__ = ["CommandRefused", "RigClient", "ServiceUnavailable"]

#: Job states after which a job does not change any more.
FINAL = ("done", "aborted", "tripped", "failed", "cancelled")


class ServiceUnavailable(RigctlError):
    """No service answered (not running, wrong endpoint or prefix, not authenticated)."""


class CommandRefused(RigctlError):
    """The service refused a command; :attr:`reply` is its whole reply."""

    def __init__(self, reply: dict[str, Any]) -> None:
        super().__init__(f"{reply.get('command')}: refused: {reply.get('reason')}")
        self.reply = reply


class RigClient:
    """A connection to one rig's service.

    Parameters
    ----------
    connect : sequence of str
        The service's Zenoh endpoints (``tcp/127.0.0.1:7447``).
    prefix : str
        The rig's key prefix (``rigctl/<rig>``).
    client : str
        This client's name, in the service's records (and, with user/password
        authentication, what ``service.access`` is checked against).
    timeout_s : float
        How long to wait for a reply (s).
    user, password : str, optional
        Zenoh user/password login.
    tls : TlsConfig, optional
        Certificates for a ``tls/`` endpoint (mutual TLS).
    identity : str, optional
        ``"cert:<CN>"`` of this client's certificate, when several are connected.
    """

    def __init__(
        self,
        connect: Sequence[str],
        prefix: str,
        *,
        client: str = "rigctl-client",
        timeout_s: float = 5.0,
        user: str | None = None,
        password: str | None = None,
        tls: Any = None,
        identity: str = "",
    ) -> None:
        self.connect_endpoints = list(connect)
        self.prefix = prefix.strip("/")
        self.client = client
        self.timeout_s = float(timeout_s)
        self.identity = identity
        self._auth = {"user": user, "password": password, "tls": tls}
        self._session: Any = None
        self.token: str | None = None
        self.lease_timeout_s: float | None = None
        self._renewer: threading.Thread | None = None
        self._stop = threading.Event()
        #: Why the background renewal stopped (None while it runs or never ran).
        self.lease_error: str | None = None

    @classmethod
    def for_rig(cls, config: Any = None, **kwargs: Any) -> RigClient:
        """A client for the service of the rig in ``config`` (a path, a
        :class:`~rigctl.config.RigConfig` or None for the default rig): its
        listen endpoints, key prefix and authentication settings."""
        from rigctl.config import RigConfig, load_rig_config
        from rigctl.monitoring.session import resolve_prefix

        rig = config if isinstance(config, RigConfig) else load_rig_config(config)
        mon = rig.monitoring
        kwargs.setdefault("user", mon.user)
        kwargs.setdefault("password", mon.password)
        kwargs.setdefault("tls", mon.tls)
        return cls(mon.listen, resolve_prefix(mon.key_prefix, rig.name), **kwargs)

    # -- connection ------------------------------------------------------------------

    def open(self) -> RigClient:
        import zenoh

        from rigctl.monitoring.session import build_zenoh_config, zenoh_error_message

        if self._session is not None:
            return self
        # Client mode: opening fails when no endpoint accepts the session (a
        # wrong password, no service), where a peer would wait and retry.
        cfg = build_zenoh_config(
            mode="client", listen=[], connect=self.connect_endpoints, **self._auth
        )
        try:
            self._session = zenoh.open(cfg)
        except zenoh.ZError as exc:
            raise ServiceUnavailable(
                f"cannot connect to {', '.join(self.connect_endpoints)}: {zenoh_error_message(exc)}"
            ) from None
        return self

    def close(self) -> None:
        """Give the lease back (if held) and close the session."""
        self._stop.set()
        if self._renewer is not None:
            self._renewer.join(timeout=5.0)
            self._renewer = None
        if self.token is not None and self._session is not None:
            with contextlib.suppress(RigctlError):
                self.release()
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> RigClient:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- requests --------------------------------------------------------------------

    def request(
        self,
        command: str,
        body: Mapping[str, Any] | None = None,
        *,
        attachment: bytes | None = None,
        payload: bytes | None = None,
        timeout_s: float | None = None,
    ) -> dict[str, Any]:
        """Send one request and return the whole reply (accepted or not).

        ``payload`` sends raw bytes instead of ``body`` (to test the service).

        Raises
        ------
        ServiceUnavailable
            No reply within the timeout.
        """
        if self._session is None:
            self.open()
        if payload is None:
            obj = {"client": self.client, **(dict(body) if body else {})}
            if self.token is not None and "token" not in obj:
                obj["token"] = self.token
            payload = json.dumps(obj).encode()
        key = f"{self.prefix}/api/{command}"
        t = self.timeout_s if timeout_s is None else timeout_s
        kwargs: dict[str, Any] = {"payload": payload, "timeout": t}
        if attachment is not None:
            kwargs["attachment"] = attachment
        for reply in self._session.get(key, **kwargs):
            if reply.ok is not None:
                try:
                    return json.loads(reply.ok.payload.to_bytes())
                except ValueError as exc:
                    raise ServiceUnavailable(f"{key}: unreadable reply: {exc}") from None
        raise ServiceUnavailable(
            f"no reply on {key} within {t:g} s (is `rigctl serve` running "
            f"and reachable on {', '.join(self.connect_endpoints)}?)"
        )

    def call(self, command: str, body: Mapping[str, Any] | None = None, **kwargs: Any) -> Any:
        """:meth:`request`, then the reply's ``result``; a refusal raises
        :class:`CommandRefused`."""
        reply = self.request(command, body, **kwargs)
        if not reply.get("accepted"):
            raise CommandRefused(reply)
        return reply.get("result")

    # -- the lease -------------------------------------------------------------------

    def acquire(self, *, renew: bool = True) -> dict[str, Any]:
        """Take the lease; with ``renew`` a thread renews it at a third of its timeout."""
        body = {"identity": self.identity} if self.identity else None
        result = self.call("lease/acquire", body)
        self.token = result["token"]
        self.lease_timeout_s = float(result["timeout_s"])
        if renew:
            self._stop.clear()
            self._renewer = threading.Thread(
                target=self._renew_loop, name="rigctl-lease", daemon=True
            )
            self._renewer.start()
        return result

    def _renew_loop(self) -> None:
        assert self.lease_timeout_s is not None
        period = self.lease_timeout_s / 3.0
        while not self._stop.wait(period):
            try:
                reply = self.request("lease/renew", timeout_s=period)
            except ServiceUnavailable as exc:
                self.lease_error = str(exc)
                continue
            if not reply.get("accepted"):
                self.lease_error = str(reply.get("reason"))
                return

    def renew(self) -> None:
        self.call("lease/renew")

    def release(self) -> None:
        """Give the lease back (stops the renewal)."""
        self._stop.set()
        try:
            self.call("lease/release")
        finally:
            self.token = None

    # -- commands --------------------------------------------------------------------

    def status(self, job: str | None = None) -> dict[str, Any]:
        return self.call("status", {"job": job} if job else None)

    def drives(self) -> list[dict[str, Any]]:
        return self.call("drives/list")["drives"]

    def upload(
        self, path: str | Path, name: str | None = None, join: str | None = None
    ) -> dict[str, Any]:
        """Upload a drive (or target) file; the result says whether it passes pre-flight."""
        p = Path(path)
        body: dict[str, Any] = {"name": name or p.name}
        if join:
            body["join"] = join
        return self.call(
            "drives/put", body, attachment=p.read_bytes(), timeout_s=max(self.timeout_s, 30.0)
        )

    def play(self, drive: str, join: str | None = None) -> str:
        """Queue a play of an uploaded drive; returns the job id."""
        return self.call("play", {"drive": drive, **({"join": join} if join else {})})["job"]

    def identify(self, **settings: Any) -> str:
        return self.call("identify", settings)["job"]

    def iterate(self, target: str, **settings: Any) -> str:
        return self.call("iterate", {"target": target, **settings})["job"]

    def zero(self, frames: int | None = None) -> str:
        return self.call("zero", {"frames": frames} if frames else None)["job"]

    def jog(self, positions_m: Mapping[str, float], dwell_s: float = 0.5) -> str:
        return self.call("jog", {"positions_m": dict(positions_m), "dwell_s": dwell_s})["job"]

    def home(self) -> str:
        return self.call("home")["job"]

    def reset(self) -> str:
        return self.call("reset")["job"]

    def stop(self) -> str:
        """Ramp a running job home (needs the lease)."""
        return self.request("stop")["reason"]

    def abort(self, reason: str = "") -> dict[str, Any]:
        """Abort whatever runs (no lease needed); the whole reply."""
        return self.request("abort", {"reason": reason} if reason else None)

    def wait(self, job: str, timeout_s: float = 600.0, poll_s: float = 0.1) -> dict[str, Any]:
        """Wait until ``job`` has finished; its record.

        Raises
        ------
        TimeoutError
            Still running after ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            rec = self.status(job)["job"]
            if rec["status"] in FINAL:
                return rec
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job} is still {rec['status']} after {timeout_s:g} s")
            time.sleep(poll_s)

    def results(self, job: str) -> dict[str, Any] | None:
        """The result of a finished job (the play summary, with ``"output"``
        the recording's path on the service's machine)."""
        return self.status(job)["job"]["result"]
