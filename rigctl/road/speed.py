"""A speed that varies along the road: a table of time (or distance) from
the start of the road to vehicle speed, and the road inputs under the three
wheels at that speed.

The paper attributes the time shifts between its model drives and the
measured road responses to speed fluctuations during the road test; a road
test's own speed record (a time or distance to speed table) removes them.

Between the table's points the speed is linear in the table's axis and
before the first (and after the last) point it is held, so the front wheel's
distance along the road is known in closed form:

* time table, speed ``v(t)`` linear on ``[t_a, t_b]`` with slope ``a``:
  ``s(t) = s(t_a) + v_a (t - t_a) + a (t - t_a)^2 / 2``;
* distance table, ``v(s)`` linear on ``[s_a, s_b]`` with slope ``k`` (1/s):
  ``ds/dt = v(s)``, so ``s(t) = s_a + v_a (e^{k (t - t_a)} - 1) / k`` and
  ``t(s) = t_a + ln(v(s) / v_a) / k`` (``(s - s_a) / v_a`` when ``k = 0``).
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from rigctl.errors import InputError

__all__ = ["SpeedProfile", "read_speed_table"]

MAX_SPEED_M_S = 100.0


@dataclass(frozen=True)
class SpeedProfile:
    """Vehicle speed along a road.

    Parameters
    ----------
    axis : {"time", "distance"}
        What ``points`` are: time (s) or distance (m) from the moment the
        front wheel meets the road's first sample.
    points : ndarray
        The table's abscissae, strictly increasing, >= 0 (s or m).
    speed_m_s : ndarray
        Speed at each point (m/s), > 0.
    """

    axis: Literal["time", "distance"]
    points: np.ndarray
    speed_m_s: np.ndarray

    def __post_init__(self) -> None:
        x = np.asarray(self.points, dtype=float).ravel()
        v = np.asarray(self.speed_m_s, dtype=float).ravel()
        if self.axis not in ("time", "distance"):
            raise InputError(f"speed table axis must be 'time' or 'distance', got {self.axis!r}")
        if x.size == 0 or x.size != v.size:
            raise InputError(
                f"a speed table needs at least one point and one speed per point, got "
                f"{x.size} points and {v.size} speeds"
            )
        if not (np.isfinite(x).all() and np.isfinite(v).all()):
            raise InputError("a speed table must hold finite numbers only")
        if x[0] < 0 or (np.diff(x) <= 0).any():
            raise InputError(
                f"the speed table's {self.axis} column must start at >= 0 and increase "
                f"strictly, got {x.tolist()}"
            )
        if not ((v > 0).all() and (v <= MAX_SPEED_M_S).all()):
            raise InputError(
                f"every speed must be > 0 and <= {MAX_SPEED_M_S * 3.6:g} km/h, got "
                f"{(v * 3.6).round(3).tolist()} km/h"
            )
        object.__setattr__(self, "points", x)
        object.__setattr__(self, "speed_m_s", v)

    @classmethod
    def constant(cls, speed_m_s: float) -> SpeedProfile:
        """One speed all along."""
        return cls("time", np.array([0.0]), np.array([float(speed_m_s)]))

    @property
    def min_speed_m_s(self) -> float:
        return float(self.speed_m_s.min())

    @property
    def max_speed_m_s(self) -> float:
        return float(self.speed_m_s.max())

    def _nodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Time ``t_i`` and distance ``s_i`` at each point, the speeds, and
        the slope of each segment (per s for time tables, per m for distance)."""
        x, v = self.points, self.speed_m_s
        slope = np.diff(v) / np.diff(x) if x.size > 1 else np.zeros(0)
        if self.axis == "time":
            t = x
            seg = v[:-1] * np.diff(x) + 0.5 * slope * np.diff(x) ** 2
            s = v[0] * x[0] + np.concatenate([[0.0], np.cumsum(seg)])
        else:
            s = x
            dt = np.where(
                np.abs(slope) > 0,
                np.log(v[1:] / v[:-1]) / np.where(slope == 0, 1.0, slope),
                np.diff(x) / v[:-1],
            )
            t = x[0] / v[0] + np.concatenate([[0.0], np.cumsum(dt)])
        return t, s, v, slope

    def distance_at(self, time_s: np.ndarray) -> np.ndarray:
        """Distance (m) of the front wheel from the road's start at ``time_s``
        (s from the road's start; negative on the level road before it)."""
        t = np.asarray(time_s, dtype=float)
        tn, sn, vn, slope = self._nodes()
        i = np.clip(np.searchsorted(tn, t, side="right") - 1, 0, tn.size - 1)
        dt = t - tn[i]
        before = t < tn[0]
        # held speed before the first point and after the last
        held = before | (i == tn.size - 1)
        k = np.where(held, 0.0, np.append(slope, 0.0)[i])
        if self.axis == "time":
            s = sn[i] + vn[i] * dt + 0.5 * k * dt**2
        else:
            with np.errstate(over="ignore"):
                grow = np.where(k != 0, np.expm1(k * dt) / np.where(k == 0, 1.0, k), dt)
            s = sn[i] + vn[i] * grow
        return np.where(before, sn[0] + vn[0] * (t - tn[0]), s)

    def time_at(self, distance_m: np.ndarray) -> np.ndarray:
        """Time (s from the road's start) at which the front wheel is at
        ``distance_m`` (m from the road's start; negative before it)."""
        s = np.asarray(distance_m, dtype=float)
        tn, sn, vn, slope = self._nodes()
        i = np.clip(np.searchsorted(sn, s, side="right") - 1, 0, sn.size - 1)
        ds = s - sn[i]
        before = s < sn[0]
        held = before | (i == sn.size - 1)
        if self.axis == "time":
            a = np.where(held, 0.0, np.append(slope, 0.0)[i])
            # v_a dt + a dt^2 / 2 = ds: the root that is >= 0, written so it
            # stays exact as a -> 0
            disc = np.sqrt(np.maximum(vn[i] ** 2 + 2 * a * ds, 0.0))
            dt = 2 * ds / (vn[i] + disc)
        else:
            k = np.where(held, 0.0, np.append(slope, 0.0)[i])
            ratio = 1.0 + k * ds / vn[i]
            dt = np.where(k != 0, np.log(np.maximum(ratio, 1e-300)) / np.where(k == 0, 1, k), 0)
            dt = np.where(k != 0, dt, ds / vn[i])
        return np.where(before, tn[0] + (s - sn[0]) / vn[0], tn[i] + dt)

    def to_dict(self) -> dict[str, object]:
        return {
            "axis": self.axis,
            "points": self.points.tolist(),
            "speed_kmh": np.round(self.speed_m_s * 3.6, 9).tolist(),  # km/h as given
        }


