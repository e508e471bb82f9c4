"""Strict JSON for everything rigctl writes: CLI ``--json`` output, MCAP
records, Zenoh payloads and session files.

JSON has no NaN or infinity and knows nothing of numpy; readers in other
languages must be able to parse what we write. One conversion serves all
writers so that they cannot disagree.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["dumps_strict", "to_jsonable"]


def to_jsonable(obj: Any) -> Any:
    """Convert ``obj`` to plain JSON types.

    Mappings become dicts with string keys, sequences and numpy arrays lists,
    numpy scalars Python numbers; NaN and +/-inf become ``None`` (``null``);
    any other object its ``str`` (paths, enums, dates).
    """
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, str | int | float | bool):
        return obj
    return str(obj)


def dumps_strict(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` of :func:`to_jsonable` with ``allow_nan=False``. Floats
    are written by ``repr``, so they read back bit-exact."""
    kwargs.setdefault("separators", (",", ":"))
    return json.dumps(to_jsonable(obj), allow_nan=False, **kwargs)
