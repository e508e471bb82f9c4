"""The programme file (TOML): roads x speeds x vehicle loads, the rig, the
target and iteration settings and the bounce test, validated by pydantic so
that a typo or an impossible value is an error naming the field.

Example (paths relative to the programme file)::

    name = "tanker-air"           # names the default directory, programmes/<name>
    rig = "../rig.toml"           # optional: default --config, else the built-in sim
    speeds_kmh = [60, 80, 100]

    [[roads]]
    name = "C-1"
    iso_class = "C"               # ISO 8608 class A..H, synthetic with a seed
    seed = 1
    length_m = 300

    [[roads]]
    name = "motorway"
    profile = "motorway.erd"      # a distance-axis profile file (.erd, .csv)
    speed_table = "speed.csv"     # optional: the road test's own speeds, instead of speeds_kmh

    [[loads]]
    name = "laden"                # payload on the configured vehicle (kg)
    payload_kg = 0

    [[loads]]
    name = "part-laden"
    vehicle = "part-laden.toml"   # or the operator's vehicle file for this load

    [target]
    settle_s = 3.0
    wavelength_m = [1.5, 100]

    [iteration]                   # merged into the rig's [iteration] table
    max_iterations = 4

    [bounce]
    repeats = 3
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from rigctl.errors import ConfigError

__all__ = [
    "BounceSettings",
    "LoadCase",
    "ProgrammeConfig",
    "RoadSpec",
    "TargetSettings",
    "load_programme",
]

ISO_CLASSES = "ABCDEFGH"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


def _check_name(what: str, v: str) -> str:
    if not _NAME.match(v):
        raise ValueError(
            f"{what} name {v!r} must be 1-64 letters, digits or _ . + - (it names a directory)"
        )
    return v


class RoadSpec(_Model):
    """One road: a profile file or a synthetic ISO 8608 road of a class."""

    name: str
    profile: str | None = Field(None, description="profile file (.erd, .csv), distance axis")
    iso_class: str | None = Field(None, description="ISO 8608 class A..H (synthetic road)")
    seed: int | None = Field(None, ge=0, le=2**32 - 1, description="iso_class: random phases")
    length_m: float | None = Field(None, gt=0, le=100e3, description="road length used (m)")
    spacing_m: float = Field(0.05, gt=0, le=1.0, description="iso_class: sample spacing (m)")
    channel: str | None = Field(None, description="profile track (default the mean of all)")
    detrend: Literal["parabola", "mean", "none"] | None = None
    speed_table: str | None = Field(
        None,
        description="a speed varying along this road (CSV or TOML time/distance to speed "
        "table): the road runs once at it instead of at speeds_kmh",
    )

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return _check_name("road", v)

    @field_validator("iso_class")
    @classmethod
    def _iso(cls, v: str | None) -> str | None:
        if v is None:
            return v
        key = v.strip().upper()
        if len(key) != 1 or key not in ISO_CLASSES:
            raise ValueError(
                f"unknown ISO 8608 road class {v!r}: the classes are {', '.join(ISO_CLASSES)}"
            )
        return key

    @model_validator(mode="after")
    def _one_source(self) -> RoadSpec:
        if (self.profile is None) == (self.iso_class is None):
            raise ValueError(
                f"road {self.name!r}: give exactly one of profile (a file) or iso_class (A..H)"
            )
        if self.profile is not None and self.seed is not None:
            raise ValueError(f"road {self.name!r}: seed applies to iso_class roads, not files")
        return self

    @property
    def road_class(self) -> str:
        """The ISO class, or ``"profile"`` for a file (the report groups by it)."""
        return self.iso_class or "profile"


class LoadCase(_Model):
    """A vehicle load: a payload on the configured vehicle, or a vehicle file.

    A payload adds sprung mass with the springs and dampers unchanged (the
    stiffness per unit mass falls accordingly), which is what loading a
    trailer does; ``vehicle`` names a file of the vehicle at this load.
    """

    name: str
    payload_kg: float = Field(0.0, ge=0, le=100e3, description="added sprung mass (kg)")
    vehicle: str | None = Field(None, description="vehicle file (TOML) at this load")

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return _check_name("load", v)


class TargetSettings(_Model):
    """How targets are made from the roads (as ``rigctl target from-road``)."""

    length_m: float = Field(300.0, gt=0, le=100e3, description="iso_class road length (m)")
    settle_s: float | None = Field(None, gt=0, le=120, description="level road each end (s)")
    taper_s: float = Field(2.0, ge=0, le=60, description="fade the road in and out (s)")
    wavelength_m: tuple[float | None, float | None] | None = Field(
        (1.5, 100.0), description="band of wavelengths kept (m); None: the whole profile"
    )


class BounceSettings(_Model):
    """The bounce test after each load's road cases (``rigctl test bounce``)."""

    enabled: bool = True
    repeats: int = Field(3, ge=1, le=20)
    settle_s: float = Field(12.0, gt=0, le=120, description="rest after each drop (s)")
    drop_mm: float = Field(80.0, gt=0, le=500, description="height dropped (mm)")


