"""Remote aborts: reading what an abort message claims, and what the rig's
Zenoh session can prove about who sent it.

Any message on ``<prefix>/cmd/abort`` aborts; the subscriber requests the
abort *before* it calls anything here (see
:meth:`rigctl.monitoring.publisher.Monitor._on_abort`). This module then
describes the request for the record, and nothing in it may fail the abort:

- :func:`parse_abort_request` reads the optional JSON object
  ``{"sender": ..., "reason": ...}`` with hard bounds (at most
  :data:`MAX_PARSED_BYTES` bytes are looked at, nesting at most
  :data:`MAX_DEPTH` deep, number literals at most :data:`MAX_NUMBER_CHARS`
  characters) and never raises: any problem becomes ``parse_error``.
- :func:`session_identity` reads the authenticated identities of the rig
  session's open connections (Zenoh 1.10 exposes the certificate common name
  of a mutual-TLS link, ``Link.auth_identifier``; it exposes no per-message
  identity and not the user name of a user/password login). What the
  recorded identity means is spelt out in ``docs/monitoring.md`` §4.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

__all__ = [
    "MAX_DEPTH",
    "MAX_NUMBER_CHARS",
    "MAX_PARSED_BYTES",
    "AbortClaim",
    "describe_abort_request",
    "identity_text",
    "json_bounds_problem",
    "parse_abort_request",
    "session_identity",
]

#: Longest payload that is parsed at all (bytes); a longer one still aborts.
MAX_PARSED_BYTES = 4096
#: Deepest JSON nesting accepted (an abort request is one flat object).
MAX_DEPTH = 8
#: Longest number literal accepted (characters): int("9" * 5000) raises.
MAX_NUMBER_CHARS = 64
#: Longest sender and reason kept (characters).
MAX_SENDER = 80
MAX_REASON = 200
UNKNOWN = "unknown"
UNAUTHENTICATED = "unauthenticated"


@dataclass(frozen=True)
class AbortClaim:
    """What an abort message states about itself (nothing of it is verified).

    Attributes
    ----------
    sender : str
        The ``"sender"`` field, printable and at most 80 characters;
        ``"unknown"`` when absent or unreadable.
    reason : str
        The ``"reason"`` field, or the whole payload when it is plain text.
    parse_error : str or None
        Why the payload could not be read as an abort request (None: it was).
    n_bytes : int
        Payload length.
    """

    sender: str
    reason: str
    parse_error: str | None
    n_bytes: int


def _printable(text: str, limit: int) -> str:
    return "".join(ch for ch in text if ch.isprintable())[:limit]


def _nesting_and_numbers(text: str) -> str | None:
    """Why ``text`` is too deep or has too long a number, or None.

    A linear scan that skips string literals, so ``json.loads`` is only
    called on text it parses without deep recursion or huge integers.
    """
    depth = 0
    run = 0  # length of the current run of number characters
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
            continue
        if ch in "0123456789+-.eE":
            run += 1
            if run > MAX_NUMBER_CHARS:
                return f"a number literal longer than {MAX_NUMBER_CHARS} characters"
            continue
        run = 0
        if ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                return f"JSON nested deeper than {MAX_DEPTH} levels"
        elif ch in "]}":
            depth -= 1
    return None


def json_bounds_problem(text: str) -> str | None:
    """Why ``text`` would be unsafe to hand to ``json.loads`` (nesting deeper than
    :data:`MAX_DEPTH`, a number literal longer than :data:`MAX_NUMBER_CHARS`), or
    None. A linear scan; never raises. Shared with the service's requests."""
    return _nesting_and_numbers(text)


def _field(obj: dict[str, Any], key: str, limit: int) -> tuple[str, str | None]:
    value = obj.get(key)
    if value is None or value == "":
        return "", None
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        return "", f"{key!r} is a JSON {type(value).__name__}, not a string"
    return _printable(str(value), limit), None


def parse_abort_request(payload: bytes | bytearray | memoryview) -> AbortClaim:
    """Read the sender and reason an abort message states. Never raises.

    Parameters
    ----------
    payload : bytes
        The message. A JSON object may name ``"sender"`` and ``"reason"``
        (strings); plain UTF-8 text is kept as the reason.

    Returns
    -------
    AbortClaim
    """
    try:
        return _parse(bytes(payload))
    except Exception as exc:  # the bounds above should make this unreachable
        return AbortClaim(UNKNOWN, "", f"unreadable abort request: {type(exc).__name__}", -1)


