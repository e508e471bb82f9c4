"""Named variants of the simulated rig, for testing procedures on rigs they
were not tuned on (drive iteration on other rigs, road-friendliness
assessment): levels per dimension, as sim settings, and a seeded covering
sample of cases that uses every level of every dimension at least once.

Dimensions (:data:`DIMENSIONS`), each a tuple of :class:`Level`:

``spring``
    ``cubic`` (the default progression), ``air`` (the polytropic air
    spring of :mod:`drivers.sim.springs`), ``stops`` (the cubic spring on
    bump and rebound stops that the shipped road target's peaks reach).
``actuator``
    Closed-loop bandwidth 15, 30 or 40 Hz times command delay 1, 3 or 5 ms.
``friction``
    Coulomb friction per suspension 0, 300 or 1000 N.
``damper``
    Rebound / compression damping ratio 1, 2 or 3.
``sensors``
    Noise x1 or x3 of the default, without or with constant offsets on
    every channel (:data:`SENSOR_OFFSETS` by channel kind, alternating in sign).
``vehicle``
    The sim's truth off the configured vehicle: stiffness and inertia ratio
    both -30, -15, 0, +15 or +30 %, or mixed in sign (between the quantities
    and between the axles).

A :class:`Case` takes one level per dimension; :meth:`Case.settings` merges
them into one ``driver.settings`` mapping for a given rig (the offsets need
its channels), :meth:`Case.rig` returns the rig with them.
:func:`sample_cases` draws ``n`` cases as a randomised Latin-style design:
per dimension, its levels repeated as evenly as ``n`` allows, in an order
shuffled by a seeded generator, independently per dimension. The order uses
:meth:`random.Random.random` only, whose sequence for a given seed Python
guarantees across versions, so a case list is stable: results of a matrix
can be compared between runs and machines.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from rigctl.config import RigConfig

__all__ = [
    "DIMENSIONS",
    "SENSOR_OFFSETS",
    "Case",
    "Level",
    "default_case",
    "level_cases",
    "sample_cases",
]


@dataclass(frozen=True)
class Level:
    """One level of a dimension.

    Attributes
    ----------
    name : str
        Short label, unique within its dimension.
    settings : Mapping
        Sim settings it sets (merged into the case's settings).
    offsets : bool
        Whether it adds the :data:`SENSOR_OFFSETS` to every channel.
    """

    name: str
    settings: Mapping[str, Any] = field(default_factory=dict)
    offsets: bool = False


#: Constant sensor offsets by channel kind (channel unit), the size a lab
#: finds after zeroing: 0.2 mm on an LVDT, 500 N on a load cell (0.1% of
#: 500 kN), 50 um on a post's position, 0.1 m/s^2 on an accelerometer.
SENSOR_OFFSETS: Mapping[str, float] = {"lvdt": 2e-4, "load": 500.0, "actuator": 5e-5, "accel": 0.1}


def _actuator_levels() -> tuple[Level, ...]:
    # 30 Hz, 3 ms first: the nearest to the default post (30 Hz, 2 ms)
    return tuple(
        Level(f"{bw}Hz-{ms}ms", {"actuator": {"bandwidth_hz": float(bw), "delay_s": ms / 1e3}})
        for bw in (30, 15, 40)
        for ms in (3, 1, 5)
    )


def _vehicle(stiffness: float | tuple[float, float, float], inertia: float) -> dict:
    return {"vehicle": {"stiffness_scale": stiffness, "inertia_ratio_scale": inertia}}


#: The dimensions and their levels; the first level of each is the default
#: rig's (or the closest to it).
DIMENSIONS: Mapping[str, tuple[Level, ...]] = {
    "spring": (
        Level("cubic"),
        Level("air", {"suspension": {"spring_law": "air"}}),
        # the shipped target's deflection peaks (46 mm middle, 73 mm rear) reach them
        Level(
            "stops",
            {
                "suspension": {
                    "bump_clearance_m": 0.05,
                    "rebound_clearance_m": 0.055,
                    "stop_stiffness_n_m": 2e6,
                    "stop_onset_m": 0.01,
                }
            },
        ),
    ),
    "actuator": _actuator_levels(),
    "friction": tuple(
        Level(f"{f}N", {"suspension": {"friction_n": float(f)}}) for f in (0, 300, 1000)
    ),
    "damper": tuple(
        Level(f"ratio{r}", {"suspension": {"rebound_ratio": float(r)}}) for r in (2, 1, 3)
    ),
    "sensors": (
        Level("noise1"),
        Level("noise1-offsets", offsets=True),
        Level("noise3", {"noise": 3.0}),
        Level("noise3-offsets", {"noise": 3.0}, offsets=True),
    ),
    "vehicle": (
        Level("exact"),
        Level("-15%", _vehicle(0.85, 0.85)),
        Level("+15%", _vehicle(1.15, 1.15)),
        Level("-30%", _vehicle(0.7, 0.7)),
        Level("+30%", _vehicle(1.3, 1.3)),
        Level("k+30%-I-30%", _vehicle(1.3, 0.7)),
        Level("k-30%-I+30%", _vehicle(0.7, 1.3)),
        Level("axles-mixed", _vehicle((0.85, 1.3, 0.7), 1.15)),
    ),
}


def _merge(into: dict, more: Mapping[str, Any]) -> dict:
    """Deep-merge ``more`` into ``into`` (in place); a clash of two leaf values
    is a programming error in the level tables."""
    for key, value in more.items():
        if isinstance(value, Mapping):
            _merge(into.setdefault(key, {}), value)
        elif key in into and into[key] != value:
            raise ValueError(f"variant levels set {key!r} twice: {into[key]!r} and {value!r}")
        else:
            into[key] = value
    return into


@dataclass(frozen=True)
class Case:
    """One level per dimension.

    Attributes
    ----------
    levels : tuple of (str, str)
        ``(dimension, level name)`` for every dimension of :data:`DIMENSIONS`, in its order.
    """

    levels: tuple[tuple[str, str], ...]

    def __post_init__(self) -> None:
        dims = tuple(d for d, _ in self.levels)
        if dims != tuple(DIMENSIONS):
            raise ValueError(f"a case needs one level of each of {list(DIMENSIONS)}, got {dims}")
        for dim, name in self.levels:
            if name not in {lv.name for lv in DIMENSIONS[dim]}:
                known = ", ".join(lv.name for lv in DIMENSIONS[dim])
                raise ValueError(f"{dim} has no level {name!r} (levels: {known})")

    @property
    def name(self) -> str:
        """``dimension=level`` pairs joined by commas (stable, for reports)."""
        return ",".join(f"{d}={n}" for d, n in self.levels)

    def level(self, dimension: str) -> Level:
        """The :class:`Level` this case takes in ``dimension``."""
        name = dict(self.levels)[dimension]
        return next(lv for lv in DIMENSIONS[dimension] if lv.name == name)

    def settings(self, rig: RigConfig, base: Mapping[str, Any] | None = None) -> dict:
        """The sim settings of this case for ``rig``, merged onto ``base``
        (default: none; see :meth:`rig` to start from the rig's own)."""
        out: dict = _merge({}, base or {})
        for dim in DIMENSIONS:
            lv = self.level(dim)
            _merge(out, lv.settings)
            if lv.offsets:
                sensors = out.setdefault("sensors", {})
                seen: dict[str, int] = {}
                for c in rig.channels:
                    if c.kind in SENSOR_OFFSETS:
                        sign = 1.0 if seen.get(c.kind, 0) % 2 == 0 else -1.0
                        seen[c.kind] = seen.get(c.kind, 0) + 1
                        sensors.setdefault(c.name, {})["offset"] = sign * SENSOR_OFFSETS[c.kind]
        return out

    def rig(self, rig: RigConfig) -> RigConfig:
        """``rig`` with the sim driver and this case's settings merged onto
        its own driver settings."""
        settings = self.settings(rig, rig.driver.settings if rig.driver.name == "sim" else None)
        return rig.model_validate(
            {**rig.model_dump(), "driver": {"name": "sim", "settings": settings}}
        )


def default_case() -> Case:
    """The first level of every dimension (the default rig's, or nearest)."""
    return Case(tuple((d, levels[0].name) for d, levels in DIMENSIONS.items()))


def level_cases() -> list[Case]:
    """One case per level of every dimension, the other dimensions at their
    first level: each level on its own (the default case appears once per
    dimension)."""
    base = dict(default_case().levels)
    return [
        Case(tuple((d, lv.name if d == dim else base[d]) for d in DIMENSIONS))
        for dim, levels in DIMENSIONS.items()
        for lv in levels
    ]


def sample_cases(n: int, seed: int = 0) -> list[Case]:
    """``n`` cases covering every level of every dimension at least once.

    Parameters
    ----------
    n : int
        Number of cases; at least the largest number of levels of a dimension.
    seed : int
        Seed of the order (the same ``n`` and ``seed`` give the same list).

    Raises
    ------
    ValueError
        When ``n`` is too small to cover every level.
    """
    most = max(len(levels) for levels in DIMENSIONS.values())
    if n < most:
        raise ValueError(
            f"{n} cases cannot cover the {most} levels of a dimension; ask for at least {most}"
        )
    rng = random.Random(seed)
    columns = {}
    for dim, levels in DIMENSIONS.items():
        k = len(levels)
        column = [levels[i % k].name for i in range(n)]  # every level, as even as n allows
        for i in range(n - 1, 0, -1):  # Fisher-Yates on random() alone (stable sequence)
            j = int(rng.random() * (i + 1))
            column[i], column[j] = column[j], column[i]
        columns[dim] = column
    return [Case(tuple((dim, columns[dim][i]) for dim in DIMENSIONS)) for i in range(n)]
