"""Reading a text file for one of the readers, with every failure turned into
a FormatError that names the file (shared by the CSV and ERD readers)."""

from __future__ import annotations

from pathlib import Path

from rigctl.errors import FormatError

__all__ = ["read_text"]


def read_text(path: Path, *, encoding: str, kind: str, encoding_name: str | None = None) -> str:
    """The whole file as text.

    Parameters
    ----------
    path : Path
        The file.
    encoding : str
        Its text encoding (``utf-8-sig`` for CSV, ``latin-1`` for ERD).
    kind : str
        What the file should be, for the messages (``"a CSV file"``).
    encoding_name : str, optional
        How the messages name the encoding (default ``encoding``).

    Raises
    ------
    FormatError
        Missing file, a directory, undecodable bytes, any other read error.
    """
    try:
        return path.read_text(encoding=encoding)
    except FileNotFoundError:
        raise FormatError(path, "file not found") from None
    except IsADirectoryError:
        raise FormatError(path, f"is a directory, not {kind}") from None
    except UnicodeDecodeError as exc:
        name = encoding_name or encoding
        raise FormatError(path, f"not {name} text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise FormatError(path, f"cannot read: {exc.strerror or exc}") from None