def read_speed_table(path: str | Path) -> SpeedProfile:
    """Read a speed table: CSV with a header ``time_s,speed_kmh`` or
    ``distance_m,speed_kmh``, or TOML with ``axis = "time"|"distance"`` and
    ``points = [[x, speed_kmh], ...]`` (x in s or m from the road's start).

    Raises
    ------
    InputError
        A missing file, an unknown column or axis, a bad number.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"speed table {p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"speed table {p}: cannot read: {exc}") from None
    axes = {"time_s": "time", "distance_m": "distance"}
    if p.suffix.lower() == ".toml":
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"speed table {p}: not valid TOML: {exc}") from None
        axis = data.get("axis")
        rows = data.get("points")
        extra = set(data) - {"axis", "points"}
        if extra or axis not in ("time", "distance") or not isinstance(rows, list):
            raise InputError(
                f'speed table {p}: expected axis = "time" or "distance" and points = '
                f"[[x, speed_kmh], ...] only, got keys {sorted(data)} (axis {axis!r})"
            )
    else:
        reader = list(csv.reader(line for line in text.splitlines() if line.strip()))
        if not reader:
            raise InputError(f"speed table {p}: empty")
        head = [h.strip().lower() for h in reader[0]]
        if len(head) != 2 or head[0] not in axes or head[1] != "speed_kmh":
            raise InputError(
                f"speed table {p}: the header must be time_s,speed_kmh or "
                f"distance_m,speed_kmh, got {','.join(reader[0])!r}"
            )
        axis, rows = axes[head[0]], reader[1:]
    try:
        arr = np.array([[float(a), float(b)] for a, b in rows], dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"speed table {p}: every row must be two numbers ({exc})") from None
    if arr.size == 0:
        raise InputError(f"speed table {p}: no rows")
    try:
        return SpeedProfile("time" if axis == "time" else "distance", arr[:, 0], arr[:, 1] / 3.6)
    except InputError as exc:
        raise InputError(f"speed table {p}: {exc}") from None


def _road_length_s(profile_length_m: float, speed: SpeedProfile) -> float:
    """Travel time (s) of the front wheel over the road."""
    return float(speed.time_at(np.array([profile_length_m]))[0])


def n_road_samples(profile_length_m: float, speed: SpeedProfile, fs: float) -> int:
    """Samples of the front wheel's time on the road (its first to its last sample)."""
    return math.floor(_road_length_s(profile_length_m, speed) * fs + 1e-9) + 1
