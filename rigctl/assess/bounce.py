"""The bounce test of EU Directive 96/53/EC Annex II (and Australia's VSB 11)
on the rig: ``rigctl test bounce``.

What the regulations measure: the free vertical oscillation of the sprung
mass above the axle group at its load. It passes when the frequency is at
most 2.0 Hz and the mean damping ratio ``D`` more than 20 % of critical;
with the dampers removed or disabled, ``D`` must be at most 50 % of that
mean. VSB 11 adds static load sharing within 5 % between the axles of the
group and friction at most 50 % of the total damping.

On the rig (:mod:`rigctl.assess.bouncedrive`): both posts rise slowly, drop
80 mm (or as far as the stroke allows) as fast as the limits allow, and
stand still while the decay is recorded by the suspension-deflection
transducers above the middle and rear axles (the body's free vibration is
what the suspension sees), repeated with a settling time between drops.
Each decay is analysed by the Annex's own method and by a fit of damped
oscillations (:mod:`rigctl.assess.decay`); the criteria are judged on the
Annex's values (its formula ``D = ln(A1/A2) / 2 pi``), the exact damping
ratio and the fit are reported beside them. The load sharing is that of the
static loads the load cells read at rest before the run. A damper-disabled
run is marked so by the operator (``dampers_disabled``); its ratio to the
damped run's mean ``D`` needs that run's result (``baseline``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.assess.bouncedrive import BounceDrive, bounce_drive
from rigctl.assess.decay import DecayAnalysis, analyse_decay
from rigctl.errors import InputError, SafetyError

if TYPE_CHECKING:
    from collections.abc import Mapping

    from rigctl.config import RigConfig
    from rigctl.runtime.play import PlayResult

__all__ = [
    "DAMPING_MIN",
    "DISABLED_RATIO_MAX",
    "FREQUENCY_MAX_HZ",
    "FRICTION_MAX",
    "LOAD_SHARING_TOLERANCE",
    "BounceResult",
    "analyse_bounce",
    "decay_channels",
    "run_bounce_test",
]

logger = logging.getLogger(__name__)

#: The Annex's limits: frequency (Hz), mean damping ratio (above), the
#: damper-disabled ratio (at most); VSB 11's friction share and load sharing.
FREQUENCY_MAX_HZ = 2.0
DAMPING_MIN = 0.20
DISABLED_RATIO_MAX = 0.50
FRICTION_MAX = 0.50
LOAD_SHARING_TOLERANCE = 0.05


def decay_channels(rig: RigConfig, channels: Mapping[str, str] | None = None) -> dict[str, str]:
    """Actuator (axle) name -> the suspension-deflection channel above it.

    Default: the channel ``<actuator>_lvdt`` of kind ``lvdt``.

    Raises
    ------
    InputError
        A channel missing or not of kind ``lvdt``.
    """
    kinds = {c.name: c.kind for c in rig.channels}
    out = {}
    for a in rig.actuators:
        ch = (channels or {}).get(a.name, f"{a.name}_lvdt")
        if kinds.get(ch) != "lvdt":
            raise InputError(
                f"axle {a.name!r}: no suspension-deflection channel {ch!r} of kind 'lvdt' "
                f"(name it with --channels {a.name}=CHANNEL); the rig's lvdt channels are "
                f"{', '.join(n for n, k in kinds.items() if k == 'lvdt') or 'none'}"
            )
        out[a.name] = ch
    unknown = set(channels or {}) - {a.name for a in rig.actuators}
    if unknown:
        raise InputError(
            f"--channels names {sorted(unknown)}, which are not actuators "
            f"({', '.join(a.name for a in rig.actuators)})"
        )
    return out


def _stats(values: list[float]) -> tuple[float, float]:
    v = np.asarray(values, dtype=float)
    return float(np.mean(v)), float(np.std(v, ddof=1)) if v.size > 1 else 0.0


@dataclass
class BounceResult:
    """Everything the bounce test measured (see :meth:`to_dict`)."""

    drive: BounceDrive
    channels: dict[str, str]
    analyses: dict[str, list[DecayAnalysis]]
    off_post_s: dict[str, list[float]]
    static_n: dict[str, float]
    dampers_disabled: bool
    baseline_damping: dict[str, float] | None = None
    tripped: bool = False
    trip: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)

    def axle_summary(self, axle: str) -> dict[str, Any]:
        an = self.analyses[axle]
        f, f_sd = _stats([a.annex.frequency_hz for a in an])
        z, z_sd = _stats([a.annex.damping_ratio for a in an])
        d, d_sd = _stats([a.annex.damping_annex for a in an])
        ff, ff_sd = _stats([a.fit.frequency_hz for a in an])
        fz, fz_sd = _stats([a.fit.damping_ratio for a in an])
        fr = [a.annex.friction_fraction for a in an if np.isfinite(a.annex.friction_fraction)]
        friction = float(np.mean(fr)) if fr else None
        passed: dict[str, bool | None] = {"frequency": bool(f <= FREQUENCY_MAX_HZ)}
        ratio = None
        if self.dampers_disabled:
            passed["damping"] = None  # the damped run's criterion
            if self.baseline_damping and axle in self.baseline_damping:
                ratio = d / self.baseline_damping[axle]
                passed["dampers_disabled_ratio"] = bool(ratio <= DISABLED_RATIO_MAX)
            else:
                passed["dampers_disabled_ratio"] = None
        else:
            passed["damping"] = bool(d > DAMPING_MIN)
        passed["friction"] = None if friction is None else bool(friction <= FRICTION_MAX)
        return {
            "channel": self.channels[axle],
            "frequency_hz": f, "frequency_hz_std": f_sd,
            "damping_ratio": z, "damping_ratio_std": z_sd,
            "damping_annex": d, "damping_annex_std": d_sd,
            "fit": {"frequency_hz": ff, "frequency_hz_std": ff_sd,
                    "damping_ratio": fz, "damping_ratio_std": fz_sd},
            "fit_vs_annex": {"frequency_pct": 100 * (ff - f) / f,
                             "damping_ratio_pct": 100 * (fz - z) / z if z else None},
            "friction_fraction": friction,
            "dampers_disabled_ratio": ratio,
            "repeats": [a.to_dict() for a in an],
            "off_post_s": list(self.off_post_s[axle]),
            "pass": passed,
        }  # fmt: skip

    def load_sharing(self) -> dict[str, Any]:
        loads = np.array(list(self.static_n.values()))
        lsc = loads / loads.mean()
        return {
            "static_n": dict(self.static_n),
            "lsc": {a: float(v) for a, v in zip(self.static_n, lsc, strict=True)},
            "pass": bool(np.all(np.abs(lsc - 1) <= LOAD_SHARING_TOLERANCE)),
        }

    def to_dict(self) -> dict[str, Any]:
        """The ``rigctl test bounce --json`` object."""
        axles = {a: self.axle_summary(a) for a in self.analyses}
        share = self.load_sharing()
        verdicts = [v for s in axles.values() for v in s["pass"].values() if v is not None]
        verdicts.append(share["pass"])
        return {
            "test": "bounce", "standard": "EU 96/53/EC Annex II; VSB 11",
            "dampers_disabled": self.dampers_disabled, "repeats": len(self.drive.release_rows),
            "drop_m": self.drive.drop_m, "drop_s": self.drive.drop_s,
            "limits": {"frequency_max_hz": FREQUENCY_MAX_HZ, "damping_min": DAMPING_MIN,
                       "dampers_disabled_ratio_max": DISABLED_RATIO_MAX,
                       "friction_fraction_max": FRICTION_MAX,
                       "load_sharing_tolerance": LOAD_SHARING_TOLERANCE},
            "axles": axles, "load_sharing": share,
            "tripped": self.tripped, "trip": self.trip,
            "pass": bool(all(verdicts)) and not self.tripped, "notes": list(self.notes),
        }  # fmt: skip


def analyse_bounce(
    rig: RigConfig,
    drive: BounceDrive,
    played: PlayResult,
    *,
    channels: Mapping[str, str] | None = None,
    dampers_disabled: bool = False,
    baseline_damping: Mapping[str, float] | None = None,
    skip_s: float = 0.05,
    modes: int = 2,
) -> BounceResult:
    """Analyse the response of a played bounce drive.

    Raises
    ------
    InputError
        A decay too short for two peaks in the same direction.
    SafetyError
        The rig tripped (or was aborted) before the first decay was recorded.
    """
    from rigctl.assess.wheelforce import wheel_forces

    chans = decay_channels(rig, channels)
    h = played.response
    fs = h.sample_rate
    names = [a.name for a in rig.actuators]
    if played.static_load_n is None:
        raise InputError(
            "the played bounce drive carries no static loads (N): the wheel forces need them"
        )
    static = {n: float(v) for n, v in zip(names, played.static_load_n, strict=True)}
    complete = [k for k, e in enumerate(drive.end_rows) if e <= h.n_samples]
    if not complete:
        why = "" if played.trip is None else f" ({played.trip.reason}: {played.trip.message})"
        # a trip is the rig's failure, not bad input (exit 1, not 2)
        raise SafetyError(
            f"the run stopped after {h.n_samples / fs:.2f} s{why}, before the "
            f"first decay was recorded"
        )
    forces = wheel_forces(
        h.replace(samples=h.samples[: drive.end_rows[complete[-1]]]), rig, static_n=static
    )
    frac = rig.iteration.liftoff_fraction or 0.0
    analyses: dict[str, list[DecayAnalysis]] = {n: [] for n in names}
    off: dict[str, list[float]] = {n: [] for n in names}
    for k in complete:
        r0, r1, e = drive.release_rows[k], drive.rest_rows[k], drive.end_rows[k]
        for j, n in enumerate(names):
            x = h[chans[n]][r1:e]
            try:
                analyses[n].append(analyse_decay(x, fs, modes=modes, skip_s=skip_s))
            except InputError as exc:
                raise InputError(f"axle {n!r}, drop {k + 1}: {exc}") from None
            f = forces.force_n[r0:e, j]
            off[n].append(float(np.count_nonzero(f < frac * static[n]) / fs))
    res = BounceResult(
        drive,
        chans,
        analyses,
        off,
        static,
        dampers_disabled,
        dict(baseline_damping) if baseline_damping else None,
        tripped=played.tripped,
        trip=None if played.trip is None else played.trip.to_event(),
    )
    if len(complete) < len(drive.release_rows):
        res.notes.append(
            f"the run stopped early: {len(complete)} of {len(drive.release_rows)} drops analysed"
        )
    if not any(v > 0 for vs in off.values() for v in vs):
        res.notes.append(
            "the tyres did not leave the posts in the drops: the axles followed "
            "the posts down (their suspension pushes them faster than the posts' "
            "acceleration limit); the decay is free all the same once the posts stop"
        )
    if dampers_disabled and not baseline_damping:
        res.notes.append(
            "dampers disabled: the 50 % ratio needs the damped run's result (--baseline)"
        )
    return res


def run_bounce_test(
    rig: RigConfig,
    *,
    repeats: int = 3,
    dampers_disabled: bool = False,
    baseline_damping: Mapping[str, float] | None = None,
    channels: Mapping[str, str] | None = None,
    drop_m: float = 0.080,
    settle_s: float = 12.0,
    play_options: Mapping[str, Any] | None = None,
) -> BounceResult:
    """Build the drive, play it (:func:`rigctl.runtime.play.play_drive`), analyse it.

    ``play_options`` go to ``play_drive`` (driver, clock, output, consumers,
    supervisor, handle_signals, metadata).

    Raises
    ------
    InputError
        Bad parameters or channels (before anything moves), a decay too short.
    DriveLimitError
        The drive refused by the pre-flight (a rig too slow or too short).
    """
    from rigctl.runtime.play import play_drive, preflight

    chans = decay_channels(rig, channels)  # before anything moves
    bd = bounce_drive(rig, repeats=repeats, drop_m=drop_m, settle_s=settle_s)
    preflight(rig, bd.drive)
    opts = {
        "metadata": {"command": "rigctl test bounce", "dampers_disabled": dampers_disabled},
        **(play_options or {}),
    }
    played = play_drive(rig, bd.drive, **opts)
    return analyse_bounce(
        rig,
        bd,
        played,
        channels=chans,
        dampers_disabled=dampers_disabled,
        baseline_damping=baseline_damping,
    )
