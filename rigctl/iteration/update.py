"""The drive-iteration procedure without hardware: from each (drive, response)
pair to the next drive, with the divergence guard.

:class:`DriveIterator` is pure numerics over ``play(drive) -> response``
(steps 3-5 of ``docs/iteration.md``): it proposes the first drive, takes each drive
and the response it produced, measures the error (RMS %, peak %, correlation
per channel), and proposes the next drive with

``classic``
    ``d_{k+1} = d_k + g H^-1 (target - response_k)``, ``H`` fixed
    (:func:`rigctl.dsp.update.update_drive`);
``adaptive``
    the same step with the model updated from the changes between
    iterations (Broyden's secant update, the part of the model a road drive
    can tell; :mod:`rigctl.iteration.updates.adaptive`).
    :class:`rigctl.dsp.update.AdaptiveUpdater` (full MIMO model update) is not
    used: with road drives the middle and rear drives are one road delayed,
    their cross-power matrix has rank one at every line and its estimate
    diverged on the simulated rig;
``describing``
    the step with the identified model re-fitted at the test level from the
    current pair, one complex factor per response and fine frequency line
    (:mod:`rigctl.iteration.updates.describing`; worst channel 4.5% at iteration 5
    on the default sim and the shipped target);
``anderson``
    the describing step taken from the Anderson-mixed pair of the last two
    iterations (one complex weight per line, :mod:`rigctl.iteration.updates.anderson`;
    worst channel 3.4% at iteration 5 and 2.6% at iteration 6);
``newton``
    the default: ``model_steps`` (2) Newton steps on the trailer's physical
    model calibrated from the pairs (vehicle factors and hardening springs,
    :mod:`rigctl.iteration.updates.newton`), then the Anderson step (worst channel
    2.4% at iteration 5: the 3%-in-5 goal). It needs the middle and rear
    LVDTs as the target, an LVDT per suspension, the posts' positions in
    the FRF and a vehicle with tyres; otherwise it takes the Anderson step
    and says why.

Whatever the update, every drive is faded to rest over its first and last
``fade_s`` seconds (the loop would otherwise ramp to the first sample before
the record, a transient no iteration sees), and samples where a load cell
shows a tyre off its post (below ``liftoff_fraction`` of its mean) are left
out of the error the correction is computed from
(:mod:`rigctl.iteration.liftoff`); the metrics still count them. Without the
two, the default update on the shipped target reached 3.5% at iteration 5
and then grew to 3.7% as each step pushed the lift-off deeper.

Divergence guard: when the worst channel's RMS error is above the best seen
so far, the iteration goes back to the best drive and its response and takes
a smaller step from there (the gain is halved each time, down to
``min_gain``, then the iteration stops with the best drive). Every such
decision is a notice, so the operator sees it.

Because it is deterministic, a session is resumed by replaying the stored
pairs through a new iterator (:mod:`rigctl.iteration.session`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigctl.dsp.filtering import fade_ends
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.inverse import invert_frf
from rigctl.dsp.metrics import tracking_metrics
from rigctl.dsp.update import initial_drive, update_drive
from rigctl.errors import InputError
from rigctl.iteration.liftoff import liftoff_weight
from rigctl.iteration.updates.adaptive import secant_model_update
from rigctl.iteration.updates.anderson import anderson_update
from rigctl.iteration.updates.describing import describing_update
from rigctl.iteration.updates.newton import DEFAULT_MODEL_STEPS, NewtonModel, suspension_lvdts
from rigctl.signals import Channel, TimeHistory
from rigctl.vehicle.onrig import RigVehicleModel

__all__ = ["UPDATES", "DriveIterator", "IterationSettings", "StepResult"]

#: The drive updates: constant model, Broyden secant, describing function,
#: describing function after Anderson mixing, Newton steps on the calibrated
#: vehicle model then Anderson.
UPDATES = ("classic", "adaptive", "describing", "anderson", "newton")

#: Relative growth of the worst error (over the best) that counts as divergence.
DIVERGENCE_MARGIN = 0.02


@dataclass(frozen=True)
class IterationSettings:
    """How to iterate (``IterationConfig`` plus command-line changes)."""

    tolerance_pct: float = 3.0
    max_iterations: int = 8
    gain: float = 1.0
    update: str = "newton"
    initial_drive: str = "auto"
    inverse: str = "tikhonov"
    regularisation: float = 1e-3
    condition_limit: float = 1e3
    band_hz: tuple[float, float] = (0.3, 40.0)
    drive_limit_action: str = "clip"
    min_gain: float = 0.05
    fade_s: float = 1.0
    liftoff_fraction: float = 0.05
    model_steps: int = DEFAULT_MODEL_STEPS

    def __post_init__(self) -> None:
        checks = (
            (self.tolerance_pct > 0, f"tolerance must be > 0 %, got {self.tolerance_pct}"),
            (self.max_iterations >= 1, f"max iterations must be >= 1, got {self.max_iterations}"),
            (0 < self.gain <= 2, f"gain must be in (0, 2], got {self.gain}"),
            (self.update in UPDATES,
             f"update must be one of {', '.join(repr(u) for u in UPDATES)}, got "
             f"{self.update!r}"),
            (self.initial_drive in ("auto", "frf", "model"),
             f"initial drive must be 'auto', 'frf' or 'model', got {self.initial_drive!r}"),
            (self.drive_limit_action in ("clip", "stop"),
             f"drive_limit_action must be 'clip' or 'stop', got {self.drive_limit_action!r}"),
            (0 < self.min_gain <= self.gain, f"min_gain must be in (0, gain], got {self.min_gain}"),
            (self.fade_s >= 0, f"fade_s must be >= 0 s, got {self.fade_s}"),
            (0 <= self.liftoff_fraction < 1,
             f"liftoff_fraction must be in [0, 1), got {self.liftoff_fraction}"),
            (self.model_steps >= 0, f"model_steps must be >= 0, got {self.model_steps}"),
        )  # fmt: skip
        for ok, msg in checks:
            if not ok:
                raise InputError(msg)

    @classmethod
    def from_config(cls, config: Any, **changes: Any) -> IterationSettings:
        base = {k: getattr(config, k) for k in (
            "tolerance_pct", "max_iterations", "gain", "update", "initial_drive", "inverse",
            "regularisation", "condition_limit", "drive_limit_action", "fade_s",
            "liftoff_fraction", "model_steps")}  # fmt: skip
        base["band_hz"] = tuple(config.band_hz)
        base.update({k: v for k, v in changes.items() if v is not None})
        return cls(**base)

    def to_dict(self) -> dict[str, Any]:
        return {**self.__dict__, "band_hz": list(self.band_hz)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IterationSettings:
        # A session recorded before fade_s and liftoff_fraction existed ran
        # without them: resuming it so gives the result it would have given.
        return cls(**{"fade_s": 0.0, "liftoff_fraction": 0.0, **data,
                      "band_hz": tuple(data["band_hz"])})


@dataclass
class StepResult:
    """What one iteration measured and decided.

    Attributes
    ----------
    iteration : int
    metrics : dict
        Per channel: ``rms_error_pct``, ``peak_error_pct``, ``correlation``,
        ``target_rms``, ``response_rms``.
    worst_rms_error_pct : float
    converged : bool
        Every channel within the tolerance.
    gain : float
        The gain that made this iteration's drive (nominal x guard factor).
    next_gain : float
    best_iteration : int
    next_drive : TimeHistory or None
        None when the iteration stops (converged, or the guard gave up).
    notices : list of str
    stopped : str or None
        Why no next drive: ``"converged"``, ``"diverged"``.
    """

    iteration: int
    metrics: dict[str, dict[str, float]]
    worst_rms_error_pct: float
    converged: bool
    gain: float
    next_gain: float
    best_iteration: int
    next_drive: TimeHistory | None
    notices: list[str] = field(default_factory=list)
    stopped: str | None = None

    def rms_error_pct(self) -> dict[str, float]:
        return {ch: m["rms_error_pct"] for ch, m in self.metrics.items()}


class DriveIterator:
    """Drive iteration over (drive, response) pairs; see the module docstring.

    Parameters
    ----------
    frf : FrequencyResponse
        Responses x drives; its outputs must include the target's channels.
    target : TimeHistory
        The channels to match (rig names, rig rate).
    settings : IterationSettings
    drive_channels : sequence of str
        The rig's drive channels, in actuator order.
    load_channels : sequence of str, optional
        The wheel-force channels watched for tyre lift-off
        (:mod:`rigctl.iteration.liftoff`); none by default.
    vehicle : RigVehicleModel, optional
        The trailer on the rig, for the ``newton`` update's model.
    lvdt_channels, actuator_channels : sequence of str, optional
        The rig's LVDT channels (one per suspension) and the posts' position
        channels (actuator order), for the ``newton`` update. Without them,
        or when the target is not the middle and rear LVDTs, ``newton``
        takes the Anderson step from the start and says why in the first
        iteration's notices.
    """

    def __init__(self, frf: FrequencyResponse, target: TimeHistory, settings: IterationSettings,
                 drive_channels: list[str], load_channels: Sequence[str] = (), *,
                 vehicle: RigVehicleModel | None = None, lvdt_channels: Sequence[str] = (),
                 actuator_channels: Sequence[str] = ()) -> None:
        self.settings = settings
        self.load_channels = tuple(load_channels)
        # Error weight of the current and the best pair (None: all samples count).
        self._weights: dict[int, np.ndarray | None] = {}
        self.target = target
        self.frf = frf.select(outputs=list(target.names), inputs=list(drive_channels))
        opts = {"method": settings.inverse, "regularisation": settings.regularisation,
                "condition_limit": settings.condition_limit, "band_hz": settings.band_hz}
        self.inverse_options = opts
        self.inverse = invert_frf(self.frf, **opts)
        self.model = self.frf
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        self.scale = 1.0  # the divergence guard's factor on the gain
        self.best: tuple[int, float, TimeHistory, TimeHistory] | None = None
        self.history: list[StepResult] = []
        self._k = 0
        self.newton: NewtonModel | None = None
        self._newton_notices: list[str] = []
        self._lvdts: dict[int, np.ndarray] = {}
        if settings.update == "newton" and settings.model_steps > 0:
            self._start_newton(frf, list(drive_channels), vehicle, lvdt_channels,
                               actuator_channels)

    def _start_newton(self, frf: FrequencyResponse, drive_channels: list[str],
                      vehicle: RigVehicleModel | None, lvdt_channels: Sequence[str],
                      actuator_channels: Sequence[str]) -> None:
        why = None
        if vehicle is None:
            why = ("the newton update needs a model of the vehicle on the rig (unsprung masses "
                   "and tyres); none was given")
        elif len(actuator_channels) != len(drive_channels):
            why = "the newton update needs the posts' position channels; none were given"
        else:
            try:
                self.newton = NewtonModel(
                    vehicle, frf, drive_channels=drive_channels,
                    actuator_channels=actuator_channels, lvdts=suspension_lvdts(lvdt_channels),
                    target_channels=self.target.names, fs_hz=self.target.sample_rate,
                    inverse_options=self.inverse_options)
            except InputError as exc:
                why = str(exc)
        if why is not None:
            self._newton_notices.append(f"{why}: taking the Anderson step from the start")

    # -- drives -------------------------------------------------------------------

    def frf_initial_drive(self) -> TimeHistory:
        """``d_1 = H^-1 target`` (setpoint channels in m), ends faded."""
        d = initial_drive(self.target, self.inverse)
        chans = [Channel(n, "m", "setpoint", "drive from the inverse FRF")
                 for n in self.inverse.input_names]
        return TimeHistory(d.sample_rate, chans, self._fade(d.samples),
                           {"source": "rigctl iterate: H^-1 target"}, start_time=d.start_time)

    def _fade(self, x: np.ndarray) -> np.ndarray:
        # The inverse filter spreads drive into the record's first and last
        # seconds; a drive that does not start at rest makes the loop ramp to
        # its first sample before the record, a transient no iteration sees.
        return fade_ends(np.array(x, dtype=float), round(self.settings.fade_s *
                                                          self.target.sample_rate))

    def metrics(self, response: TimeHistory) -> dict[str, dict[str, float]]:
        """Per-channel acceptance figures of a response against the target.

        Both are compared about their means (``mean_error`` reports the
        difference of the means, channel units): the drives carry no DC by
        design (the correction band excludes it), an LVDT's zero is where the
        rig was at rest, and a mean shift under motion (asymmetric dampers
        pump a suspension down) is not something two posts can remove from
        three suspensions.
        """
        t = self.target.samples
        r = response.select(self.target.names).samples
        m = tracking_metrics(t - t.mean(axis=0), r - r.mean(axis=0))
        out = {}
        for j, (name, v) in enumerate(zip(self.target.names, m.values(), strict=True)):
            out[name] = {**v, "mean_error": float(t[:, j].mean() - r[:, j].mean())}
        return out

    def step(self, k: int, drive: TimeHistory, response: TimeHistory) -> StepResult:
        """Take iteration ``k``'s drive and response; propose the next drive."""
        s = self.settings
        resp = response.select(self.target.names).replace(start_time=self.target.start_time)
        m = self.metrics(resp)
        worst = max(v["rms_error_pct"] for v in m.values())
        used_gain = s.gain * self.scale
        weight, lifted = liftoff_weight(response, self.load_channels,
                                        fraction=s.liftoff_fraction)
        self._weights[k] = weight
        notices: list[str] = [*self._newton_notices, *(ev.message(k) for ev in lifted)]
        self._newton_notices = []
        self._k = k
        converged = worst <= s.tolerance_pct
        diverged = self.best is not None and worst > self.best[1] * (1 + DIVERGENCE_MARGIN)
        if self.newton is not None and k <= s.model_steps and not (converged or diverged):
            # This pair makes a model step: calibrate on it and every earlier one.
            lv = response.select(list(self.newton.lvdts)).samples
            self.newton.add_pair(drive.select(list(self.newton.drives)).samples, lv)
            self._lvdts[k] = lv
            notices.append(self.newton.calibrate().message(k))
        if self.best is None or worst < self.best[1]:
            self.best = (k, worst, drive, resp)
        # A step is taken from this pair or the best one: the other weights
        # (a record's length each) are not needed again.
        self._weights = {j: w for j, w in self._weights.items() if j in (k, self.best[0])}
        if converged:
            result = StepResult(k, m, worst, True, used_gain, used_gain, self.best[0], None,
                                notices, "converged")
            self.history.append(result)
            return result
        if diverged:
            self.scale *= 0.5
            b = self.best
            if self.newton is not None and s.update == "newton":
                notices.append(f"iteration {k}: no more model steps (the error grew); "
                               f"continuing with the Anderson step")
                self.newton = None
            notices.append(
                f"iteration {k}: the worst RMS error grew to {worst:.2f}% (best {b[1]:.2f}% at "
                f"iteration {b[0]}): gain reduced to {s.gain * self.scale:.3g}, going back to "
                f"the drive of iteration {b[0]}"
            )
            if s.gain * self.scale < s.min_gain:
                notices.append(
                    f"iteration {k}: the gain would fall below {s.min_gain:g}; stopping with "
                    f"the best drive (iteration {b[0]}, {b[1]:.2f}%)"
                )
                result = StepResult(k, m, worst, False, used_gain, s.gain * self.scale, b[0],
                                    None, notices, "diverged")
                self.history.append(result)
                return result
        base_k, _, base_d, base_r = self.best if diverged else (k, worst, drive, resp)
        nxt = self._next(drive, resp, base_d, base_r, diverged=diverged,
                         weight=self._weights[base_k])
        meta = {"source": f"rigctl iterate: update of iteration {base_k}",
                "iteration": k + 1, "gain": s.gain * self.scale}
        nxt = nxt.replace(samples=self._fade(nxt.samples), metadata=meta)
        result = StepResult(k, m, worst, False, used_gain, s.gain * self.scale, self.best[0],
                            nxt, notices)
        self.history.append(result)
        return result

    def _next(self, drive: TimeHistory, resp: TimeHistory, base_d: TimeHistory,
              base_r: TimeHistory, *, diverged: bool,
              weight: np.ndarray | None) -> TimeHistory:
        s, t = self.settings, self.target
        names = list(self.inverse.input_names)
        b = base_d.select(names)
        g = s.gain * self.scale
        if s.update == "newton" and self.newton is not None and self._k in self._lvdts:
            # A model step from this pair; it is also the pair the Anderson
            # step after the model steps mixes with.
            d_now = drive.select(names).samples
            self._previous = (d_now, resp.samples)
            new = self.newton.step(d_now, self._lvdts.pop(self._k), t.samples, resp.samples,
                                   gain=g, error_weight=weight)
            return b.replace(samples=new)
        if s.update in ("anderson", "newton"):
            # The last played pair and this one, mixed per line; after a
            # divergence the step is the plain describing one from the best.
            d_now, r_now = drive.select(names).samples, resp.samples
            prev, self._previous = self._previous, (d_now, r_now)
            if prev is None or diverged:
                new = describing_update(self.frf, b.samples, t.samples, base_r.samples,
                                        t.sample_rate, gain=g,
                                        inverse_options=self.inverse_options,
                                        error_weight=weight)
            else:
                new = anderson_update(self.frf, d_now, t.samples, r_now, t.sample_rate,
                                      previous=prev, gain=g,
                                      inverse_options=self.inverse_options, error_weight=weight)
            return b.replace(samples=new)
        if s.update == "describing":
            # Stateless: the model is re-fitted from the base pair alone.
            new = describing_update(self.frf, b.samples, t.samples, base_r.samples,
                                    t.sample_rate, gain=g, inverse_options=self.inverse_options,
                                    error_weight=weight)
            return b.replace(samples=new)
        if s.update == "adaptive":
            # Broyden: the change between two plays tells the derivative along
            # the change; every pair counts, the diverged one too. The step is
            # taken from the base (the best drive after a divergence).
            d_now, r_now = drive.select(names).samples, resp.samples
            if self._previous is not None:
                d_prev, r_prev = self._previous
                self.model = secant_model_update(self.model, d_now - d_prev, r_now - r_prev,
                                                 t.sample_rate, s.band_hz)
                self.inverse = invert_frf(self.model, **self.inverse_options)
            self._previous = (d_now, r_now)
        return update_drive(b, t, self._weighted(base_r, weight), self.inverse, gain=g)

    def _weighted(self, response: TimeHistory, weight: np.ndarray | None) -> TimeHistory:
        """The response whose error against the target is ``w (t - r)``
        (both about their means), for the updates that take a response."""
        if weight is None:
            return response
        t, r = self.target.samples, response.samples
        e = (t - t.mean(axis=0)) - (r - r.mean(axis=0))
        return response.replace(samples=t - weight[:, None] * e)

    def worst_channel_errors(self) -> np.ndarray:
        return np.array([r.worst_rms_error_pct for r in self.history])
