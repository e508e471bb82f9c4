"""Helpers shared by the subcommands: common options, config loading and
output (human or ``--json``)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from rigctl.config import RigConfig, load_rig_config
from rigctl.jsonsafe import to_jsonable

__all__ = [
    "add_clock_options",
    "add_config_option",
    "add_json_option",
    "emit_json",
    "load_config",
    "to_jsonable",
]


def add_json_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def add_clock_options(group: argparse._ActionsContainer) -> None:
    """``--realtime`` / ``--virtual`` (``args.clock``, None for the driver's default);
    pass a mutually exclusive group."""
    group.add_argument(
        "--realtime", dest="clock", action="store_const", const="realtime",
        help="pace the loop by the wall clock, or by a hardware-timed driver's own clock "
             "(the default for a driver that does not declare virtual time)",
    )
    group.add_argument(
        "--virtual", dest="clock", action="store_const", const="virtual",
        help="run in virtual time, as fast as possible (the default for a driver that "
             "declares it, such as the sim; refused, exit 2, for any other)",
    )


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




def emit_json(obj: Any) -> None:
    """Write one JSON object and a newline to stdout."""
    sys.stdout.write(json.dumps(to_jsonable(obj)) + "\n")
    sys.stdout.flush()
