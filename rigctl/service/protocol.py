"""The service's command API: key expressions, reading requests, writing replies.

Every command is a Zenoh queryable ``<prefix>/api/<command>`` (the schema is
in ``docs/service.md``). A request's payload is one JSON object (an empty
payload is ``{}``); ``drives/put`` carries the file itself as the query's
attachment, so the JSON stays small. Reading a request follows the rule of
the remote abort (:mod:`rigctl.monitoring.abort`): bounded (at most
:data:`MAX_REQUEST_BYTES` are parsed, nesting and number literals limited)
and unable to raise; whatever is wrong becomes a refusal that says why.

Every reply is one JSON object::

    {"format": "rigctl.service.reply/1", "command": "play", "accepted": true,
     "reason": "job 3f2a... queued", "request_id": "...", "wall_time_s": ...,
     "result": {...}}
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any, overload

from rigctl.monitoring.abort import json_bounds_problem

__all__ = [
    "COMMANDS",
    "MAX_REQUEST_BYTES",
    "MOVING_COMMANDS",
    "REPLY_FORMAT",
    "Request",
    "RequestError",
    "api_key",
    "optional_number",
    "optional_str",
    "parse_request",
]

REPLY_FORMAT = "rigctl.service.reply/1"
#: Longest JSON request parsed (bytes); the drive of ``drives/put`` is the attachment.
MAX_REQUEST_BYTES = 16384
MAX_TEXT = 200
#: Every command of the API (the key below ``<prefix>/api/``).
COMMANDS = (
    "status",
    "lease/acquire",
    "lease/renew",
    "lease/release",
    "drives/put",
    "drives/list",
    "play",
    "identify",
    "iterate",
    "stop",
    "abort",
    "zero",
    "jog",
    "home",
    "reset",
)
#: Commands that need the lease: they move the rig, or change what it will do.
MOVING_COMMANDS = frozenset(
    {"drives/put", "play", "identify", "iterate", "stop", "zero", "jog", "home", "reset"}
)


class RequestError(ValueError):
    """A request field that is missing or wrong (becomes a refusal)."""


@dataclass(frozen=True)
class Request:
    """One parsed request.

    Attributes
    ----------
    command : str
    body : dict
        The JSON object ({} for an empty payload).
    client : str
        The ``"client"`` field: a name the caller gives itself, for the record
        (not verified; see docs/service.md for what is).
    token : str
        The ``"token"`` field (a lease token), "" when absent.
    attachment : bytes
        The query's attachment (the file of ``drives/put``), b"" when none.
    """

    command: str
    body: dict[str, Any]
    client: str
    token: str
    attachment: bytes = b""


def api_key(prefix: str, command: str) -> str:
    """The key expression of ``command`` under the rig's key ``prefix``."""
    return f"{prefix}/api/{command}"


def _printable(text: str, limit: int) -> str:
    return "".join(ch for ch in text if ch.isprintable())[:limit]


def parse_request(command: str, payload: bytes, attachment: bytes = b"") -> Request | str:
    """The request in ``payload``, or a sentence saying why there is none.

    Never raises: whatever the bytes, the caller gets a :class:`Request` or
    the reason to refuse it.
    """
    try:
        return _parse(command, bytes(payload), bytes(attachment))
    except Exception as exc:  # the bounds below should make this unreachable
        return f"unreadable request: {type(exc).__name__}"


def _parse(command: str, raw: bytes, attachment: bytes) -> Request | str:
    n = len(raw)
    if n > MAX_REQUEST_BYTES:
        return f"request of {n} bytes is longer than {MAX_REQUEST_BYTES}: not parsed"
    if n == 0 or not raw.strip():
        obj: Any = {}
    else:
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            return f"request is not UTF-8 ({exc.reason} at byte {exc.start})"
        problem = json_bounds_problem(text)
        if problem is not None:
            return f"request refused: {problem}"
        try:
            obj = json.loads(text)
        except (ValueError, RecursionError) as exc:
            return f"request is not JSON: {_printable(str(exc), MAX_TEXT)}"
    if not isinstance(obj, dict):
        return f"request must be a JSON object, got a JSON {type(obj).__name__}"
    try:
        client = optional_str(obj, "client", 80) or "anonymous"
        token = optional_str(obj, "token", 64)
    except RequestError as exc:
        return str(exc)
    return Request(command, obj, client, token, attachment)


def optional_str(obj: dict[str, Any], key: str, limit: int = MAX_TEXT, default: str = "") -> str:
    """A string field (printable, at most ``limit`` characters) or ``default``.

    Raises
    ------
    RequestError
        The field is present but not a string, or longer than ``limit``.
    """
    value = obj.get(key)
    if value is None:
        return default
    if not isinstance(value, str):
        raise RequestError(f"{key!r} must be a string, got a JSON {_json_type(value)}")
    if len(value) > limit:
        raise RequestError(f"{key!r} is {len(value)} characters long; at most {limit}")
    return _printable(value, limit)


@overload
def optional_number(
    obj: dict[str, Any], key: str, lo: float, hi: float, default: float
) -> float: ...
@overload
def optional_number(
    obj: dict[str, Any], key: str, lo: float, hi: float, default: None = None
) -> float | None: ...
def optional_number(
    obj: dict[str, Any], key: str, lo: float, hi: float, default: float | None = None
) -> float | None:
    """A finite number field within ``[lo, hi]``, or ``default`` when absent.

    Raises
    ------
    RequestError
        Not a number (booleans are not), not finite, or out of range.
    """
    value = obj.get(key)
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise RequestError(f"{key!r} must be a number, got a JSON {_json_type(value)}")
    x = float(value)
    if not math.isfinite(x) or not lo <= x <= hi:
        raise RequestError(f"{key!r} = {value!r} is outside [{lo:g}, {hi:g}]")
    return x


def _json_type(value: Any) -> str:
    return {
        dict: "object",
        list: "array",
        str: "string",
        bool: "boolean",
        int: "number",
        float: "number",
    }.get(type(value), type(value).__name__)
