"""The service's files: uploaded drives (and targets), recordings, sessions, log.

Layout under ``service.state_dir``::

    drives/<name>          uploaded with drives/put (any time-history format)
    recordings/<job>.mcap  one recording per play, jog or home job
    identify/<job>.mcap    FRF files of identify jobs
    sessions/<job>/        iteration sessions of iterate jobs
    service-log.jsonl      every command: who, what, when, the reply

An uploaded file is written atomically (a temporary file, then a rename) and
read back with :func:`rigctl.io.drives.read_drive`, the reader of ``rigctl
play``: what a drive on disk would be refused for, an uploaded one is too.
"""

from __future__ import annotations

import contextlib
import os
import re
import threading
from pathlib import Path
from typing import Any

from rigctl.errors import InputError
from rigctl.io import EXTENSIONS
from rigctl.io.drives import read_drive
from rigctl.jsonsafe import dumps_strict
from rigctl.signals import TimeHistory

__all__ = ["NAME_PATTERN", "ServiceStore"]

#: A stored file's name: no directories, no hidden files, a known extension.
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


class ServiceStore:
    """The files of one service.

    Parameters
    ----------
    root : path-like
        ``service.state_dir``; created with its subdirectories.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.drives = self.root / "drives"
        self.recordings = self.root / "recordings"
        self.identify = self.root / "identify"
        self.sessions = self.root / "sessions"
        for d in (self.drives, self.recordings, self.identify, self.sessions):
            d.mkdir(parents=True, exist_ok=True)
        self.log_path = self.root / "service-log.jsonl"
        self._log_lock = threading.Lock()

    @staticmethod
    def check_name(name: str) -> str:
        """``name`` if it is a valid stored-file name.

        Raises
        ------
        InputError
            A path, a hidden file, odd characters or an unknown extension.
        """
        if not NAME_PATTERN.match(name) or ".." in name:
            raise InputError(
                f"drive name {name!r}: use 1-100 letters, digits, '_', '.', '-' (no directories)"
            )
        ext = Path(name).suffix.lower()
        if ext not in EXTENSIONS:
            raise InputError(
                f"drive name {name!r}: extension {ext or '(none)'!r} is not one "
                f"of {', '.join(EXTENSIONS)}"
            )
        return name

    def put(self, name: str, data: bytes) -> tuple[Path, TimeHistory]:
        """Store ``data`` as drive ``name`` (replacing one of that name) once it
        reads as a time history.

        Raises
        ------
        InputError
            A bad name, or data that does not read as a drive (nothing stored).
        """
        self.check_name(name)
        final = self.drives / name
        # The temporary keeps the extension: the reader picks the format by it.
        tmp = self.drives / f".upload-{os.getpid()}-{threading.get_ident()}-{name}"
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            try:
                th = read_drive(tmp)
            except InputError as exc:
                raise InputError(str(exc).replace(str(tmp), name)) from None
            except Exception as exc:  # a reader's unexpected error is still bad input
                raise InputError(
                    f"{name}: not a readable drive: {type(exc).__name__}: {exc}"
                ) from None
            os.replace(tmp, final)
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        return final, th

    def load(self, name: str) -> TimeHistory:
        """The stored drive ``name``.

        Raises
        ------
        InputError
            No such drive, or it does not read.
        """
        self.check_name(name)
        path = self.drives / name
        if not path.is_file():
            raise InputError(f"no drive {name!r} on the service (drives/list shows them)")
        return read_drive(path)

    def path(self, name: str) -> Path:
        """The path of stored drive ``name`` (which must exist)."""
        self.check_name(name)
        path = self.drives / name
        if not path.is_file():
            raise InputError(f"no drive {name!r} on the service (drives/list shows them)")
        return path

    def list(self) -> list[dict[str, Any]]:
        """Every stored drive: name, size (bytes), modification time (s since the epoch)."""
        out = []
        for p in sorted(self.drives.iterdir()):
            if p.is_file() and not p.name.startswith("."):
                st = p.stat()
                out.append({"name": p.name, "bytes": st.st_size, "modified_s": st.st_mtime})
        return out

    def log(self, record: dict[str, Any]) -> None:
        """Append one record to the service log (a JSON line, flushed and synced)."""
        line = dumps_strict(record) + "\n"
        with self._log_lock, open(self.log_path, "a", encoding="utf-8") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
