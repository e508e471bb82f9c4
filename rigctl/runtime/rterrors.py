"""Exceptions across the process boundary of the real-time process: what it
takes to raise, in the parent, the exception the child's loop raised (its
class, arguments, attributes and traceback)."""

from __future__ import annotations

import contextlib
import pickle
import traceback
from typing import Any

from rigctl.errors import RigctlError

__all__ = ["exception_payload", "rebuild_exception"]


def exception_payload(exc: BaseException) -> tuple[str, str, tuple, dict, str]:
    """What it takes to raise ``exc`` again in another process: class, args,
    attributes and the traceback text (any exception class, whatever its
    ``__init__`` takes)."""
    state: dict[str, Any] = {}
    for k, v in getattr(exc, "__dict__", {}).items():
        try:
            pickle.dumps(v)
        except Exception:
            continue
        state[k] = v
    args = exc.args
    try:
        pickle.dumps(args)
    except Exception:
        args = tuple(str(a) for a in args)
    tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    return type(exc).__module__, type(exc).__qualname__, args, state, tb


def rebuild_exception(payload: tuple[str, str, tuple, dict, str]) -> BaseException:
    """The exception of :func:`exception_payload`, of the same class where it
    can be imported (else a :class:`RigctlError` naming it), with the child's
    traceback as a note."""
    import importlib

    module, qualname, args, state, tb = payload
    cls: Any = None
    with contextlib.suppress(Exception):
        cls = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
    if isinstance(cls, type) and issubclass(cls, BaseException):
        exc = cls.__new__(cls)
        exc.args = args
        with contextlib.suppress(Exception):
            exc.__dict__.update(state)
    else:
        exc = RigctlError(f"{module}.{qualname}: {args[0] if args else ''}")
    exc.add_note(f"raised in the real-time process:\n{tb}")
    return exc
