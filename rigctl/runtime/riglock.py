"""The rig lock: a rig is never opened by two processes.

Every procedure that makes its own driver (``rigctl play``, ``identify``,
``iterate``) and the service (``rigctl serve``) hold the rig's lock file for
as long as the driver is open. The lock is an exclusive ``flock`` on
``<lock_dir>/<rig name>.lock``: the kernel releases it when the process ends,
however it ends (a SIGKILLed service leaves no stale lock behind). The file
also says who holds it, as one JSON object (pid, what, and for a service the
Zenoh endpoints and key prefix), so a command that finds the rig taken can
say by whom, or talk to the service instead (``rigctl play --service``).

``lock_dir`` is ``service.lock_dir`` of the rig configuration, else
``$XDG_RUNTIME_DIR/rigctl``, else ``<tmp>/rigctl-<uid>``.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigctl.errors import RigctlError

if TYPE_CHECKING:
    from rigctl.config import RigConfig

__all__ = ["RigBusyError", "RigLock", "lock_path", "read_holder"]

#: Longest holder description read back (bytes).
_MAX_HOLDER_BYTES = 16384


class RigBusyError(RigctlError):
    """The rig is open in another process (:attr:`holder` says which)."""

    def __init__(self, message: str, holder: dict[str, Any] | None) -> None:
        super().__init__(message)
        self.holder = holder


def lock_path(rig: RigConfig) -> Path:
    """The lock file of ``rig`` (its directory is not created here)."""
    configured = rig.service.lock_dir
    if configured:
        base = Path(configured)
    elif os.environ.get("XDG_RUNTIME_DIR"):
        base = Path(os.environ["XDG_RUNTIME_DIR"]) / "rigctl"
    else:
        base = Path(tempfile.gettempdir()) / f"rigctl-{os.getuid()}"
    return base / f"{rig.name}.lock"


def read_holder(path: str | Path) -> dict[str, Any] | None:
    """The holder description in a lock file, or None (absent, empty, unreadable)."""
    try:
        with open(path, "rb") as f:
            raw = f.read(_MAX_HOLDER_BYTES)
        obj = json.loads(raw.decode("utf-8"))
    except (OSError, ValueError):
        return None
    return obj if isinstance(obj, dict) else None


def _describe(holder: dict[str, Any] | None) -> str:
    if not holder:
        return "another process"
    what = holder.get("what", "a process")
    return f"{what} (pid {holder.get('pid', '?')})"


class RigLock:
    """The exclusive lock of one rig, held from :meth:`acquire` to :meth:`release`.

    Parameters
    ----------
    rig : RigConfig
    what : str
        Who takes it, for the message another process prints
        (``"rigctl play"``, ``"rigctl serve"``).
    info : dict, optional
        More of the holder's description (the service's endpoints).

    Raises
    ------
    RigBusyError
        From :meth:`acquire` when another process holds the rig.
    """

    def __init__(self, rig: RigConfig, what: str, info: dict[str, Any] | None = None) -> None:
        self.rig = rig
        self.path = lock_path(rig)
        self.holder = {"pid": os.getpid(), "what": what, "rig": rig.name, **(info or {})}
        self._fd: int | None = None

    def acquire(self) -> RigLock:
        if self._fd is not None:
            return self
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            holder = read_holder(self.path)
            raise RigBusyError(
                f"rig {self.rig.name!r} is open in {_describe(holder)} (lock {self.path}); "
                "a rig is never opened by two processes",
                holder,
            ) from None
        except BaseException:
            os.close(fd)
            raise
        # Written after the lock is ours: a reader that finds the lock taken
        # and the file still empty sees "another process".
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(self.holder).encode(), 0)
        self._fd = fd
        return self

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        with contextlib.suppress(OSError):
            os.ftruncate(fd, 0)  # no stale description for the next reader
        os.close(fd)  # closing the descriptor releases the flock

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> RigLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
