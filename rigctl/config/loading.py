"""Reading configuration files: TOML, environment overrides and the
validation messages that name the file, the key and the allowed range."""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, get_args, get_origin

from pydantic import BaseModel, ValidationError

from rigctl.config.models import (
    ENV_CONFIG_FILE,
    ENV_PREFIX,
    RigConfig,
    VehicleConfig,
)
from rigctl.errors import ConfigError

__all__ = [
    "allowed_range",
    "format_validation_error",
    "load_rig_config",
    "load_vehicle_config",
    "read_toml",
]


_BOUND_ERRORS = ("greater_than", "greater_than_equal", "less_than", "less_than_equal")


def _inner(annotation: Any) -> tuple[type[BaseModel] | None, bool]:
    """The model class inside ``annotation`` (``X``, ``X | None``, ``list[X]``,
    ``dict[str, X]``) and whether a mapping key comes before it in a path."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation, False
    keyed = get_origin(annotation) in (dict, Mapping)
    for arg in get_args(annotation):
        model, _ = _inner(arg)
        if model is not None:
            return model, keyed
    return None, False


def allowed_range(model: type[BaseModel], loc: Sequence[Any]) -> str | None:
    """``"0 <= value <= 300"``: the bounds of the field at ``loc`` of ``model``,
    or None when it has none (or the path is not a model field)."""
    node: type[BaseModel] | None = model
    info = None
    skip_key = False
    for part in loc:
        if isinstance(part, int):
            continue  # a list index
        if skip_key:
            skip_key = False
            continue
        if node is None or part not in node.model_fields:
            return None
        info = node.model_fields[part]
        node, skip_key = _inner(info.annotation)
    if info is None:
        return None
    lo = hi = ""
    for m in info.metadata:
        for attr, text in (("gt", "{} < "), ("ge", "{} <= ")):
            if getattr(m, attr, None) is not None:
                lo = text.format(f"{getattr(m, attr):g}")
        for attr, text in (("lt", " < {}"), ("le", " <= {}")):
            if getattr(m, attr, None) is not None:
                hi = text.format(f"{getattr(m, attr):g}")
    return f"{lo}value{hi}" if lo or hi else None


def format_validation_error(
    exc: ValidationError,
    source: str,
    *,
    model: type[BaseModel] | None = None,
    overrides: Sequence[tuple[Sequence[str], str]] = (),
) -> str:
    """Render a pydantic error as lines ``source: field.path: message (got value)``.

    Parameters
    ----------
    exc : ValidationError
    source : str
        Where the document came from (a file name).
    model : pydantic model class, optional
        The validated model: a bound violation then also names the allowed
        range (``allowed 0 <= value <= 300``).
    overrides : sequence of (path, source)
        Fields set by environment variables or CLI flags; an error at (or
        under, or in the table of) such a path names that source instead.
    """
    lines = []
    for err in exc.errors():
        loc = tuple(str(p) for p in err["loc"])
        path = ".".join(loc) or "(top level)"
        msg = err["msg"].removeprefix("Value error, ")
        got = err.get("input")
        shown = "" if isinstance(got, dict) else f"got {got!r}"
        if model is not None and err["type"] in _BOUND_ERRORS:
            allowed = allowed_range(model, err["loc"])
            if allowed:
                shown += f"; allowed {allowed}"
        shown = f" ({shown.removeprefix('; ')})" if shown else ""
        lines.append(f"{_error_source(loc, err['type'], source, overrides)}: {path}: {msg}{shown}")
    return "\n".join(lines)


def _error_source(
    loc: tuple[str, ...], kind: str, source: str, overrides: Sequence[tuple[Sequence[str], str]]
) -> str:
    def hit(keys: Sequence[str]) -> bool:
        k = tuple(keys)
        n = min(len(k), len(loc))
        if k[:n] == loc[:n]:
            return True
        # A missing field of a table that the overrides made: theirs too.
        parent = loc[:-1]
        return kind == "missing" and bool(parent) and k[: len(parent)] == parent

    named = list(dict.fromkeys(src for keys, src in overrides if hit(keys)))
    return " and ".join(named) if named else source


def read_toml(path: Path, *, what: str = "configuration file") -> dict[str, Any]:
    """Parse a TOML file; every failure is a :class:`ConfigError` naming the file.

    Parameters
    ----------
    path : Path
        The file.
    what : str
        What the file is, for the not-found message (``"modal-test file"``).
    """
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a text file: {exc}") from None
    except OSError as exc:  # permissions, a broken mount: still the operator's input
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None


def load_vehicle_config(path: str | os.PathLike[str]) -> VehicleConfig:
    """Read a vehicle TOML file (the table may be top level or ``[vehicle]``).

    Raises
    ------
    ConfigError
        Naming the file, the field, the value and what is allowed.
    """
    p = Path(path)
    data = read_toml(p)
    if set(data) == {"vehicle"} and isinstance(data["vehicle"], dict):
        data = data["vehicle"]
    data.setdefault("name", p.stem)
    try:
        return VehicleConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, str(p), model=VehicleConfig)) from None


def _parse_env_value(raw: str) -> Any:
    # TOML's value grammar gives numbers, booleans, arrays and quoted strings;
    # anything else is a bare string.
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _set_path(data: dict[str, Any], path: list[str], value: Any, source: str) -> None:
    node = data
    for key in path[:-1]:
        nxt = node.setdefault(key, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"{source}: {'.'.join(path)}: {key!r} is not a table")
        node = nxt
    node[path[-1]] = value


def _env_overrides(env: Mapping[str, str]) -> list[tuple[str, list[str], Any]]:
    out = []
    for key, raw in sorted(env.items()):
        if not key.startswith(ENV_PREFIX) or key == ENV_CONFIG_FILE:
            continue
        path = [p.lower() for p in key[len(ENV_PREFIX) :].split("__") if p]
        if path:
            out.append((f"environment variable {key}", path, _parse_env_value(raw)))
    return out


def load_rig_config(
    path: str | os.PathLike[str] | None = None,
    *,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> RigConfig:
    """Load the rig configuration.

    Parameters
    ----------
    path : path-like, optional
        A rig TOML file. Default: ``$RIGCTL_CONFIG`` if set, else the built-in
        defaults (the simulated rig). ``vehicle = "file.toml"`` in the file is
        read relative to the rig file; an inline ``[vehicle]`` table works too.
    env : mapping, optional
        Environment to read ``RIGCTL_*`` overrides from (default ``os.environ``).
    overrides : mapping, optional
        CLI flags as ``{"dotted.field.path": value}``; these win over all else.

    Raises
    ------
    ConfigError
        For a missing or malformed file, or any value the models reject; the
        message names the source, the field path, the value and what is allowed.
    """
    env = os.environ if env is None else env
    if path is None and env.get(ENV_CONFIG_FILE):
        path = env[ENV_CONFIG_FILE]
    data: dict[str, Any] = {}
    source = "built-in defaults"
    base = Path.cwd()
    if path is not None:
        p = Path(path)
        data = read_toml(p)
        source = str(p)
        base = p.resolve().parent
    vehicle = data.get("vehicle")
    if isinstance(vehicle, str):
        vpath = Path(vehicle)
        if not vpath.is_absolute():
            vpath = base / vpath
        data["vehicle"] = load_vehicle_config(vpath).model_dump()
    layered: list[tuple[str, list[str], Any]] = _env_overrides(env)
    for dotted, value in (overrides or {}).items():
        layered.append((f"command-line option for {dotted}", dotted.split("."), value))
    applied: list[tuple[list[str], str]] = []
    for src, keys, value in layered:
        if keys == ["vehicle"] and isinstance(value, str):
            # A vehicle file named on the command line or in the environment is
            # read relative to the working directory, like any path argument.
            value = load_vehicle_config(Path(value).expanduser()).model_dump()
        _set_path(data, keys, value, src)
        applied.append((keys, src))
    # One validation of the merged document: settings that only make sense
    # together (a TLS table from several RIGCTL_MONITORING__TLS__* variables)
    # are judged together, and an error names the layer that set the field.
    try:
        return RigConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(
            format_validation_error(exc, source, model=RigConfig, overrides=applied)
        ) from None