def _parse(raw: bytes) -> AbortClaim:
    n = len(raw)
    if n == 0:
        return AbortClaim(UNKNOWN, "", None, 0)
    if n > MAX_PARSED_BYTES:
        return AbortClaim(
            UNKNOWN, "", f"payload of {n} bytes is longer than {MAX_PARSED_BYTES}: not parsed", n
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        shown = _printable(raw.decode("utf-8", "replace"), MAX_REASON)
        return AbortClaim(UNKNOWN, shown, f"not UTF-8 ({exc.reason} at byte {exc.start})", n)
    stripped = text.strip()
    if not stripped.startswith(("{", "[", '"')):
        # Plain text (or a bare JSON number/literal): the reason, as sent.
        return AbortClaim(UNKNOWN, _printable(stripped, MAX_REASON), None, n)
    problem = _nesting_and_numbers(stripped)
    if problem is not None:
        return AbortClaim(UNKNOWN, "", f"not an abort request: {problem}", n)
    try:
        obj = json.loads(stripped)
    except (ValueError, RecursionError) as exc:
        return AbortClaim(
            UNKNOWN,
            _printable(stripped, MAX_REASON),
            f"not JSON: {_printable(str(exc), MAX_REASON)}",
            n,
        )
    if not isinstance(obj, dict):
        return AbortClaim(
            UNKNOWN, "", f"expected a JSON object, got a JSON {type(obj).__name__}", n
        )
    sender, err_s = _field(obj, "sender", MAX_SENDER)
    reason, err_r = _field(obj, "reason", MAX_REASON)
    errors = [e for e in (err_s, err_r) if e]
    return AbortClaim(sender or UNKNOWN, reason, "; ".join(errors) or None, n)


# ------------------------------------------------------------------------ identity


def _connections(session: Any) -> list[dict[str, Any]]:
    info = session.info
    whatami = {str(t.zid): str(t.whatami).rsplit(".", 1)[-1].lower() for t in info.transports()}
    out = []
    for link in info.links():
        zid = str(link.zid)
        out.append(
            {
                "zid": zid,
                "whatami": whatami.get(zid, "unknown"),
                "cert_cn": link.auth_identifier,
                "remote": str(link.dst),
            }
        )
    return out


def identity_text(connections: Iterable[dict[str, Any]], *, usrpwd: bool) -> str:
    """One string for the record: who the rig's session has authenticated.

    Parameters
    ----------
    connections : iterable of dict
        ``{"zid", "whatami", "cert_cn", "remote"}`` per open link.
    usrpwd : bool
        The session checks user/password logins (``auth_dictionary_file``).

    Returns
    -------
    str
        ``"cert:<CN>"`` when one connection is open and it presented a client
        certificate (mutual TLS): the message came through it. ``"one of
        cert:A, cert:B"`` when several are; ``"router cert:<CN>"`` when the one
        connection is a router (the sender is behind it);
        ``"usrpwd user (Zenoh does not expose the name)"``; or
        ``"unauthenticated"``.
    """
    conns = list(connections)
    names = sorted({f"cert:{c['cert_cn']}" for c in conns if c.get("cert_cn")})
    if names and len(conns) == 1:
        lone = conns[0]
        prefix = "router " if lone.get("whatami") == "router" else ""
        return f"{prefix}{names[0]}"
    if names:
        unauth = sum(1 for c in conns if not c.get("cert_cn"))
        extra = f" or {unauth} connection(s) without a certificate" if unauth else ""
        return f"one of {', '.join(names)}{extra}"
    if usrpwd and conns:
        return "usrpwd user (Zenoh does not expose the name)"
    return UNAUTHENTICATED


def session_identity(session: Any, *, usrpwd: bool) -> tuple[str, list[dict[str, Any]]]:
    """The authenticated identity text and the open connections of ``session``.

    Never raises: a session that cannot be asked gives ``"unknown (...)"``.
    """
    try:
        conns = _connections(session)
    except Exception as exc:
        return f"unknown ({type(exc).__name__}: {exc})"[:MAX_REASON], []
    return identity_text(conns, usrpwd=usrpwd), conns


def describe_abort_request(
    sample: Any, session: Any, *, usrpwd: bool
) -> tuple[AbortClaim, dict[str, Any]]:
    """What one abort message claims and what ``session`` can prove, for the
    abort's record; never raises.

    Parameters
    ----------
    sample : zenoh.Sample
        The message on ``cmd/abort`` (its payload is read here, once).
    session : zenoh.Session
        The rig's session, asked for its connections' identities.
    usrpwd : bool
        Whether user/password authentication is configured.

    Returns
    -------
    claim : AbortClaim
    details : dict
        ``status`` (``"complete"``), ``sender_claim``, ``reason_claim``,
        ``authenticated_identity``, ``connections``, ``parse_error`` (an
        unreadable payload or a request that does not parse; None when it
        does) and ``payload_bytes``.
    """
    read_error: str | None
    try:
        payload = sample.payload.to_bytes()
    except Exception as exc:
        payload, read_error = b"", f"payload unreadable: {type(exc).__name__}: {exc}"
    else:
        read_error = None
    claim = parse_abort_request(payload)
    identity, connections = session_identity(session, usrpwd=usrpwd)
    return claim, {
        "status": "complete",
        "sender_claim": claim.sender,
        "reason_claim": claim.reason,
        "authenticated_identity": identity,
        "connections": connections,
        "parse_error": read_error or claim.parse_error,
        "payload_bytes": claim.n_bytes,
    }
