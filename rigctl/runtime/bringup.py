"""The bring-up check: a small, slow step on each actuator, and whether
every channel answers it with the right sign and scale.

For each actuator in turn, a drive holds every post at home, moves this one
by ``step`` (a fraction of its stroke) with a minimum-jerk ramp within the
ramp limits, holds, and moves back (:func:`check_drive`); it is played by
:func:`rigctl.runtime.play.play_drive` (pre-flight, supervisor, ramps). The
response is judged against independent expectations
(:func:`judge_step`):

* the actuator's position channel moves by the step: scale (held change
  over the step) within ``1 +/- position_tolerance``, positive;
* the other actuators' positions stay within ``position_tolerance`` of the
  step;
* the latency, the delay (s) that best aligns the position with its
  setpoint, is within ``[0, max_latency_s]``;
* with a vehicle on the posts, the actuator's load cell reads more (a raised
  post carries more of the axle: compression positive), by more than
  ``SIGNIFICANT`` times its noise at rest;
* with a vehicle on, the LVDT of the actuator's axle (``kind = "lvdt"``, its
  name containing the actuator's name, as in ``docs/conventions.md``) reads
  less: its change per metre of step, against the expected static value
  given by the caller (the CLI takes the configured vehicle model's,
  :func:`rigctl.vehicle.response.wheel_to_deflection` at 0 Hz), has its
  sign and lies within ``lvdt_tolerance`` of it (relative); without one,
  within (-1, 0).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.errors import InputError
from rigctl.runtime.preflight import ramp
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import RigConfig

__all__ = ["ActuatorCheck", "CheckResult", "Finding", "check_drive", "check_rig", "judge_step"]

logger = logging.getLogger(__name__)

#: Times at rest before the step, at the step, and after it (s).
REST_S, HOLD_S, AFTER_S = 0.5, 1.5, 0.5
#: A load-cell change must exceed this many noise standard deviations at rest.
SIGNIFICANT = 5.0


@dataclass(frozen=True)
class Finding:
    """One judged channel of one step.

    Attributes
    ----------
    channel, what : str
        The channel and what was checked (``"position"``, ``"still"``,
        ``"latency"``, ``"load"``, ``"lvdt"``).
    measured : float
        Scale (change per metre of step), or latency (s).
    expected : str
        The accepted range, for the operator.
    ok : bool
    """

    channel: str
    what: str
    measured: float
    expected: str
    ok: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "channel": self.channel,
            "what": self.what,
            "measured": self.measured,
            "expected": self.expected,
            "ok": self.ok,
        }


@dataclass
class ActuatorCheck:
    """The step of one actuator: the step (m) and the findings."""

    actuator: str
    step_m: float
    findings: list[Finding] = field(default_factory=list)
    tripped: str | None = None

    @property
    def ok(self) -> bool:
        return self.tripped is None and all(f.ok for f in self.findings)

    def to_dict(self) -> dict[str, Any]:
        return {
            "actuator": self.actuator,
            "step_m": self.step_m,
            "ok": self.ok,
            "tripped": self.tripped,
            "findings": [f.to_dict() for f in self.findings],
        }


@dataclass
class CheckResult:
    """All steps of :func:`check_rig`."""

    actuators: list[ActuatorCheck]
    vehicle: bool

    @property
    def ok(self) -> bool:
        return all(a.ok for a in self.actuators)

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "vehicle": self.vehicle,
            "actuators": [a.to_dict() for a in self.actuators],
        }


def check_drive(rig: RigConfig, actuator: int, step_m: float) -> TimeHistory:
    """The drive of one actuator's step: rest, ramp up by ``step_m`` (m),
    hold, ramp back, rest (every other actuator at home)."""
    home = np.array([a.home_m for a in rig.actuators])
    up = home.copy()
    up[actuator] += step_m
    fs = rig.sample_rate_hz
    rows = np.vstack(
        (
            np.tile(home, (round(REST_S * fs), 1)),
            ramp(rig, home, up),
            np.tile(up, (round(HOLD_S * fs), 1)),
            ramp(rig, up, home),
            np.tile(home, (round(AFTER_S * fs), 1)),
        )
    )
    return TimeHistory(
        fs, rig.setpoint_channels(), rows, {"source": f"check {rig.actuators[actuator].name}"}
    )


def _lvdt_of(rig: RigConfig, name: str) -> int | None:
    hits = [i for i, c in enumerate(rig.channels) if c.kind == "lvdt" and name in c.name]
    return hits[0] if len(hits) == 1 else None


def _latency_s(setpoint: np.ndarray, position: np.ndarray, fs: float, max_s: float) -> float:
    """The delay (s) within ``[0, 2 max_s]`` that minimises the residual of
    ``position(t) = g setpoint(t - delay)`` (least-squares ``g`` per delay)."""
    best, best_lag = np.inf, 0
    for lag in range(int(2 * max_s * fs) + 1):
        s = setpoint[: len(setpoint) - lag]
        p = position[lag:]
        ss = float(s @ s)
        if ss == 0:
            break
        g = float(s @ p) / ss
        r = float(np.sum((p - g * s) ** 2))
        if r < best:
            best, best_lag = r, lag
    return best_lag / fs


def judge_step(
    rig: RigConfig,
    actuator: int,
    step_m: float,
    response: TimeHistory,
    drive: TimeHistory,
    *,
    vehicle: bool = True,
    position_tolerance: float = 0.2,
    lvdt_tolerance: float = 0.5,
    max_latency_s: float = 0.05,
    lvdt_expected: float | None = None,
) -> ActuatorCheck:
    """Judge the response to :func:`check_drive`; see the module docstring.

    Parameters
    ----------
    response : TimeHistory
        Every measured channel, row 0 at the drive's sample 0.
    vehicle : bool
        A vehicle stands on the posts: judge the load cells and LVDTs.
    lvdt_expected : float, optional
        The LVDT's expected static change per metre of step.
    """
    act = rig.actuators[actuator]
    fs = rig.sample_rate_hz
    names = response.names
    x = response.samples
    n_rest = round(REST_S * fs)
    n = min(len(x), drive.n_samples)
    sp = drive.samples[:n, actuator] - act.home_m
    held = np.flatnonzero(np.abs(sp - step_m) < 1e-12)
    # the settled second half of the hold
    held = held[len(held) // 2 :]
    out = ActuatorCheck(act.name, step_m)

    def change(name: str) -> tuple[float, float]:
        col = x[:n, names.index(name)]
        rest = col[: n_rest - round(0.05 * fs)]
        return float(np.nanmean(col[held]) - np.nanmean(rest)), float(np.nanstd(rest))

    tol = f"[{1 - position_tolerance:g}, {1 + position_tolerance:g}]"
    d, _ = change(act.position_channel)
    scale = d / step_m
    out.findings.append(
        Finding(act.position_channel, "position", scale, tol, abs(scale - 1) <= position_tolerance)
    )
    pos = x[:n, names.index(act.position_channel)]
    lat = _latency_s(sp, pos - np.nanmean(pos[:n_rest]), fs, max_latency_s)
    out.findings.append(
        Finding(
            act.position_channel,
            "latency",
            lat,
            f"[0, {max_latency_s:g}] s",
            0 <= lat <= max_latency_s,
        )
    )
    for other in rig.actuators:
        if other is act:
            continue
        d, _ = change(other.position_channel)
        out.findings.append(
            Finding(
                other.position_channel,
                "still",
                d / step_m,
                f"[{-position_tolerance:g}, {position_tolerance:g}]",
                abs(d / step_m) <= position_tolerance,
            )
        )
    if vehicle:
        d, noise = change(act.force_channel)
        need = SIGNIFICANT * max(noise, 1e-12)
        out.findings.append(
            Finding(
                act.force_channel,
                "load",
                d / step_m,
                f"> {need / step_m:.4g} (more load)",
                d > need,
            )
        )
        lv = _lvdt_of(rig, act.name)
        if lv is not None:
            name = rig.channels[lv].name
            d, _ = change(name)
            r = d / step_m
            want = lvdt_expected
            if want is None or want == 0:
                out.findings.append(Finding(name, "lvdt", r, "(-1, 0)", -1 < r < 0))
            else:
                lo, hi = sorted((want * (1 - lvdt_tolerance), want * (1 + lvdt_tolerance)))
                out.findings.append(
                    Finding(
                        name, "lvdt", r, f"[{lo:.3g}, {hi:.3g}] (model {want:.3g})", lo <= r <= hi
                    )
                )
    return out


def check_rig(
    rig: RigConfig,
    *,
    fraction: float = 0.05,
    vehicle: bool = True,
    clock: str | None = None,
    driver: RigDriver | None = None,
    lvdt_expected: dict[str, float] | None = None,
    **tolerances: float,
) -> CheckResult:
    """Step each actuator by ``fraction`` of its stroke and judge the response.

    Parameters
    ----------
    fraction : float
        The step as a fraction of each actuator's stroke, in (0, 0.5].
    vehicle : bool
        A vehicle stands on the posts (judge load cells and LVDTs).
    clock : {"virtual", "realtime"}, optional
        As :func:`rigctl.runtime.play.play_drive`.
    driver : RigDriver, optional
        A driver to reuse; default one made (and closed) per step.
    lvdt_expected : dict, optional
        Actuator name -> its LVDT's expected static change per metre of step.
    **tolerances
        ``position_tolerance``, ``lvdt_tolerance``, ``max_latency_s`` of
        :func:`judge_step`.

    Raises
    ------
    InputError
        A fraction outside (0, 0.5]; a step's drive that fails the pre-flight.
    """
    from rigctl.runtime.play import play_drive, preflight

    if not 0 < fraction <= 0.5:
        raise InputError(f"check: the step must be within (0, 0.5] of the stroke, got {fraction:g}")
    drives = []
    for j, a in enumerate(rig.actuators):
        step = fraction * a.stroke_m
        d = check_drive(rig, j, step)
        preflight(rig, d)  # every step refused before anything moves
        drives.append((j, step, d))
    checks = []
    for j, step, d in drives:
        res = play_drive(rig, d, clock=clock, driver=driver, metadata={"command": "rigctl check"})
        if res.tripped:
            tr = res.trip
            why = (
                "tripped"
                if tr is None
                else (
                    f"{tr.reason}" + (f" on {tr.channel}" if tr.channel else "") + f": {tr.message}"
                )
            )
            c = ActuatorCheck(rig.actuators[j].name, step, tripped=why)
            checks.append(c)
            break  # a tripped rig is not stepped again
        c = judge_step(
            rig,
            j,
            step,
            res.response,
            d,
            vehicle=vehicle,
            lvdt_expected=(lvdt_expected or {}).get(rig.actuators[j].name),
            **tolerances,
        )
        logger.info("check %s: %s", c.actuator, "ok" if c.ok else "MISMATCH")
        checks.append(c)
    return CheckResult(checks, vehicle)
