"""The modal-test input file and the vehicle file it produces.

A modal-test file (TOML, see ``config/modal-test-example.toml``) holds what
Appendix B of the paper measures: the axle loads and positions (weighing),
optional unsprung masses, and one or two measured modes (frequency, damping
ratio, mode shape at the vehicle ends). :func:`estimate_vehicle` turns it
into model parameters (two modes: EQs B1-B3, A9, A18; one mode: the
coincident-mode route of EQs 9-10) and :func:`vehicle_toml` writes them as a
vehicle file that :func:`rigctl.config.load_vehicle_config` reads.

Fields::

    name = "..."                 # optional, names the vehicle (default: file stem)
    description = "..."          # optional
    method = "auto"              # "auto" | "two-mode" | "coincident"
    [weighing]
    unit = "kg"                  # axle_loads in "kg" or "N"
    axle_loads = [f, m, r]       # front, middle, rear
    axle_positions_m = [f, m, r] # any origin, increasing front to rear
    unsprung_mass_kg = [f, m, r] # optional, subtracted before the Cg is found
    [[modes]]                    # one or two tables
    frequency_hz = 1.8
    damping_ratio = 0.06
    shape = [X_1, X_3]           # body motion at the front and rear axle (two-mode only)
    [vehicle]                    # optional extra vehicle-file fields for the simulated rig
    tyre_stiffness_n_m = [...]
    tyre_damping_n_s_m = [...]
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rigctl.config import VehicleConfig, format_validation_error, read_toml
from rigctl.errors import ConfigError, ModelError
from rigctl.vehicle.estimate import (
    MeasuredMode,
    ModalEstimate,
    geometry_from_axle_loads,
    parameters_from_coincident_mode,
    parameters_from_modes,
)

__all__ = [
    "ModalTestFile",
    "estimate_vehicle",
    "load_modal_test",
    "vehicle_config_from_estimate",
    "vehicle_toml",
]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class WeighingSection(_Model):
    """Axle loads and positions."""

    unit: Literal["kg", "N"] = "kg"
    axle_loads: tuple[float, float, float]
    axle_positions_m: tuple[float, float, float]
    unsprung_mass_kg: tuple[float, float, float] | None = None


class ModeSection(_Model):
    """One measured mode."""

    frequency_hz: float = Field(gt=0)
    damping_ratio: float = Field(ge=0, lt=1)
    shape: tuple[float, float] | None = None


class ExtraVehicleSection(_Model):
    """Vehicle-file fields the modal test does not measure (used by the sim)."""

    tyre_stiffness_n_m: tuple[float, float, float] | None = None
    tyre_damping_n_s_m: tuple[float, float, float] | None = None


class ModalTestFile(_Model):
    """A modal-test file (see the module docstring for the fields)."""

    name: str | None = None
    description: str = ""
    method: Literal["auto", "two-mode", "coincident"] = "auto"
    weighing: WeighingSection
    modes: list[ModeSection] = Field(min_length=1, max_length=2)
    vehicle: ExtraVehicleSection = Field(default_factory=ExtraVehicleSection)


def load_modal_test(path: str | os.PathLike[str]) -> ModalTestFile:
    """Read and validate a modal-test TOML file.

    Raises
    ------
    ConfigError
        Naming the file, the field, the value and what is allowed.
    """
    p = Path(path)
    data = read_toml(p, what="modal-test file")
    data.setdefault("name", p.stem)
    try:
        return ModalTestFile.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, str(p))) from None


def estimate_vehicle(test: ModalTestFile) -> ModalEstimate:
    """Model parameters from a modal test.

    ``method="auto"``: two modes give the two-mode estimate, one mode the
    coincident-mode estimate.
    """
    w = test.weighing
    geometry = geometry_from_axle_loads(
        w.axle_loads, w.axle_positions_m, unit=w.unit, unsprung_mass_kg=w.unsprung_mass_kg
    )
    modes = [MeasuredMode(m.frequency_hz, m.damping_ratio, m.shape) for m in test.modes]
    method = test.method
    if method == "auto":
        method = "two-mode" if len(modes) == 2 else "coincident"
    name = test.name or "vehicle"
    if method == "two-mode":
        if len(modes) != 2:
            raise ModelError(f"method 'two-mode' needs 2 [[modes]] tables, got {len(modes)}")
        return parameters_from_modes(geometry, modes, name=name)
    if len(modes) != 1:
        raise ModelError(
            f"method 'coincident' needs 1 [[modes]] table (one frequency), got {len(modes)}"
        )
    return parameters_from_coincident_mode(geometry, modes[0], name=name)


def vehicle_config_from_estimate(test: ModalTestFile, estimate: ModalEstimate) -> VehicleConfig:
    """The vehicle configuration of an estimate (validated)."""
    data = estimate.parameters.to_config_dict()
    data["description"] = test.description or (
        f"estimated by rigctl model estimate ({estimate.method} method)"
    )
    if test.weighing.unsprung_mass_kg is not None:
        # otherwise the vehicle file keeps the simulated rig's default unsprung masses
        data["unsprung_mass_kg"] = list(test.weighing.unsprung_mass_kg)
    for key, value in test.vehicle.model_dump().items():
        if value is not None:
            data[key] = list(value)
    try:
        return VehicleConfig.model_validate(data)
    except ValidationError as exc:
        raise ModelError(format_validation_error(exc, "estimated vehicle")) from None


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        v = float(value)
        if not math.isfinite(v):
            raise ModelError(f"cannot write a non-finite number ({v}) to a vehicle file")
        return repr(v)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{escaped}"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {type(value).__name__}")


def vehicle_toml(config: VehicleConfig, header: str = "") -> str:
    """A vehicle TOML document for :func:`rigctl.config.load_vehicle_config`.

    Fields that are None are left out (the file then takes the defaults).
    ``header`` lines are written as comments at the top.
    """
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    for key, value in config.model_dump().items():
        if value is None:
            continue
        lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"
