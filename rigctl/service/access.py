"""Who may move the rig: the checks behind ``lease/acquire``.

Zenoh authenticates *connections*, not messages: the rig's session knows the
certificate common name of each mutual-TLS link (``Link.auth_identifier``)
and that a user/password login succeeded, but not which connection a query
came through, nor the user name of a login. The rules follow from that
(``docs/service.md``, "Who may move the rig"):

No authentication configured
    The service listens and connects on loopback endpoints only
    (:func:`check_endpoints` refuses to start otherwise), and the lease is
    granted only while every open connection of its session comes from a
    loopback address. Anyone on the machine may then take the lease.
Mutual TLS (``monitoring.tls`` with ``enable_mtls``)
    Only clients with a certificate from the configured CA connect at all.
    The lease goes to a certificate named in ``service.access`` as
    ``"cert:<CN>"``: the one connected (a lone connection), or the one the
    request names in ``"identity"`` among those connected.
User/password (``monitoring.auth_dictionary_file``)
    Only clients with a login from the dictionary connect at all; Zenoh does
    not say which user sent a query, so the ``"client"`` name of the request
    must be in ``service.access`` (trusted among authenticated users).
"""

from __future__ import annotations

import ipaddress
from typing import TYPE_CHECKING, Any

from rigctl.errors import ConfigError
from rigctl.monitoring.abort import session_identity

if TYPE_CHECKING:
    from rigctl.config import RigConfig

__all__ = ["authentication", "check_endpoints", "is_loopback_endpoint", "lease_identity"]


def authentication(rig: RigConfig) -> str | None:
    """``"mtls"``, ``"usrpwd"`` or None: what the service's listener checks."""
    mon = rig.monitoring
    if mon.tls is not None and mon.tls.enable_mtls and mon.tls.listen_certificate:
        return "mtls"
    if mon.auth_dictionary_file:
        return "usrpwd"
    return None


def _host(address: str) -> str:
    """The host of ``tcp/127.0.0.1:7447`` / ``tcp/[::1]:7447`` / ``127.0.0.1:5``."""
    rest = address.split("/", 1)[1] if "/" in address else address
    rest = rest.split("#", 1)[0]
    if rest.startswith("["):
        return rest[1 : rest.find("]")] if "]" in rest else rest
    return rest.rsplit(":", 1)[0]


def is_loopback_endpoint(address: str) -> bool:
    """Whether a Zenoh endpoint or link address is on the loopback interface."""
    host = _host(address)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_endpoints(rig: RigConfig) -> None:
    """Refuse a service without authentication that is reachable off the machine.

    Raises
    ------
    ConfigError
        An endpoint that is not loopback while no authentication is configured.
    """
    if authentication(rig) is not None:
        return
    mon = rig.monitoring
    bad = [ep for ep in (*mon.listen, *mon.connect) if not is_loopback_endpoint(ep)]
    if bad:
        raise ConfigError(
            f"monitoring endpoints {bad} are not loopback: without authentication "
            "(monitoring.tls with enable_mtls, or monitoring.auth_dictionary_file) the service "
            "accepts loopback clients only"
        )
    if mon.multicast_scouting:
        raise ConfigError(
            "monitoring.multicast_scouting is on: without authentication the "
            "service accepts loopback clients only; turn scouting off"
        )


def lease_identity(
    rig: RigConfig, session: Any, client: str, claimed: str = ""
) -> tuple[str | None, str]:
    """Who would hold the lease: ``(identity, "")``, or ``(None, why not)``.

    Parameters
    ----------
    rig : RigConfig
        ``monitoring`` (what is authenticated) and ``service.access``.
    session : zenoh.Session
        The service's session (its open connections).
    client : str
        The request's ``"client"`` name.
    claimed : str
        The request's ``"identity"`` (``"cert:<CN>"``), for mutual TLS.
    """
    mode = authentication(rig)
    _, conns = session_identity(session, usrpwd=mode == "usrpwd")
    access = list(rig.service.access)
    if mode is None:
        remote = [c for c in conns if not is_loopback_endpoint(str(c.get("remote", "")))]
        if remote:
            return None, (
                f"connection(s) from {[c['remote'] for c in remote]} are not "
                "loopback: without authentication only loopback clients may move "
                "the rig"
            )
        return "loopback", ""
    if mode == "mtls":
        certs = sorted({f"cert:{c['cert_cn']}" for c in conns if c.get("cert_cn")})
        if claimed:
            name = claimed if claimed in certs else None
            if name is None:
                return None, f"identity {claimed!r} is not among the connected certificates"
        elif len(certs) == 1:
            name = certs[0]
        else:
            return None, (
                f"several certificates are connected ({', '.join(certs) or 'none'}): "
                "name yours in 'identity'"
            )
        if name not in access:
            return None, f"{name} is not in service.access ({', '.join(access) or 'empty'})"
        return name, ""
    if client not in access:
        return None, (
            f"client {client!r} is not in service.access ({', '.join(access) or 'empty'})"
        )
    return f"usrpwd:{client}", ""
