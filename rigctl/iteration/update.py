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

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rigctl.dsp.filtering import apply_frequency_response, fade_ends
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.inverse import invert_frf
from rigctl.dsp.metrics import band_rms_error_pct, band_split, tracking_metrics
from rigctl.dsp.update import initial_drive, update_drive
from rigctl.errors import InputError
from rigctl.iteration.guard import (
    disagreement_pct,
    model_predicted_response,
    predicted_error_pct,
)
from rigctl.iteration.liftoff import liftoff_weight
from rigctl.iteration.settings import UPDATES, IterationSettings
from rigctl.iteration.updates.adaptive import secant_model_update
from rigctl.iteration.updates.anderson import anderson_update
from rigctl.iteration.updates.describing import describing_update
from rigctl.iteration.updates.newton import MODEL_TOP_HZ, NewtonModel, suspension_lvdts
from rigctl.signals import Channel, TimeHistory
from rigctl.vehicle.onrig import RigVehicleModel

__all__ = ["UPDATES", "DriveIterator", "IterationSettings", "StepResult"]

logger = logging.getLogger(__name__)

#: Relative growth of the worst error (over the best) that counts as divergence.
DIVERGENCE_MARGIN = 0.02


@dataclass
class StepResult:
    """What one iteration measured and decided.

    Attributes
    ----------
    iteration : int
    metrics : dict
        Per channel: ``rms_error_pct`` (in the error band, the judged
        figure), ``rms_error_full_pct``, ``below_band_pct``,
        ``above_band_pct`` (their squares add up to the full figure's),
        ``peak_error_pct``, ``correlation``, ``target_rms``,
        ``response_rms``, ``mean_error``.
    worst_rms_error_pct : float
        The worst channel's judged figure.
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
        Why no next drive: ``"converged"``, ``"diverged"``, ``"no_improvement"``
        (no update's drive was predicted better than the current one).
    next_step : str or None
        The update that made ``next_drive`` (``"model"``, ``"anderson"``,
        ``"describing"``, ``"adaptive"``, ``"classic"``).
    predicted_rms_error_pct : dict or None
        The next drive's judged figure per channel as its own update predicts
        it (the FRF's prediction; the calibrated model's for a model step).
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
    next_step: str | None = None
    predicted_rms_error_pct: dict[str, float] | None = None

    def rms_error_pct(self) -> dict[str, float]:
        return {ch: m["rms_error_pct"] for ch, m in self.metrics.items()}

    def rms_error_full_pct(self) -> dict[str, float]:
        return {ch: m["rms_error_full_pct"] for ch, m in self.metrics.items()}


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
    offsets : mapping of str to float, optional
        Readings at ride height (channel units, :mod:`rigctl.runtime.zeroing`),
        subtracted from every response's channels of these names before
        anything else sees them (the target is a deflection from ride height).
    static_loads : mapping of str to float, optional
        The load channels' readings at rest (N): the tyre lift-off reference.
    limit : callable, optional
        ``drive -> drive`` as it will be played (the actuator limits of
        :func:`rigctl.iteration.limits.enforce_drive_limits`): each proposed
        drive is judged as played.
    """

    def __init__(
        self,
        frf: FrequencyResponse,
        target: TimeHistory,
        settings: IterationSettings,
        drive_channels: list[str],
        load_channels: Sequence[str] = (),
        *,
        vehicle: RigVehicleModel | None = None,
        lvdt_channels: Sequence[str] = (),
        actuator_channels: Sequence[str] = (),
        offsets: Mapping[str, float] | None = None,
        static_loads: Mapping[str, float] | None = None,
        limit: Callable[[TimeHistory], TimeHistory] | None = None,
    ) -> None:
        self.settings = settings
        self.load_channels = tuple(load_channels)
        self.offsets = dict(offsets or {})
        self.static_loads = None if static_loads is None else dict(static_loads)
        self.limit = limit
        # Error weight of the current and the best pair (None: all samples count).
        self._weights: dict[int, np.ndarray | None] = {}
        self.target = target
        self.frf = frf.select(outputs=list(target.names), inputs=list(drive_channels))
        # invert_frf's keywords (it checks the method named by the settings).
        opts: dict[str, Any]
        opts = {
            "method": settings.inverse,
            "regularisation": settings.regularisation,
            "condition_limit": settings.condition_limit,
            "band_hz": settings.band_hz,
        }
        self.inverse_options = opts
        self.inverse = self.inverse0 = invert_frf(self.frf, **opts)
        self.model = self.frf
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        self.scale = 1.0  # the divergence guard's factor on the gain
        self.best: tuple[int, float, TimeHistory, TimeHistory] | None = None
        self.history: list[StepResult] = []
        self._k = 0
        self.newton: NewtonModel | None = None
        self._newton_notices: list[str] = []
        self._lvdts: dict[int, np.ndarray] = {}
        self._untrusted: dict[int, str] = {}  # why a pair makes no model step
        if settings.update == "newton" and settings.model_steps > 0:
            self._start_newton(frf, list(drive_channels), vehicle, lvdt_channels, actuator_channels)

    def _start_newton(
        self,
        frf: FrequencyResponse,
        drive_channels: list[str],
        vehicle: RigVehicleModel | None,
        lvdt_channels: Sequence[str],
        actuator_channels: Sequence[str],
    ) -> None:
        why = None
        if vehicle is None:
            why = (
                "the newton update needs a model of the vehicle on the rig (unsprung masses "
                "and tyres); none was given"
            )
        elif len(actuator_channels) != len(drive_channels):
            why = "the newton update needs the posts' position channels; none were given"
        else:
            try:
                self.newton = NewtonModel(
                    vehicle,
                    frf,
                    drive_channels=drive_channels,
                    actuator_channels=actuator_channels,
                    lvdts=suspension_lvdts(lvdt_channels),
                    target_channels=self.target.names,
                    fs_hz=self.target.sample_rate,
                    inverse_options=self.inverse_options,
                )
            except InputError as exc:
                why = str(exc)
        if why is not None:
            self._newton_notices.append(f"{why}: taking the Anderson step from the start")

    # -- drives -------------------------------------------------------------------

    def frf_initial_drive(self) -> TimeHistory:
        """``d_1 = H^-1 target`` (setpoint channels in m), ends faded."""
        d = initial_drive(self.target, self.inverse)
        chans = [
            Channel(n, "m", "setpoint", "drive from the inverse FRF")
            for n in self.inverse.input_names
        ]
        return TimeHistory(
            d.sample_rate,
            chans,
            self._fade(d.samples),
            {"source": "rigctl iterate: H^-1 target"},
            start_time=d.start_time,
        )

    def _fade(self, x: np.ndarray) -> np.ndarray:
        # The inverse filter spreads drive into the record's first and last
        # seconds; a drive that does not start at rest makes the loop ramp to
        # its first sample before the record, a transient no iteration sees.
        return fade_ends(
            np.array(x, dtype=float), round(self.settings.fade_s * self.target.sample_rate)
        )

    def zeroed(self, response: TimeHistory) -> TimeHistory:
        """``response`` with the offsets at rest subtracted (a copy; as is without offsets)."""
        cols = [
            (response.names.index(n), v) for n, v in self.offsets.items() if n in response.names
        ]
        if not cols:
            return response
        x = np.array(response.samples, dtype=float)
        for j, v in cols:
            x[:, j] -= v
        return response.replace(samples=x)

    def metrics(self, response: TimeHistory) -> dict[str, dict[str, float]]:
        """Per-channel acceptance figures of a (raw) response against the target.

        Both are compared about their means (``mean_error`` reports the
        difference of the means, channel units, the response zeroed at rest):
        the drives carry no DC by design (the correction band excludes it),
        and a mean shift under motion (asymmetric dampers pump a suspension
        down) is not something two posts can remove from three suspensions.
        The judged ``rms_error_pct`` is the error in the error band
        (:func:`rigctl.dsp.metrics.band_rms_error_pct`); ``rms_error_full_pct``
        the whole error, ``below_band_pct`` and ``above_band_pct`` the rest.
        """
        return self._metrics(self.zeroed(response))

    def _metrics(self, response: TimeHistory) -> dict[str, dict[str, float]]:
        t = self.target.samples
        r = response.select(self.target.names).samples
        m = tracking_metrics(t - t.mean(axis=0), r - r.mean(axis=0))
        t_rms = np.sqrt(np.mean((t - t.mean(axis=0)) ** 2, axis=0))
        below, inside, above = band_split(t - r, self.target.sample_rate, self.settings.error_band)
        out = {}
        for j, (name, v) in enumerate(zip(self.target.names, m.values(), strict=True)):
            out[name] = {
                **v, "rms_error_pct": float(100 * np.sqrt(inside[j]) / t_rms[j]),
                "rms_error_full_pct": v["rms_error_pct"],
                "below_band_pct": float(100 * np.sqrt(below[j]) / t_rms[j]),
                "above_band_pct": float(100 * np.sqrt(above[j]) / t_rms[j]),
                "mean_error": float(t[:, j].mean() - r[:, j].mean())}  # fmt: skip
        return out

    def step(self, k: int, drive: TimeHistory, response: TimeHistory) -> StepResult:
        """Take iteration ``k``'s drive and (raw) response; propose the next drive."""
        s = self.settings
        response = self.zeroed(response)
        resp = response.select(self.target.names).replace(start_time=self.target.start_time)
        m = self._metrics(resp)
        worst = max(v["rms_error_pct"] for v in m.values())
        used_gain = s.gain * self.scale
        weight, lifted = liftoff_weight(
            response, self.load_channels, fraction=s.liftoff_fraction, reference=self.static_loads
        )
        self._weights[k] = weight
        notices: list[str] = [*self._newton_notices, *(ev.message(k) for ev in lifted)]
        self._newton_notices = []
        self._k = k
        converged = worst <= s.tolerance_pct
        diverged = self.best is not None and worst > self.best[1] * (1 + DIVERGENCE_MARGIN)
        if self.newton is not None and k <= s.model_steps and not (converged or diverged):
            self._calibrate(k, drive, response, notices)
        if self.best is None or worst < self.best[1]:
            self.best = (k, worst, drive, resp)
        # A step is taken from this pair or the best one: the other weights
        # (a record's length each) are not needed again.
        self._weights = {j: w for j, w in self._weights.items() if j in (k, self.best[0])}
        if converged:
            result = StepResult(
                k, m, worst, True, used_gain, used_gain, self.best[0], None, notices, "converged"
            )
            self.history.append(result)
            return result
        if diverged:
            self.scale *= 0.5
            b = self.best
            if self.newton is not None and s.update == "newton":
                notices.append(
                    f"iteration {k}: no more model steps (the error grew); "
                    f"continuing with the Anderson step"
                )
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
                result = StepResult(
                    k,
                    m,
                    worst,
                    False,
                    used_gain,
                    s.gain * self.scale,
                    b[0],
                    None,
                    notices,
                    "diverged",
                )
                self.history.append(result)
                return result
        base_k, base_worst, base_d, base_r = self.best if diverged else (k, worst, drive, resp)
        nxt, label, predicted = self._propose(
            k,
            drive,
            resp,
            base_d,
            base_r,
            base_worst=base_worst,
            diverged=diverged,
            weight=self._weights[base_k],
            notices=notices,
        )
        if nxt is None:
            b = self.best
            notices.append(
                f"iteration {k}: no update's drive is predicted to do better than "
                f"{base_worst:.2f}%; stopping with the best drive (iteration {b[0]}, "
                f"{b[1]:.2f}%)"
            )
            result = StepResult(
                k,
                m,
                worst,
                False,
                used_gain,
                s.gain * self.scale,
                b[0],
                None,
                notices,
                "no_improvement",
            )
            self.history.append(result)
            return result
        meta = {
            "source": f"rigctl iterate: {label} update of iteration {base_k}",
            "iteration": k + 1,
            "gain": s.gain * self.scale,
        }
        nxt = nxt.replace(metadata=meta)
        result = StepResult(
            k,
            m,
            worst,
            False,
            used_gain,
            s.gain * self.scale,
            self.best[0],
            nxt,
            notices,
            next_step=label,
            predicted_rms_error_pct=predicted,
        )
        self.history.append(result)
        return result

    def _calibrate(
        self, k: int, drive: TimeHistory, response: TimeHistory, notices: list[str]
    ) -> None:
        """Calibrate the vehicle model on this pair and every earlier one; keep
        the pair for a model step only when the calibration earns it."""
        assert self.newton is not None
        lv = response.select(list(self.newton.lvdts)).samples
        self.newton.add_pair(drive.select(list(self.newton.drives)).samples, lv)
        cal = self.newton.calibrate()
        notices.append(cal.message(k))
        # The spring law is judged where the test takes it: the largest
        # deflection measured, or asked for by the target.
        peak = np.abs(lv).max(axis=0)
        t = self.target
        for i, name in enumerate(self.newton.lvdts):
            if name in t.names:
                peak[i] = max(peak[i], float(np.abs(t[name]).max()))
        problems = cal.problems(peak, residual_limit_pct=self.settings.model_residual_limit_pct)
        if problems:
            self._untrusted[k] = "its calibration is not trusted: " + "; ".join(problems)
        else:
            self._lvdts[k] = lv

    # -- the next drive -------------------------------------------------------------

    def _propose(
        self,
        k: int,
        drive: TimeHistory,
        resp: TimeHistory,
        base_d: TimeHistory,
        base_r: TimeHistory,
        *,
        base_worst: float,
        diverged: bool,
        weight: np.ndarray | None,
        notices: list[str],
    ) -> tuple[TimeHistory | None, str, dict[str, float] | None]:
        """The first of the update's steps, then the safer ones, then smaller
        classic steps, whose drive (faded, limited) the FRF predicts better
        than the pair it steps from (:mod:`rigctl.iteration.guard`)."""
        s, t = self.settings, self.target
        fs = t.sample_rate
        names = list(self.inverse.input_names)
        b = base_d.select(names)
        d_now, r_now = drive.select(names).samples, resp.samples
        prev = self._previous
        if s.update in ("anderson", "newton", "adaptive"):
            # The pair the next step's mixing (or secant) pairs with; every
            # played pair counts, the diverged one too.
            self._previous = (d_now, r_now)
        if s.update == "adaptive" and prev is not None:
            # Broyden: the change between two plays tells the derivative along it.
            self.model = secant_model_update(
                self.model, d_now - prev[0], r_now - prev[1], fs, s.band_hz
            )
            self.inverse = invert_frf(self.model, **self.inverse_options)
        lv = self._lvdts.pop(k, None) if s.update == "newton" else None
        opts = self.inverse_options
        chain: list[tuple[str, Callable[[float], np.ndarray]]] = []
        if lv is not None and self.newton is not None:
            model = self.newton
            chain.append(
                (
                    "model",
                    lambda g: model.step(d_now, lv, t.samples, r_now, gain=g, error_weight=weight),
                )
            )
        if s.update in ("anderson", "newton") and prev is not None and not diverged:
            chain.append(
                (
                    "anderson",
                    lambda g: anderson_update(
                        self.frf,
                        d_now,
                        t.samples,
                        r_now,
                        fs,
                        previous=prev,
                        gain=g,
                        inverse_options=opts,
                        error_weight=weight,
                    ),
                )
            )
        if s.update in ("anderson", "newton", "describing"):
            # Stateless: the model is re-fitted from the base pair alone.
            chain.append(
                (
                    "describing",
                    lambda g: describing_update(
                        self.frf,
                        b.samples,
                        t.samples,
                        base_r.samples,
                        fs,
                        gain=g,
                        inverse_options=opts,
                        error_weight=weight,
                    ),
                )
            )
        if s.update == "adaptive":
            inv = self.inverse
            chain.append(
                (
                    "adaptive",
                    lambda g: (
                        update_drive(b, t, self._weighted(base_r, weight), inv, gain=g).samples
                    ),
                )
            )
        chain.append(
            (
                "classic",
                lambda g: (
                    update_drive(
                        b, t, self._weighted(base_r, weight), self.inverse0, gain=g
                    ).samples
                ),
            )
        )
        g = s.gain * self.scale
        steps = [(label, make, g) for label, make in chain]
        h = g / 2
        while h >= s.min_gain:  # then ever smaller classic steps
            steps.append(("classic", chain[-1][1], h))
            h /= 2
        refused: list[str] = []
        why_not = self._untrusted.pop(k, None)
        if why_not is not None:
            refused.append(f"the model step ({why_not})")
        for label, make, gain in steps:
            nxt = b.replace(samples=self._fade(make(gain)))
            played = nxt if self.limit is None else self.limit(nxt)
            x = played.select(names).samples
            if label == "model":
                # Judged by its own prediction; the FRF's is the sanity bound.
                why, pred = self._model_judgement(d_now, lv, r_now, x)
                judge = "the model"
            else:
                why, judge = None, "the FRF"
                pred = predicted_error_pct(
                    self.frf,
                    t.samples,
                    b.samples,
                    base_r.samples,
                    x,
                    fs_hz=fs,
                    error_band_hz=s.error_band,
                )
            what = label if gain == g else f"{label} (gain {gain:.3g})"
            if why is None and pred.max() > base_worst:
                why = (
                    f"{judge} predicts {pred.max():.2f}% for its drive as played, above the "
                    f"{base_worst:.2f}% it steps from"
                )
            if why is None:
                if refused:
                    msg = (
                        f"iteration {k}: not played: {'; '.join(refused)}; the {what} step "
                        f"is (predicted {pred.max():.2f}%)"
                    )
                    logger.warning("%s", msg)
                    notices.append(msg)
                return nxt, what, dict(zip(t.names, pred.tolist(), strict=True))
            refused.append(f"the {what} step ({why})")
        msg = f"iteration {k}: not played: {'; '.join(refused)}"
        logger.warning("%s", msg)
        notices.append(msg)
        return None, "", None

    def _model_judgement(
        self, d_now: np.ndarray, lv: np.ndarray | None, r_now: np.ndarray, played: np.ndarray
    ) -> tuple[str | None, np.ndarray]:
        """The model step's own predicted error (%, per channel) of its drive
        as played, and why it is not believed (or None): its predicted
        response change and the FRF's differ beyond the limit."""
        assert self.newton is not None and lv is not None
        s, fs = self.settings, self.target.sample_rate
        delta = played - d_now
        try:
            model_change = self.newton.predict_change(delta, lv)
        except InputError as exc:
            return str(exc), np.full(len(self.target.names), np.inf)
        frf_change = apply_frequency_response(delta, fs, self.frf.H, freq_hz=self.frf.freq_hz)
        r_model = model_predicted_response(r_now, model_change, frf_change, fs, MODEL_TOP_HZ)
        pred = band_rms_error_pct(self.target.samples, r_model, fs, s.error_band)
        band = (s.error_band[0], min(s.error_band[1], MODEL_TOP_HZ))
        dis = disagreement_pct(model_change, frf_change, fs, band)
        logger.info(
            "model step: predicted %s%%; its change vs the FRF's: %s%% of the model's",
            "/".join(f"{v:.2f}" for v in pred),
            "/".join(f"{v:.0f}" for v in dis),
        )
        if dis.max() > s.model_disagreement_limit_pct:
            j = int(np.argmax(dis))
            return (
                f"its predicted change of {self.target.names[j]} and the FRF's differ by "
                f"{dis[j]:.0f}% of the model's in {band[0]:g}-{band[1]:g} Hz, above the "
                f"limit {s.model_disagreement_limit_pct:g}%"
            ), pred
        return None, pred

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
