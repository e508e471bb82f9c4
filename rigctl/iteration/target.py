"""Iteration targets: load a target file and check it fits the rig and the FRF.

A target file names the channels to match by their names on the rig
(``middle_lvdt``, ``rear_lvdt``, ``middle_accel``...). MCAP target files made
by ``rigctl target from-road`` hold ``/target`` and the model-based shaker
drive ``/drive``; any other time-history file (RPC III, CSV, ERD, a one-topic
MCAP) is read as the target alone.

Every check raises :class:`~rigctl.errors.InputError` (exit 2 in the CLI)
with a message that names what is wrong: an unknown channel, a sample rate
other than the rig's (both rates named), a non-finite sample (channel and
time), a record too short for the FRF's frequency resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from rigctl.errors import InputError, SignalError
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.dsp.frf import FrequencyResponse

__all__ = ["IterationTarget", "check_target_length", "load_target", "validate_target"]

TARGET_TOPIC = "/target"
DRIVE_TOPIC = "/drive"


@dataclass(frozen=True)
class IterationTarget:
    """A validated target.

    Attributes
    ----------
    target : TimeHistory
        The channels to match, at the rig's rate, named as on the rig.
    model_drive : TimeHistory or None
        The model-based drive from the target file (``/drive``), if any.
    path : Path or None
    """

    target: TimeHistory
    model_drive: TimeHistory | None
    path: Path | None = None

    @property
    def channels(self) -> tuple[str, ...]:
        return self.target.names


def validate_target(target: TimeHistory, rig: RigConfig, *, source: str = "target") -> TimeHistory:
    """Check a target against the rig.

    Raises
    ------
    InputError
        For no channels, a channel that is not a measured channel of the rig,
        a duplicate, a sample rate other than the rig's, a non-finite sample
        or a channel that is identically zero.
    """
    if target.n_channels == 0 or target.n_samples == 0:
        raise InputError(
            f"{source}: the target is empty ({target.n_channels} channels, "
            f"{target.n_samples} samples)"
        )
    known = [c.name for c in rig.channels]
    unknown = [n for n in target.names if n not in known]
    if unknown:
        raise InputError(
            f"{source}: target channel {unknown[0]!r} is not a measured channel of rig "
            f"{rig.name!r} (channels: {', '.join(known)}); rename it to the rig's name"
        )
    fs = float(rig.sample_rate_hz)
    if not math.isclose(target.sample_rate, fs, rel_tol=1e-9):
        raise InputError(
            f"{source}: the target is sampled at {target.sample_rate:g} Hz but the rig runs at "
            f"{fs:g} Hz; resample the target to {fs:g} Hz first (e.g. TimeHistory.resample)"
        )
    x = target.samples
    bad = ~np.isfinite(x)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(
            f"{source}: target channel {target.names[j]!r} has a non-finite sample ({x[i, j]}) "
            f"at t = {target.start_time + i / target.sample_rate:.6g} s "
            f"({int(bad[:, j].sum())} in all); a target must be finite"
        )
    flat = [target.names[j] for j in range(x.shape[1]) if not np.any(x[:, j] != x[0, j])]
    if flat:
        raise InputError(f"{source}: target channel {flat[0]!r} is constant: nothing to match")
    return target


def load_target(path: str | Path, rig: RigConfig) -> IterationTarget:
    """Read and validate a target file.

    Parameters
    ----------
    path : path-like
        ``.mcap`` (``/target`` and optionally ``/drive``, or one time-history
        topic) or any format :func:`rigctl.io.read_time_history` reads.
    rig : RigConfig

    Raises
    ------
    InputError
        See :func:`validate_target`; also for a missing file or a ``/drive``
        that does not match the target's length or the rig's drive channels.
    """
    from rigctl.io import read_time_history

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such target file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, not a target file")
    model_drive = None
    if p.suffix.lower() == ".mcap":
        from rigctl.io.mcap import describe_topics
        from rigctl.io.mcap import read_time_history as read_mcap

        topics = [t.topic for t in describe_topics(p) if t.kind == "time_history"]
        if TARGET_TOPIC in topics:
            target = read_mcap(p, TARGET_TOPIC)
            if DRIVE_TOPIC in topics:
                model_drive = read_mcap(p, DRIVE_TOPIC)
        elif len(topics) == 1:
            target = read_mcap(p, topics[0])
        else:
            raise InputError(
                f"{p}: no {TARGET_TOPIC} topic and {len(topics)} time-history topics "
                f"({', '.join(topics) or 'none'}); a target file has {TARGET_TOPIC}"
            )
    else:
        target = read_time_history(p)
    target = validate_target(target, rig, source=str(p))
    if model_drive is not None:
        if model_drive.n_samples != target.n_samples or set(model_drive.names) != set(
            rig.drive_channels
        ):
            raise InputError(
                f"{p}: {DRIVE_TOPIC} ({model_drive.n_samples} samples of "
                f"{', '.join(model_drive.names)}) does not match the target "
                f"({target.n_samples} samples) and the rig's drives {rig.drive_channels}"
            )
        model_drive = model_drive.select(rig.drive_channels)
    return IterationTarget(target, model_drive, p)


def check_target_length(
    target: TimeHistory,
    frf: FrequencyResponse | None = None,
    *,
    segment_s: float | None = None,
    source: str = "target",
) -> None:
    """Refuse a target shorter than the FRF's frequency resolution allows.

    The drive update filters the whole record with the inverse FRF and
    re-estimates spectra over segments of the FRF's length; a record shorter
    than one such segment cannot resolve the lines the FRF was measured
    on. Give the FRF, or the segment length (s) it will be identified with.

    Raises
    ------
    InputError
        Naming both durations and the resolution.
    """
    if frf is None:
        fs = target.sample_rate
        seg = round(float(segment_s or 0) * fs)
    else:
        fs = float(frf.settings.get("sample_rate_hz", target.sample_rate))
        seg = int(frf.settings.get("segment_length", 0)) or 2 * (frf.n_frequencies - 1)
    need = seg
    if target.n_samples < need:
        raise InputError(
            f"{source}: the target is {target.duration:.3g} s long, too short for the FRF's "
            f"resolution {fs / seg:.3g} Hz ({seg / fs:.3g} s segments): it needs at least "
            f"{need / fs:.3g} s; use a longer target or identify with shorter segments"
        )
    if frf is None:
        return
    missing = [n for n in target.names if n not in frf.output_names]
    if missing:
        raise SignalError(
            f"the FRF has no response channel {missing[0]!r} (it has "
            f"{', '.join(frf.output_names)}); identify with that channel measured"
        )
