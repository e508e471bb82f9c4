"""``rigctl config show`` and ``rigctl config check``.

``show`` prints the effective rig configuration (defaults, then the file,
then ``RIGCTL_*`` environment variables, then ``--set`` options) as TOML that
:func:`rigctl.config.load_rig_config` reads back, or as JSON. ``check FILE``
validates a rig or vehicle file: exit 0 when valid, 2 with the message (file,
field path, value, what is allowed) when not. A rig file's driver is found
and built (no I/O), so an unknown or unimportable driver or settings it
rejects fail the check too.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import tomllib
from pathlib import Path
from typing import Any

from rigctl.cli._common import add_config_option, add_json_option, check_driver, emit_json
from rigctl.config import (
    RigConfig,
    VehicleConfig,
    load_rig_config,
    load_vehicle_config,
)
from rigctl.errors import ConfigError

__all__ = ["register", "to_toml"]

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "config",
        help="show the effective configuration or check a configuration file",
        description="Show the effective rig configuration or validate a TOML file.",
    )
    sub = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)

    show = sub.add_parser(
        "show",
        help="print the effective configuration (defaults < file < RIGCTL_* < --set)",
    )
    add_config_option(show)
    show.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a field by its dotted path, e.g. --set safety.tracking_error_m=0.02 "
        "(VALUE in TOML syntax; repeatable)",
    )
    add_json_option(show)
    show.set_defaults(func=_show)

    check = sub.add_parser("check", help="validate a rig or vehicle TOML file (exit 0 or 2)")
    check.add_argument("file", metavar="FILE", help="the TOML file to check")
    add_json_option(check)
    check.set_defaults(func=_check)


# --------------------------------------------------------------------------- show


def _parse_set(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError(f"--set {item!r}: expected FIELD=VALUE, e.g. sample_rate_hz=500")
        try:
            out[key] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = raw  # a bare word is a string, as for RIGCTL_* variables
    return out


def _show(args: argparse.Namespace) -> int:
    cfg = load_rig_config(args.config, overrides=_parse_set(args.set))
    source = args.config or os.environ.get("RIGCTL_CONFIG") or "built-in defaults"
    if args.json:
        emit_json({"source": str(source), "config": cfg.model_dump(mode="json")})
        return 0
    sys.stdout.write(f"# effective rigctl configuration from {source}\n")
    sys.stdout.write(to_toml(cfg.model_dump(mode="json")))
    return 0


def to_toml(data: dict[str, Any]) -> str:
    """Render a dict of JSON types as TOML (``None`` values are left out:
    TOML has no null, and every optional field defaults to ``None``)."""
    lines: list[str] = []
    _table(lines, [], data)
    return "\n".join(lines).lstrip("\n") + "\n"


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _table(lines: list[str], path: list[str], data: dict[str, Any]) -> None:
    simple = {
        k: v
        for k, v in data.items()
        if v is not None and not isinstance(v, dict) and not _is_table_array(v)
    }
    for k, v in simple.items():
        lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{'.'.join(_key(p) for p in [*path, k])}]")
            _table(lines, [*path, k], v)
        elif _is_table_array(v):
            for item in v:
                lines.append("")
                lines.append(f"[[{'.'.join(_key(p) for p in [*path, k])}]]")
                _table(lines, [*path, k], item)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        items = ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None)
        return "{" + items + "}"
    raise ConfigError(f"cannot write {v!r} ({type(v).__name__}) as TOML")


# --------------------------------------------------------------------------- check


def _looks_like_vehicle(data: dict[str, Any]) -> bool:
    if set(data) == {"vehicle"} and isinstance(data["vehicle"], dict):
        data = data["vehicle"]
    fields = set(VehicleConfig.model_fields)
    return bool(data) and set(data) <= fields and bool(set(data) - {"name", "description"})


def _check(args: argparse.Namespace) -> int:
    path = Path(args.file)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        data = {}  # the loader below gives the precise message
    kind = "vehicle" if _looks_like_vehicle(data) else "rig"
    try:
        if kind == "vehicle":
            summary = _vehicle_summary(load_vehicle_config(path))
        else:
            # The file alone is checked: environment overrides are not applied.
            cfg = load_rig_config(path, env={})
            summary = {**_rig_summary(cfg), "driver_class": check_driver(cfg)}
    except ConfigError as exc:
        if args.json:
            emit_json({"file": str(path), "kind": kind, "valid": False, "error": str(exc)})
        print(f"rigctl config check: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        emit_json({"file": str(path), "kind": kind, "valid": True, **summary})
    else:
        print(f"{path}: valid {kind} configuration")
        for k, v in summary.items():
            print(f"  {k}: {v}")
    return 0


def _rig_summary(cfg: RigConfig) -> dict[str, Any]:
    return {
        "name": cfg.name,
        "sample_rate_hz": cfg.sample_rate_hz,
        "channels": [c.name for c in cfg.channels],
        "actuators": [a.name for a in cfg.actuators],
        "driver": cfg.driver.name,
        "vehicle": cfg.vehicle.name,
    }


def _vehicle_summary(v: VehicleConfig) -> dict[str, Any]:
    return {
        "name": v.name,
        "mass_kg": v.mass_kg,
        "inertia_ratio": v.inertia_ratio,
        "stiffness_per_mass": list(v.stiffness_per_mass),
        "damping_lambda_s": v.damping_lambda_s,
    }
