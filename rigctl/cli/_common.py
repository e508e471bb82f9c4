"""Helpers shared by the subcommands: common options, config loading and
output (human or ``--json``)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from rigctl.config import RigConfig, load_rig_config

__all__ = ["add_config_option", "add_json_option", "emit_json", "load_config", "to_jsonable"]


def add_json_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def add_config_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        metavar="RIG.toml",
        help="rig configuration file (default: $RIGCTL_CONFIG, else the built-in simulated rig)",
    )


def load_config(args: argparse.Namespace, **overrides: Any) -> RigConfig:
    """Load the rig config named by ``--config``; ``overrides`` are CLI flags
    as dotted field paths (``None`` values are skipped)."""
    flags = {k.replace("__", "."): v for k, v in overrides.items() if v is not None}
    return load_rig_config(getattr(args, "config", None), overrides=flags)


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays and non-finite floats to JSON-safe values
    (NaN and inf become null)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def emit_json(obj: Any) -> None:
    """Write one JSON object and a newline to stdout."""
    sys.stdout.write(json.dumps(to_jsonable(obj)) + "\n")
    sys.stdout.flush()
