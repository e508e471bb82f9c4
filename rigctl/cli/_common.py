"""Helpers shared by the subcommands: common options, config loading and
output (human or ``--json``)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any

from rigctl.errors import ConfigError, InputError
from rigctl.jsonsafe import to_jsonable

if TYPE_CHECKING:  # the config models (pydantic) load only for a command that needs them
    from rigctl.config import RigConfig

__all__ = [
    "add_clock_options",
    "add_config_option",
    "add_json_option",
    "check_driver",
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
        "--realtime",
        dest="clock",
        action="store_const",
        const="realtime",
        help="pace the loop by the wall clock, or by a hardware-timed driver's own clock "
        "(the default for a driver that does not declare virtual time)",
    )
    group.add_argument(
        "--virtual",
        dest="clock",
        action="store_const",
        const="virtual",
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
    from rigctl.config import load_rig_config

    flags = {k.replace("__", "."): v for k, v in overrides.items() if v is not None}
    return load_rig_config(getattr(args, "config", None), overrides=flags)


def check_driver(rig: RigConfig) -> str:
    """Find the configured driver and build it UNCONFIGURED (no I/O: that is
    the lifecycle's next step), which validates its settings; then close it.

    Returns
    -------
    str
        The driver class as ``module:Class``.

    Raises
    ------
    ConfigError
        An unknown or unimportable driver, or settings it rejects.
    """
    from drivers.base import load_driver_class

    cls = load_driver_class(rig.driver.name)
    try:
        driver = cls(rig)
    except InputError:
        raise
    except Exception as exc:  # a third-party constructor: still the configuration's fault
        raise ConfigError(
            f"driver {rig.driver.name!r} rejects the configuration: {type(exc).__name__}: {exc}"
        ) from exc
    driver.close()
    return f"{cls.__module__}:{cls.__qualname__}"


def emit_json(obj: Any) -> None:
    """Write one JSON object and a newline to stdout."""
    sys.stdout.write(json.dumps(to_jsonable(obj)) + "\n")
    sys.stdout.flush()
