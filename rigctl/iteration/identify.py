"""System identification of the rig: step 1 of drive-file iteration.

Band-limited random noise (:mod:`rigctl.dsp.excitation`) is played on both
actuators at once through :func:`rigctl.runtime.play.play_drive` (pre-flight, ramps,
supervisor), and the MIMO frequency response from the drives actually played
to every measured channel is estimated (:func:`rigctl.dsp.frf.estimate_frf`,
``H`` of shape ``(n_channels, n_drives, n_f)``). Iteration then selects the
rows of the channels it matches (LVDTs, loads or accelerometers).

The excitation is checked against the actuator limits *before anything
moves* (:func:`rigctl.dsp.excitation.check_excitation_limits`). A level
given explicitly by the operator is refused when it does not fit; the level
taken from the configuration may instead be scaled down to fit
(``fit_level=True``, what ``rigctl iterate`` does when it identifies on its
own), and that is always reported in :attr:`Identification.notices`.

The result is stored in one MCAP file (:func:`save_identification`): the FRF
as a record on ``/frf`` (channel names, estimator, settings) with its arrays
(frequencies, ``H``, coherences) as float64 array messages on
``/frf/arrays``, the settings on ``/settings``, the raw excitation on
``/excitation`` and the measured response on ``/response``. Files of the
first format, with the arrays as JSON lists inside the ``/frf`` record, are
still read by :func:`load_frf`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.config import IdentifyConfig as _IdentifyConfig
from rigctl.dsp.excitation import (
    Excitation,
    check_excitation_limits,
    generate_excitation,
    predict_excitation_peaks,
)
from rigctl.dsp.frf import FrequencyResponse, estimate_frf
from rigctl.errors import DriveLimitError, FormatError, InputError, SafetyError
from rigctl.signals import TimeHistory

if TYPE_CHECKING:
    from drivers.base import RigDriver
    from rigctl.config import IdentifyConfig, RigConfig
    from rigctl.runtime.loop import BlockConsumer

__all__ = [
    "FIT_MARGIN",
    "FRF_ARRAYS_TOPIC",
    "Identification",
    "IdentifySettings",
    "identify_rig",
    "load_frf",
    "plan_excitation",
    "save_identification",
]

logger = logging.getLogger(__name__)

#: Fraction of the tightest actuator limit a fitted excitation level may use.
FIT_MARGIN = 0.8
FRF_TOPIC = "/frf"
FRF_ARRAYS_TOPIC = "/frf/arrays"
SETTINGS_TOPIC = "/settings"
EXCITATION_TOPIC = "/excitation"
RESPONSE_TOPIC = "/response"


_DEFAULTS = _IdentifyConfig()


@dataclass(frozen=True)
class IdentifySettings:
    """How to identify: the rig's :class:`~rigctl.config.IdentifyConfig` plus
    what the command line changes.

    Attributes
    ----------
    level_rms_m : float
        RMS drive displacement per actuator (m).
    band_hz : (float, float)
        Flat band of the excitation spectrum (Hz).
    duration_s : float
        Length of the excitation (s), ramps of the loop not included.
    spectrum : {"white", "pink"}
    signal : {"random", "periodic-random"}
    segment_s : float
        FRF segment length (s); the frequency resolution is ``1 / segment_s``.
    estimator : {"H1", "H2", "Hv"}
    seed : int
        Seed of the excitation's random generator.
    fit_level : bool
        Scale a level that exceeds an actuator limit down to fit (with
        :data:`FIT_MARGIN`) instead of refusing it.
    """

    # The defaults are the configuration's (rigctl.config.IdentifyConfig), so
    # that the two cannot disagree.
    level_rms_m: float = _DEFAULTS.level_rms_m
    band_hz: tuple[float, float] = _DEFAULTS.band_hz
    duration_s: float = _DEFAULTS.duration_s
    spectrum: str = _DEFAULTS.spectrum
    signal: str = _DEFAULTS.signal
    segment_s: float = _DEFAULTS.segment_s
    estimator: str = _DEFAULTS.estimator
    seed: int = _DEFAULTS.seed
    fit_level: bool = False

    @classmethod
    def from_config(cls, config: IdentifyConfig, **changes: Any) -> IdentifySettings:
        """From the rig configuration, with ``changes`` (``None`` values ignored)."""
        base: dict[str, Any] = {
            "level_rms_m": config.level_rms_m, "band_hz": tuple(config.band_hz),
            "duration_s": config.duration_s, "spectrum": config.spectrum,
            "signal": config.signal, "segment_s": config.segment_s,
            "estimator": config.estimator, "seed": config.seed,
        }  # fmt: skip
        base.update({k: v for k, v in changes.items() if v is not None})
        return cls(**base)

    def to_dict(self) -> dict[str, Any]:
        return {
            "level_rms_m": self.level_rms_m, "band_hz": list(self.band_hz),
            "duration_s": self.duration_s, "spectrum": self.spectrum, "signal": self.signal,
            "segment_s": self.segment_s, "estimator": self.estimator, "seed": self.seed,
            "fit_level": self.fit_level,
        }  # fmt: skip


@dataclass(frozen=True)
class Identification:
    """Outcome of :func:`identify_rig`.

    Attributes
    ----------
    frf : FrequencyResponse
        Every measured channel x every drive channel.
    excitation : TimeHistory
        The drive played (m), the input of the FRF.
    response : TimeHistory
        Every measured channel, aligned to the excitation's sample 0.
    settings : dict
        :meth:`IdentifySettings.to_dict` plus the level actually used.
    notices : list of str
        What the operator should know (a level scaled down to fit).
    clock : str
        The clock the excitation was played on (``"virtual"``, ``"realtime"``
        or ``"hardware"``, see :class:`rigctl.runtime.play.PlayResult`).
    """

    frf: FrequencyResponse
    excitation: TimeHistory
    response: TimeHistory
    settings: dict[str, Any]
    notices: list[str] = field(default_factory=list)
    clock: str = ""


def _generate(rig: RigConfig, s: IdentifySettings, level: float) -> Excitation:
    return generate_excitation(
        rig.drive_channels, sample_rate_hz=rig.sample_rate_hz, duration_s=s.duration_s,
        rms_m=level, band_hz=s.band_hz, spectrum=s.spectrum, signal=s.signal,  # type: ignore[arg-type]
        frame_s=s.segment_s, seed=s.seed,
    )  # fmt: skip


def _headroom(ex: Excitation, rig: RigConfig) -> float:
    """The factor on the level at which the first actuator limit is reached."""
    peaks = predict_excitation_peaks(ex)
    ratios = []
    for a in rig.actuators:
        p = peaks[a.drive_channel]
        stroke = float(np.max(np.abs(ex.drive[a.drive_channel] - a.home_m)))
        for value, limit in (
            (stroke, a.stroke_m),
            (p.velocity_m_s, a.velocity_m_s),
            (p.acceleration_m_s2, a.acceleration_m_s2),
        ):
            if value > 0:
                ratios.append(limit / value)
    return min(ratios)


def plan_excitation(rig: RigConfig, settings: IdentifySettings) -> tuple[Excitation, list[str]]:
    """The excitation to play, checked against the actuator limits.

    Returns
    -------
    excitation : Excitation
    notices : list of str
        A sentence when the level was scaled down to fit.

    Raises
    ------
    DriveLimitError
        The level exceeds a limit and ``fit_level`` is false (the message
        names the channel, the quantity and the level that would fit).
    InputError
        For a segment longer than the excitation or other bad settings.
    """
    s = settings
    if not (math.isfinite(s.segment_s) and s.segment_s > 0):
        raise InputError(f"segment_s must be > 0 s, got {s.segment_s!r}")
    if s.segment_s > s.duration_s / 2:
        raise InputError(
            f"the FRF segment ({s.segment_s:g} s) must be at most half the excitation "
            f"({s.duration_s:g} s) so that segments can be averaged; lengthen --duration"
        )
    ex = _generate(rig, s, s.level_rms_m)
    notices: list[str] = []
    try:
        check_excitation_limits(ex, rig.actuators)
    except DriveLimitError as exc:
        if not s.fit_level:
            raise
        # Same seed, so the shape is the same and the peaks scale with the level.
        level = s.level_rms_m * FIT_MARGIN * _headroom(ex, rig)
        ex = _generate(rig, s, level)
        check_excitation_limits(ex, rig.actuators)
        notices.append(
            f"identification level {1e3 * s.level_rms_m:.3g} mm RMS would exceed a limit "
            f"({exc.channel}: {exc}); scaled down to {1e3 * level:.3g} mm RMS "
            f"({FIT_MARGIN:.0%} of the tightest limit)"
        )
    return ex, notices


def identify_rig(
    rig: RigConfig,
    settings: IdentifySettings | None = None,
    *,
    driver: RigDriver | None = None,
    outputs: list[str] | None = None,
    progress: BlockConsumer | None = None,
    consumers: tuple = (),
    handle_signals: bool = True,
    supervisor: Any = None,
    clock: Any = None,
    runner: Any = None,
) -> Identification:
    """Play an identification excitation and estimate the FRF.

    Parameters
    ----------
    rig : RigConfig
    settings : IdentifySettings, optional
        Default: from ``rig.iteration.identify``.
    driver : RigDriver, optional
        A configured driver to reuse (left INACTIVE), else one is made.
    outputs : list of str, optional
        Response channels (default every measured channel).
    progress, consumers, handle_signals, supervisor, clock, runner
        Passed to :func:`rigctl.runtime.play.play_drive` (``clock``: see
        :func:`rigctl.runtime.loop.clock_for`).

    Raises
    ------
    CapabilityError
        The driver cannot run on the requested clock (nothing moved).
    DriveLimitError
        Refused before anything moved (see :func:`plan_excitation`).
    SafetyError
        The rig tripped or was aborted during the excitation.
    """
    from rigctl.runtime.play import play_drive

    s = settings or IdentifySettings.from_config(rig.iteration.identify)
    ex, notices = plan_excitation(rig, s)
    logger.info("identification settings: %s", s.to_dict())
    for n in notices:
        logger.warning("identification: %s", n)
    result = play_drive(
        rig, ex.drive, driver=driver, progress=progress, consumers=consumers,
        handle_signals=handle_signals, supervisor=supervisor, clock=clock, runner=runner,
        metadata={"command": "rigctl identify"},
    )  # fmt: skip
    if result.tripped:
        trip = result.trip
        raise SafetyError(
            f"identification stopped: {trip.kind if trip else 'trip'} at t = "
            f"{trip.time_s if trip else float('nan'):.3f} s ({trip.reason if trip else ''}"
            f"{' on ' + trip.channel if trip and trip.channel else ''}); no FRF estimated"
        )
    names = list(outputs or result.response.names)
    response = result.response.select(names)
    if not np.all(np.isfinite(response.samples)):
        bad = [n for n in names if not np.all(np.isfinite(response[n]))]
        raise SafetyError(f"identification response has missing samples on {bad}; no FRF")
    fs = rig.sample_rate_hz
    if s.signal == "periodic-random":
        kw = ex.frf_settings()
    else:
        kw = ex.frf_settings(round(s.segment_s * fs))
    frf = estimate_frf(ex.drive, response, estimator=s.estimator, **kw)  # type: ignore[arg-type]
    used = {**s.to_dict(), "level_used_rms_m": float(ex.rms_m[0]), "rig": rig.name,
            "sample_rate_hz": float(fs)}  # fmt: skip
    frf = FrequencyResponse(
        frf.freq_hz, frf.H, frf.coherence, frf.input_names, frf.output_names, frf.estimator,
        {**frf.settings, "identification": used}, frf.n_averages,
        frf.ordinary_coherence, frf.partial_coherence,
    )  # fmt: skip
    band = (frf.freq_hz >= s.band_hz[0]) & (frf.freq_hz <= s.band_hz[1])
    logger.info(
        "FRF %d responses x %d drives, %d lines, %d averages (%s); coherence min in band: %s",
        len(frf.output_names), len(frf.input_names), frf.n_frequencies, frf.n_averages,
        frf.estimator,
        ", ".join(
            f"{n} {float(np.min(frf.coherence[i, band])):.3f}"
            for i, n in enumerate(frf.output_names)
        ),
    )  # fmt: skip
    return Identification(frf, ex.drive, response, used, notices, clock=result.clock)


def _frf_record(frf: FrequencyResponse) -> dict[str, Any]:
    """The ``/frf`` record: everything but the arrays, which go to :data:`FRF_ARRAYS_TOPIC`."""
    return {
        "input_names": list(frf.input_names), "output_names": list(frf.output_names),
        "estimator": frf.estimator, "settings": dict(frf.settings),
        "n_averages": int(frf.n_averages), "arrays": FRF_ARRAYS_TOPIC,
    }  # fmt: skip


def _frf_arrays(frf: FrequencyResponse) -> dict[str, np.ndarray]:
    """The arrays of an FRF; complex ``H`` as a trailing ``[re, im]`` axis,
    which is exactly the memory of a complex128 array."""
    H = np.ascontiguousarray(frf.H, dtype=np.complex128)
    out = {
        "freq_hz": frf.freq_hz,
        "H": H.view(np.float64).reshape(*H.shape, 2),
        "coherence": frf.coherence,
    }
    for name in ("ordinary_coherence", "partial_coherence"):
        val = getattr(frf, name)
        if val is not None:
            out[name] = val
    return out


def save_identification(path: str | Path, ident: Identification) -> Path:
    """Write the FRF, settings, excitation and response to one MCAP file.

    The file is written to a temporary name, flushed to disk and renamed, so
    a crash never leaves a half-written FRF under the final name.
    """
    from rigctl.io.mcap import write_mcap
    from rigctl.iteration.session import atomic_path

    with atomic_path(path) as tmp:
        write_mcap(
            tmp,
            {EXCITATION_TOPIC: ident.excitation, RESPONSE_TOPIC: ident.response},
            records={FRF_TOPIC: [_frf_record(ident.frf)],
                     SETTINGS_TOPIC: [{**ident.settings, "notices": list(ident.notices)}]},
            arrays={FRF_ARRAYS_TOPIC: _frf_arrays(ident.frf)},
            metadata={"created_by": "rigctl identify", "kind": "frf"},
        )  # fmt: skip
    return Path(path)


def _frf_from_arrays(p: Path, record: dict[str, Any]) -> FrequencyResponse:
    from rigctl.io.mcap import list_topics, read_arrays

    topic = record.get("arrays")
    if not isinstance(topic, str) or topic not in list_topics(p):
        raise FormatError(p, f"{FRF_TOPIC} names array topic {topic!r}, which the file lacks")
    arrays = read_arrays(p, topic)
    missing = {"freq_hz", "H", "coherence"} - set(arrays)
    if missing:
        raise FormatError(p, f"{topic} lacks the arrays {sorted(missing)}")
    h = arrays["H"]
    if h.ndim != 4 or h.shape[-1] != 2:
        raise FormatError(p, f"{topic}: H must have shape (outputs, inputs, n_f, 2), got {h.shape}")
    unknown = set(record) - {"input_names", "output_names", "estimator", "settings",
                             "n_averages", "arrays"}  # fmt: skip
    if unknown:
        raise FormatError(p, f"{FRF_TOPIC} record has unknown keys {sorted(unknown)}")
    try:
        return FrequencyResponse(
            freq_hz=arrays["freq_hz"], H=np.ascontiguousarray(h).view(np.complex128)[..., 0],
            coherence=arrays["coherence"], input_names=tuple(record["input_names"]),
            output_names=tuple(record["output_names"]),
            estimator=str(record.get("estimator", "H1")),
            settings=dict(record.get("settings") or {}),
            n_averages=int(record.get("n_averages", 0)),
            ordinary_coherence=arrays.get("ordinary_coherence"),
            partial_coherence=arrays.get("partial_coherence"),
        )  # fmt: skip
    except KeyError as exc:
        raise FormatError(p, f"{FRF_TOPIC} record is missing {exc}") from None


def load_frf(path: str | Path) -> FrequencyResponse:
    """Read the FRF of a file written by :func:`save_identification` (either
    format: arrays on :data:`FRF_ARRAYS_TOPIC`, or as JSON lists in the
    ``/frf`` record as the first format had them).

    Raises
    ------
    FormatError
        When the file is not MCAP, holds no ``/frf`` record, or its arrays are
        missing or inconsistent.
    """
    from rigctl.io.mcap import list_topics, read_records

    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such FRF file")
    if FRF_TOPIC not in list_topics(p):
        raise FormatError(p, f"no {FRF_TOPIC} topic: not an FRF file from `rigctl identify`")
    records = read_records(p, FRF_TOPIC)
    if len(records) != 1:
        raise FormatError(p, f"{FRF_TOPIC} must hold one record, found {len(records)}")
    try:
        if "H" in records[0]:  # the first format
            return FrequencyResponse.from_dict(records[0])
        return _frf_from_arrays(p, records[0])
    except InputError as exc:
        raise FormatError(p, f"{FRF_TOPIC}: {exc}") from None
