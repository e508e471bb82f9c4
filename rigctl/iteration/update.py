"""The drive-iteration procedure without hardware: from each (drive, response)
pair to the next drive, with the divergence guard.

:class:`DriveIterator` is pure numerics over ``play(drive) -> response``
(steps 3-5 of ``docs/iteration.md``): it proposes the first drive, takes each drive
and the response it produced, measures the error (RMS %, peak %, correlation
per channel), and proposes the next drive with

``anderson``
    the describing step (the identified model re-fitted at the test level
    from the current pair, one complex factor per response and fine
    frequency line, :mod:`rigctl.iteration.updates.describing`) taken from
    the Anderson-mixed pair of the last two iterations (one complex weight
    per line, :mod:`rigctl.iteration.updates.anderson`);
``newton``
    the default: ``model_steps`` (2) Newton steps on the trailer's physical
    model calibrated from the pairs (vehicle factors and hardening springs,
    :mod:`rigctl.iteration.updates.newton`,
    :mod:`rigctl.iteration.updates.model_step`), then the secant step (the
    classic step on an FRF that learns the test level from the drives
    played, :mod:`rigctl.iteration.updates.secant`), then the Anderson step.
    Its model needs the middle and rear LVDTs as the target, an LVDT per
    suspension, the posts' positions in the FRF and a vehicle with tyres;
    otherwise it goes on without the model steps and says why;
``classic``
    ``d_{k+1} = d_k + g H^-1 (target - response_k)``, ``H`` fixed
    (:mod:`rigctl.iteration.updates.classic`): the reference, and the last
    step of every chain.

Each update is a chain of steps behind one interface
(:class:`rigctl.iteration.updates.base.DriveUpdate`: pairs and a gain in, a
candidate drive and its own predicted error out), named in
:data:`rigctl.iteration.updates.UPDATE_STEPS`; every chain ends with the
describing step (stateless, from the base pair) and the classic step
``d + g H^-1 e`` (:mod:`rigctl.iteration.updates.classic`), then ever
smaller classic steps. The first candidate whose own prediction is not
worse than the pair it steps from is played. The ``adaptive`` (Broyden
secant alone) and ``describing`` updates were dropped as choices: on the
matrix of rig variants (``docs/notes/iterate-matrix.md``) neither reached
the tolerance in more cases than ``anderson``; the secant FRF update came
back as a step of ``newton``, where it raised the matrix's share.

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
from functools import partial
from typing import Any

import numpy as np

from rigctl.dsp.filtering import fade_ends
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.inverse import invert_frf
from rigctl.dsp.metrics import band_split, tracking_metrics
from rigctl.dsp.update import initial_drive
from rigctl.iteration.liftoff import liftoff_weight
from rigctl.iteration.settings import UPDATES, IterationSettings
from rigctl.iteration.step_result import StepResult
from rigctl.iteration.updates import UPDATE_STEPS
from rigctl.iteration.updates.anderson import AndersonStep
from rigctl.iteration.updates.base import Candidate, DriveUpdate, PairHistory
from rigctl.iteration.updates.classic import ClassicStep
from rigctl.iteration.updates.describing import DescribingStep
from rigctl.iteration.updates.model_step import ModelStep, start_model_step
from rigctl.iteration.updates.secant import SecantStep
from rigctl.signals import Channel, TimeHistory
from rigctl.vehicle.onrig import RigVehicleModel

__all__ = ["UPDATES", "DriveIterator", "IterationSettings", "StepResult"]

logger = logging.getLogger(__name__)

#: Relative growth of the worst error (over the best) that counts as divergence.
DIVERGENCE_MARGIN = 0.02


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
        goes on without its model steps and says why in the first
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
        self.inverse = invert_frf(self.frf, **opts)
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        self.scale = 1.0  # the divergence guard's factor on the gain
        self.best: tuple[int, float, TimeHistory, TimeHistory] | None = None
        self.history: list[StepResult] = []
        self._k = 0
        self._notices: list[str] = []
        self.model_step: ModelStep | None = None
        if settings.update == "newton" and settings.model_steps > 0:
            self.model_step, why = start_model_step(
                frf,
                self.frf,
                target.names,
                target.sample_rate,
                drive_channels=list(drive_channels),
                vehicle=vehicle,
                lvdt_channels=lvdt_channels,
                actuator_channels=actuator_channels,
                inverse_options=opts,
                residual_limit_pct=settings.model_residual_limit_pct,
                disagreement_limit_pct=settings.model_disagreement_limit_pct,
            )
            if why is not None:
                self._notices.append(f"{why}: no model steps, the data-driven steps from the start")
        # The update's chain of steps (the registry), then smaller classic steps.
        steps: dict[str, Callable[[], DriveUpdate | None]] = {
            "model": lambda: self.model_step,
            "anderson": lambda: AndersonStep(self.frf, opts),
            "describing": lambda: DescribingStep(self.frf, opts),
            "classic": lambda: ClassicStep(self.frf, self.inverse),
            "secant": lambda: SecantStep(self.frf, opts),
        }
        chain = (steps[name]() for name in UPDATE_STEPS[settings.update])
        self.steps: list[DriveUpdate] = [st for st in chain if st is not None]
        self.classic = ClassicStep(self.frf, self.inverse)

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
        notices: list[str] = [*self._notices, *(ev.message(k) for ev in lifted)]
        self._notices = []
        self._k = k
        converged = worst <= s.tolerance_pct
        diverged = self.best is not None and worst > self.best[1] * (1 + DIVERGENCE_MARGIN)
        ms = self.model_step
        if ms is not None and k <= s.model_steps and not (converged or diverged):
            lv = response.select(list(ms.lvdts)).samples
            d = drive.select(list(ms.drives)).samples
            notices.append(ms.calibrate(k, d, lv, self.target.samples))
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
            if self.model_step is not None:
                notices.append(
                    f"iteration {k}: no more model steps (the error grew); "
                    f"continuing with the data-driven steps"
                )
                self.steps = [st for st in self.steps if st is not self.model_step]
                self.model_step = None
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
        classic steps, whose drive (faded, limited) its own prediction says is
        better than the pair it steps from (:mod:`rigctl.iteration.guard`)."""
        s, t = self.settings, self.target
        names = list(self.inverse.input_names)
        b = base_d.select(names)
        d_now, r_now = drive.select(names).samples, resp.samples
        history = PairHistory(
            iteration=k,
            target=t.samples,
            drive=d_now,
            response=r_now,
            base_drive=b.samples,
            base_response=base_r.samples,
            previous=self._previous,
            diverged=diverged,
            weight=weight,
            fs_hz=t.sample_rate,
            error_band_hz=s.error_band,
            as_played=partial(self._as_played, b),
        )
        # The pair the next step's mixing pairs with: every played pair
        # counts, the diverged one too.
        self._previous = (d_now, r_now)
        g = s.gain * self.scale
        tries: list[tuple[DriveUpdate, float]] = [(st, g) for st in self.steps]
        h = g / 2
        while h >= s.min_gain:  # then ever smaller classic steps
            tries.append((self.classic, h))
            h /= 2
        refused: list[str] = []
        for update, gain in tries:
            what = update.name if gain == g else f"{update.name} (gain {gain:.3g})"
            cand: Candidate | str | None = update.propose(history, gain)
            if cand is None:
                continue
            if isinstance(cand, str):
                refused.append(f"the {what} step ({cand})")
                continue
            pred, why = cand.predicted_pct, cand.refused
            judge = "the model" if update is self.model_step else "the FRF"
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
                nxt = b.replace(samples=cand.drive)
                return nxt, what, dict(zip(t.names, pred.tolist(), strict=True))
            refused.append(f"the {what} step ({why})")
        msg = f"iteration {k}: not played: {'; '.join(refused)}"
        logger.warning("%s", msg)
        notices.append(msg)
        return None, "", None

    def _as_played(self, base: TimeHistory, raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A step's raw drive faded at its ends, and the same as it will be
        played (within the limits), in ``base``'s channels and order."""
        faded = self._fade(raw)
        if self.limit is None:
            return faded, faded
        return faded, self.limit(base.replace(samples=faded)).select(base.names).samples

    def worst_channel_errors(self) -> np.ndarray:
        return np.array([r.worst_rms_error_pct for r in self.history])