class ProgrammeConfig(_Model):
    """A test programme: every road at every speed for every load, then the bounce test."""

    name: str = "programme"
    description: str = ""
    rig: str | None = Field(None, description="rig configuration file (TOML)")
    roads: list[RoadSpec]
    speeds_kmh: list[float]
    loads: list[LoadCase] = Field(default_factory=lambda: [LoadCase(name="as-configured")])
    target: TargetSettings = Field(default_factory=TargetSettings)
    iteration: dict[str, Any] = Field(
        default_factory=dict, description="merged into the rig's [iteration] table"
    )
    bounce: BounceSettings = Field(default_factory=BounceSettings)

    @field_validator("name")
    @classmethod
    def _name(cls, v: str) -> str:
        return _check_name("programme", v)

    @field_validator("roads")
    @classmethod
    def _roads(cls, v: list[RoadSpec]) -> list[RoadSpec]:
        if not v:
            raise ValueError("roads is empty: give at least one [[roads]] table")
        names = [r.name for r in v]
        if len(set(names)) != len(names):
            raise ValueError(f"road names must be unique, got {names}")
        return v

    @field_validator("speeds_kmh")
    @classmethod
    def _speeds(cls, v: list[float]) -> list[float]:
        if not v:
            raise ValueError("speeds_kmh is empty: give at least one speed (km/h)")
        bad = [s for s in v if not 0 < s <= 200]
        if bad:
            raise ValueError(f"every speed must be 0 < speed <= 200 km/h, got {bad}")
        if len(set(v)) != len(v):
            raise ValueError(f"speeds must be unique, got {v}")
        return v

    @field_validator("loads")
    @classmethod
    def _loads(cls, v: list[LoadCase]) -> list[LoadCase]:
        if not v:
            raise ValueError("loads is empty: leave it out for the configured vehicle")
        names = [c.name for c in v]
        if len(set(names)) != len(names):
            raise ValueError(f"load names must be unique, got {names}")
        return v

    def digest(self) -> str:
        """A checksum of the programme: a session directory holds one programme only."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


def _format(exc: ValidationError, source: str) -> str:
    lines = []
    for err in exc.errors():
        path = ".".join(str(p) for p in err["loc"]) or "(top level)"
        msg = err["msg"].removeprefix("Value error, ")
        lines.append(f"{source}: {path}: {msg}")
    return "\n".join(lines)


def load_programme(path: str | Path) -> ProgrammeConfig:
    """Read and validate a programme file; relative paths become absolute
    (relative to the file) and every file it names must exist.

    Raises
    ------
    ConfigError
        A missing or malformed file, an unknown road class, an empty speed
        list, a missing profile or vehicle file: naming the file and field.
    """
    from rigctl.config.loading import read_toml

    p = Path(path)
    data = read_toml(p, what="programme file")
    try:
        prog = ProgrammeConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format(exc, str(p))) from None
    base = p.resolve().parent

    def resolve(what: str, value: str | None) -> str | None:
        if value is None:
            return None
        f = Path(value).expanduser()
        f = f if f.is_absolute() else base / f
        if not f.is_file():
            raise ConfigError(f"{p}: {what}: file {value!r} not found (looked for {f})")
        return str(f)

    roads = [
        r.model_copy(
            update={
                "profile": resolve(f"roads[{i}] {r.name!r} profile", r.profile),
                "speed_table": resolve(f"roads[{i}] {r.name!r} speed_table", r.speed_table),
            }
        )
        for i, r in enumerate(prog.roads)
    ]
    loads = [
        c.model_copy(update={"vehicle": resolve(f"loads[{i}] {c.name!r} vehicle", c.vehicle)})
        for i, c in enumerate(prog.loads)
    ]
    return prog.model_copy(update={"roads": roads, "loads": loads, "rig": resolve("rig", prog.rig)})
