"""One controller at a time: the lease.

A client takes the lease (``lease/acquire``) and gets a token; commands that
move the rig carry the token; the holder renews it (``lease/renew``, the
client's heartbeat) more often than ``service.lease_timeout_s``. A lease
that is not renewed expires; the service then brings a moving rig to rest
(the controlled ramp home) and holds it. Anyone may watch and anyone may
abort; nobody else may move the rig while a lease is held.

The clock is injectable (``clock=``) so that expiry is tested without waiting.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["Lease", "LeaseManager"]


@dataclass
class Lease:
    """The current lease.

    Attributes
    ----------
    token : str
        The secret the holder sends with its commands.
    holder : str
        The client name the holder gave.
    identity : str
        Who the service's session authenticated (``"loopback"``, ``"cert:<CN>"``...).
    acquired_s, renewed_s : float
        Times on the manager's clock (s).
    """

    token: str
    holder: str
    identity: str
    acquired_s: float
    renewed_s: float


class LeaseManager:
    """Grants, renews, checks and expires the one lease of a rig (thread-safe).

    Parameters
    ----------
    timeout_s : float
        A lease not renewed for this long has expired (s).
    clock : callable, optional
        Monotonic time in seconds; default :func:`time.monotonic`.
    """

    def __init__(self, timeout_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._lease: Lease | None = None

    def acquire(self, holder: str, identity: str) -> tuple[Lease | None, str]:
        """Take the lease if it is free (or expired). Returns ``(lease, "")`` or
        ``(None, why not)``."""
        with self._lock:
            now = self._clock()
            current = self._lease
            if current is not None and now - current.renewed_s <= self.timeout_s:
                return None, (
                    f"the lease is held by {current.holder!r} ({current.identity}) since "
                    f"{now - current.acquired_s:.1f} s; one controller at a time"
                )
            lease = Lease(secrets.token_hex(16), holder, identity, now, now)
            self._lease = lease
            return lease, ""

    def renew(self, token: str) -> tuple[bool, str]:
        """Renew the lease of ``token``: ``(True, "")`` or ``(False, why not)``."""
        with self._lock:
            ok, why = self._valid(token)
            if ok:
                assert self._lease is not None
                self._lease.renewed_s = self._clock()
            return ok, why

    def release(self, token: str) -> tuple[bool, str]:
        """Give the lease back."""
        with self._lock:
            ok, why = self._valid(token)
            if ok:
                self._lease = None
            return ok, why

    def check(self, token: str) -> tuple[bool, str]:
        """Whether ``token`` is the live lease (without renewing it)."""
        with self._lock:
            return self._valid(token)

    def expire(self) -> Lease | None:
        """Drop and return a lease that has not been renewed in time (else None)."""
        with self._lock:
            lease = self._lease
            if lease is not None and self._clock() - lease.renewed_s > self.timeout_s:
                self._lease = None
                return lease
            return None

    def describe(self) -> dict[str, object] | None:
        """The lease for ``status`` (never the token), or None when free."""
        with self._lock:
            lease = self._lease
            if lease is None:
                return None
            now = self._clock()
            return {
                "holder": lease.holder,
                "identity": lease.identity,
                "held_s": now - lease.acquired_s,
                "expires_in_s": max(0.0, self.timeout_s - (now - lease.renewed_s)),
                "timeout_s": self.timeout_s,
            }

    def _valid(self, token: str) -> tuple[bool, str]:
        lease = self._lease
        if not token:
            return False, "this command needs the lease: send 'token' from lease/acquire"
        if lease is None:
            return False, "no lease is held (it expired or was released): acquire it again"
        if not secrets.compare_digest(token, lease.token):
            return False, f"the lease is held by {lease.holder!r}, not by this token"
        if self._clock() - lease.renewed_s > self.timeout_s:
            return False, "the lease has expired: acquire it again"
        return True, ""
