"""Zenoh session settings and key expressions for rigctl's live monitoring.

Zenoh's own defaults listen on every interface and scout by multicast; rigctl
never relies on them. Every session built here states its mode, its listen
and connect endpoints (an empty list means none, not "Zenoh's default") and
whether multicast scouting is on (off unless a rig configuration says so).

Mapping of :class:`rigctl.config.MonitoringConfig` to Zenoh's configuration
keys (documented for deployments in ``docs/monitoring.md``):

=======================================  =================================================
rigctl                                   Zenoh key
=======================================  =================================================
``mode``                                 ``mode``
``listen``                               ``listen/endpoints``
``connect``                              ``connect/endpoints``
``multicast_scouting``                   ``scouting/multicast/enabled``
``tls.root_ca_certificate``              ``transport/link/tls/root_ca_certificate``
``tls.listen_certificate``               ``transport/link/tls/listen_certificate``
``tls.listen_private_key``               ``transport/link/tls/listen_private_key``
``tls.connect_certificate``              ``transport/link/tls/connect_certificate``
``tls.connect_private_key``              ``transport/link/tls/connect_private_key``
``tls.enable_mtls``                      ``transport/link/tls/enable_mtls``
``user``, ``password``                   ``transport/auth/usrpwd/user``, ``.../password``
``auth_dictionary_file``                 ``transport/auth/usrpwd/dictionary_file``
=======================================  =================================================

``tls.enable_mtls`` defaults to true when both the connect certificate and key
are given (a session with a client identity presents it); a listener that
requires client certificates sets it explicitly.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rigctl.errors import ConfigError

if TYPE_CHECKING:
    import zenoh

    from rigctl.config import MonitoringConfig, RigConfig

__all__ = [
    "KeyExpressions",
    "build_zenoh_config",
    "config_from_monitoring",
    "resolve_prefix",
    "rig_keys",
    "zenoh_error_message",
]

_MODES = ("peer", "client", "router")
#: Reconnection back-off of sessions that wait for a peer (ms): short, so a
#: monitor started before the rig sees it within a fraction of a second.
_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}


@dataclass(frozen=True)
class KeyExpressions:
    """The key expressions of one rig, under ``prefix`` (no trailing slash)."""

    prefix: str

    @property
    def state(self) -> str:
        return f"{self.prefix}/state"

    @property
    def samples(self) -> str:
        return f"{self.prefix}/samples"

    @property
    def iteration(self) -> str:
        return f"{self.prefix}/iteration"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events"

    @property
    def info(self) -> str:
        return f"{self.prefix}/info"

    @property
    def abort(self) -> str:
        return f"{self.prefix}/cmd/abort"

    @property
    def all(self) -> str:
        """Everything the rig publishes (``<prefix>/**``)."""
        return f"{self.prefix}/**"


def resolve_prefix(template: str, rig_name: str) -> str:
    """Fill ``{rig}`` into a key-prefix template and check the result.

    Raises
    ------
    ConfigError
        For an empty prefix or one with wildcards or empty chunks, which
        would publish onto other rigs' keys.
    """
    prefix = template.replace("{rig}", rig_name).strip("/")
    chunks = prefix.split("/")
    if not prefix or any(not c for c in chunks):
        raise ConfigError(f"monitoring.key_prefix {template!r} gives an empty key chunk")
    bad = [c for c in chunks if any(ch in c for ch in "*$?#")]
    if bad:
        raise ConfigError(
            f"monitoring.key_prefix {template!r}: chunk(s) {bad} hold wildcard characters "
            "(* $ ? #); a prefix must be a plain key"
        )
    return prefix


def _check_endpoints(what: str, endpoints: Sequence[str]) -> list[str]:
    out = []
    for ep in endpoints:
        if not isinstance(ep, str) or "/" not in ep or ep.startswith("/"):
            raise ConfigError(
                f"monitoring.{what}: endpoint {ep!r} is not of the form <protocol>/<address>, "
                "e.g. tcp/127.0.0.1:7447"
            )
        out.append(ep)
    return out


def build_zenoh_config(
    *,
    mode: str,
    listen: Sequence[str],
    connect: Sequence[str],
    multicast_scouting: bool = False,
    tls: Any = None,
    user: str | None = None,
    password: str | None = None,
    auth_dictionary_file: str | None = None,
) -> zenoh.Config:
    """A :class:`zenoh.Config` with every network-facing key set explicitly.

    Parameters
    ----------
    mode : {"peer", "client", "router"}
    listen, connect : sequence of str
        Zenoh endpoints (``tcp/127.0.0.1:7447``, ``tls/host:7447``); an empty
        ``listen`` means the session listens nowhere.
    multicast_scouting : bool
        Off unless asked for: multicast leaves the machine.
    tls : TlsConfig or None
        Certificate paths (see the module table).
    user, password : str, optional
        Zenoh user/password authentication (both or neither).
    auth_dictionary_file : str, optional
        ``user:password`` lines accepted by a listening session.

    Raises
    ------
    ConfigError
        For an unknown mode, a malformed endpoint, or a user without a
        password (or the reverse).
    """
    import zenoh

    if mode not in _MODES:
        raise ConfigError(f"monitoring.mode {mode!r} is not one of {', '.join(_MODES)}")
    listen_eps = _check_endpoints("listen", listen)
    connect_eps = _check_endpoints("connect", connect)
    if (user is None) != (password is None):
        raise ConfigError("monitoring.user and monitoring.password must be set together")
    cfg = zenoh.Config()
    settings: list[tuple[str, Any]] = [
        ("mode", mode),
        ("listen/endpoints", listen_eps),
        ("connect/endpoints", connect_eps),
        ("scouting/multicast/enabled", bool(multicast_scouting)),
        ("connect/retry", _RETRY),
    ]
    if tls is not None:
        for field in (
            "root_ca_certificate",
            "listen_certificate",
            "listen_private_key",
            "connect_certificate",
            "connect_private_key",
        ):
            value = getattr(tls, field, None)
            if value is not None:
                settings.append((f"transport/link/tls/{field}", str(value)))
        mtls = getattr(tls, "enable_mtls", None)
        if mtls is None:  # a session with a client identity presents it
            mtls = bool(
                getattr(tls, "connect_certificate", None)
                and getattr(tls, "connect_private_key", None)
            )
        if mtls:
            settings.append(("transport/link/tls/enable_mtls", True))
    if user is not None:
        settings.append(("transport/auth/usrpwd/user", user))
        settings.append(("transport/auth/usrpwd/password", password))
    if auth_dictionary_file is not None:
        settings.append(("transport/auth/usrpwd/dictionary_file", str(auth_dictionary_file)))
    for key, value in settings:
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh raises its own ZError
            raise ConfigError(f"zenoh rejects {key} = {value!r}: {exc}") from None
    return cfg


def config_from_monitoring(
    mon: MonitoringConfig,
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    mode: str | None = None,
) -> zenoh.Config:
    """The Zenoh configuration of a rig's monitoring settings.

    ``listen``, ``connect`` and ``mode`` replace the configured values when
    given (a monitor on another machine connects where the rig listens).
    """
    return build_zenoh_config(
        mode=mon.mode if mode is None else mode,
        listen=mon.listen if listen is None else listen,
        connect=mon.connect if connect is None else connect,
        multicast_scouting=mon.multicast_scouting,
        tls=mon.tls,
        user=mon.user,
        password=mon.password,
        auth_dictionary_file=getattr(mon, "auth_dictionary_file", None),
    )


def rig_keys(rig: RigConfig) -> KeyExpressions:
    """The key expressions of ``rig``."""
    return KeyExpressions(resolve_prefix(rig.monitoring.key_prefix, rig.name))


def zenoh_error_message(exc: BaseException) -> str:
    """Zenoh's error text without the Rust source locations it appends."""
    return re.sub(r" at /\S+", "", str(exc)).strip()
