"""Band-limited random drives for system identification, and their limit check.

Step 1 of drive-file iteration (``docs/iteration.md``): all drives play mutually
uncorrelated noise at once while the responses are recorded, and the MIMO
FRF ``H(f)`` is estimated from the pair (:mod:`rigctl.dsp.frf`).

Two signals:

``"random"``
    Gaussian noise (seeded), shaped in the frequency domain to a white or
    pink spectrum over the band. Estimate the FRF with a tapered window
    (Hann) and overlapping segments.
``"periodic-random"``
    A random-phase multisine of one frame (``frame_s``; the FRF resolution is
    ``1 / frame_s``) repeated ``periods_per_block`` times, then a new set of
    random phases (a new *block*), and so on. The first ``settle_periods`` of
    each block are for the specimen's transient to die out (the first half
    period carries a smooth cross-fade from the previous block, so the drive
    never steps); the other
    periods are exactly periodic, so an FRF from them with a rectangular
    window has no leakage. :attr:`Excitation.segment_starts` lists them. The
    blocks are needed because one repeated multisine gives a rank-one input
    cross-spectrum per line: a MIMO estimate needs at least as many blocks
    as drives, and many more for averaging.

Both start and end at zero through raised-cosine tapers (the loop's safety
layer ramps too). :func:`check_excitation_limits` refuses, before anything
moves, a level that would exceed an actuator's stroke, velocity or
acceleration limit, and says what level would fit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from rigctl.dsp.bands import band_weight, check_band
from rigctl.errors import DriveLimitError, InputError
from rigctl.signals import Channel, TimeHistory

__all__ = [
    "Excitation",
    "ExcitationPeaks",
    "check_excitation_limits",
    "generate_excitation",
    "predict_excitation_peaks",
]

SIGNALS = ("random", "periodic-random")
SPECTRA = ("white", "pink")


@dataclass(frozen=True)
class Excitation:
    """An identification drive and how it was made.

    Attributes
    ----------
    drive : TimeHistory
        The drive, one channel per actuator (m), shape ``(n_samples, n_drives)``.
    signal : {"random", "periodic-random"}
    spectrum : {"white", "pink"}
    band_hz : (float, float)
        Flat part of the spectrum (Hz).
    rms_m : tuple of float
        RMS level per channel (m) over the untapered part.
    seed : int
    frame_length : int or None
        Samples per period (periodic-random), else None.
    segment_starts : numpy.ndarray or None
        First sample of each steady, exactly periodic period (periodic-random),
        for :func:`rigctl.dsp.frf.estimate_frf` with ``window="boxcar"``.
    taper_samples : int
        Length of the fade-in and of the fade-out (samples).
    settings : dict
        Everything needed to make the drive again (also in the drive's
        metadata), JSON-compatible.
    """

    drive: TimeHistory
    signal: str
    spectrum: str
    band_hz: tuple[float, float]
    rms_m: tuple[float, ...]
    seed: int
    frame_length: int | None = None
    segment_starts: np.ndarray | None = None
    taper_samples: int = 0
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def sample_rate_hz(self) -> float:
        """Sample rate of the drive (Hz)."""
        return self.drive.sample_rate

    @property
    def channel_names(self) -> tuple[str, ...]:
        return self.drive.names

    def frf_settings(self, segment_length: int | None = None) -> dict[str, Any]:
        """Keyword arguments for :func:`rigctl.dsp.frf.estimate_frf` that suit
        this signal.

        Parameters
        ----------
        segment_length : int, optional
            For ``"random"``: samples per segment (default: the ``segment_s``
            setting, else 8 s). Ignored for periodic-random (one period).
        """
        if self.signal == "periodic-random":
            return {
                "segment_length": self.frame_length,
                "window": "boxcar",
                "segment_starts": self.segment_starts,
            }
        n = segment_length or round(self.settings.get("segment_s", 8.0) * self.sample_rate_hz)
        return {"segment_length": n, "window": "hann", "overlap": 0.5}


def _amplitude_shape(freq_hz: np.ndarray, band_hz, spectrum: str, edge_octaves: float):
    """Amplitude (not power) spectrum shape: white flat, pink PSD ~ 1/f."""
    w = band_weight(freq_hz, band_hz, edge_octaves=edge_octaves)
    if spectrum == "pink":
        with np.errstate(divide="ignore"):
            shape = np.where(freq_hz > 0, 1.0 / np.sqrt(np.maximum(freq_hz, 1e-300)), 0.0)
        w = w * shape * np.sqrt(band_hz[0])
    return w


def _taper(n: int, n_taper: int) -> np.ndarray:
    """Raised-cosine fade-in and fade-out; exactly 0 at the first and last sample."""
    env = np.ones(n)
    if n_taper > 0:
        ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(n_taper) / n_taper)
        env[:n_taper] = ramp
        env[n - n_taper :] = ramp[::-1]
        env[-1] = 0.0
    return env


def _per_channel(value: float | Sequence[float], n_ch: int, what: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.size == 1:
        arr = np.full(n_ch, float(arr[0]))
    if arr.shape != (n_ch,):
        raise InputError(f"{what} must be one number or one per channel ({n_ch}), got {value!r}")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise InputError(f"{what} must be finite and > 0, got {value!r}")
    return arr


def generate_excitation(
    channels: Sequence[str | Channel],
    *,
    sample_rate_hz: float,
    duration_s: float,
    rms_m: float | Sequence[float],
    band_hz: Sequence[float] = (0.5, 40.0),
    spectrum: Literal["white", "pink"] = "pink",
    signal: Literal["random", "periodic-random"] = "random",
    frame_s: float = 8.0,
    periods_per_block: int = 3,
    settle_periods: int = 1,
    taper_s: float = 1.0,
    edge_octaves: float = 0.25,
    seed: int = 0,
) -> Excitation:
    """Make mutually uncorrelated band-limited noise for every drive.

    Parameters
    ----------
    channels : sequence of str or Channel
        Drive channels, e.g. ``["middle_drive", "rear_drive"]``; strings
        become setpoint channels in metres.
    sample_rate_hz : float
        Sample rate (Hz).
    duration_s : float
        Length (s). Periodic-random is cut to whole blocks.
    rms_m : float or sequence of float
        RMS displacement per channel (m), before the tapers.
    band_hz : (float, float), optional
        Flat part of the spectrum (Hz); the edges roll off smoothly over
        ``edge_octaves`` outside it (see :mod:`rigctl.dsp.bands`).
    spectrum : {"white", "pink"}, optional
        Flat displacement PSD, or PSD proportional to 1/f (more stroke at low
        frequency, less velocity and acceleration at high frequency).
    signal : {"random", "periodic-random"}, optional
        See the module docstring.
    frame_s : float, optional
        Period of the multisine (s), periodic-random only. Default 8 s.
    periods_per_block : int, optional
        Periods per random-phase block. Default 3.
    settle_periods : int, optional
        Leading periods of each block left out of the FRF (>= 1, <
        ``periods_per_block``): the cross-fade from the previous block takes
        the first half of the first one, the specimen's transient decays in
        the rest. Default 1.
    taper_s : float, optional
        Fade-in and fade-out (s). Default 1 s.
    edge_octaves : float, optional
        Band-edge roll-off width (octaves). Default 0.25.
    seed : int, optional
        Seed of the random generator: the same seed gives the same drive.

    Returns
    -------
    Excitation

    Raises
    ------
    InputError
        For a bad rate, duration, level, band, spectrum or signal name, or a
        periodic-random duration too short for one block per drive.
    """
    names = [c if isinstance(c, Channel) else Channel(str(c), "m", "setpoint") for c in channels]
    n_ch = len(names)
    if n_ch == 0:
        raise InputError("excitation needs at least one drive channel")
    fs = float(sample_rate_hz)
    if not np.isfinite(fs) or fs <= 0:
        raise InputError(f"sample_rate_hz must be > 0, got {sample_rate_hz!r}")
    if not np.isfinite(duration_s) or duration_s <= 0:
        raise InputError(f"duration_s must be > 0, got {duration_s!r}")
    if signal not in SIGNALS:
        raise InputError(f"signal must be one of {SIGNALS}, got {signal!r}")
    if spectrum not in SPECTRA:
        raise InputError(f"spectrum must be one of {SPECTRA}, got {spectrum!r}")
    rms = _per_channel(rms_m, n_ch, "rms_m")
    band = check_band(band_hz, nyquist_hz=fs / 2 / 2.0**edge_octaves)
    if taper_s < 0:
        raise InputError(f"taper_s must be >= 0, got {taper_s!r}")
    n_taper = round(taper_s * fs)
    rng = np.random.default_rng(seed)
    settings = {
        "signal": signal, "spectrum": spectrum, "band_hz": list(band),
        "rms_m": rms.tolist(), "seed": int(seed), "taper_s": float(taper_s),
        "edge_octaves": float(edge_octaves),
    }  # fmt: skip

    if signal == "random":
        n = round(duration_s * fs)
        if n < 2 * n_taper + 2:
            raise InputError(
                f"duration_s {duration_s:g} s is too short for two tapers of {taper_s:g} s"
            )
        shape = _amplitude_shape(np.fft.rfftfreq(n, 1 / fs), band, spectrum, edge_octaves)
        spec = np.fft.rfft(rng.standard_normal((n, n_ch)), axis=0)
        spec *= shape[:, None]
        x = np.fft.irfft(spec, n=n, axis=0)
        x *= rms / np.sqrt(np.mean(x**2, axis=0))
        x *= _taper(n, n_taper)[:, None]
        frame_length, starts = None, None
    else:
        frame_length = round(frame_s * fs)
        if not 1 <= settle_periods < periods_per_block:
            raise InputError(
                f"need 1 <= settle_periods < periods_per_block, got {settle_periods} and "
                f"{periods_per_block}"
            )
        block = frame_length * periods_per_block
        n_blocks = int(duration_s * fs // block)
        if n_blocks < max(n_ch, 1) or frame_length < 4:
            raise InputError(
                f"periodic-random with {n_ch} drives needs at least {n_ch} blocks of "
                f"{periods_per_block} x {frame_s:g} s; duration_s {duration_s:g} s holds {n_blocks}"
            )
        f_k = np.fft.rfftfreq(frame_length, 1 / fs)
        amp = _amplitude_shape(f_k, band, spectrum, edge_octaves)
        phases = rng.uniform(0.0, 2 * np.pi, size=(n_blocks, f_k.size, n_ch))
        frames = np.fft.irfft(amp[None, :, None] * np.exp(1j * phases), n=frame_length, axis=1)
        frames *= rms / np.sqrt(np.mean(frames**2, axis=1, keepdims=True))
        x = np.tile(frames, (1, periods_per_block, 1)).reshape(n_blocks * block, n_ch)
        # Cross-fade from the previous (still periodic) frame over the first
        # half of the settling time: no step in displacement or velocity, and
        # the transient it starts has the rest of the settling time to decay.
        n_fade = frame_length // 2
        fade = (0.5 - 0.5 * np.cos(np.pi * np.arange(n_fade) / n_fade))[:, None]
        for b in range(1, n_blocks):
            s = b * block
            x[s : s + n_fade] = (1 - fade) * frames[b - 1][:n_fade] + fade * frames[b][:n_fade]
        n = x.shape[0]
        x *= _taper(n, n_taper)[:, None]
        starts = np.array(
            [
                (b * periods_per_block + p) * frame_length
                for b in range(n_blocks)
                for p in range(settle_periods, periods_per_block)
                if (b * periods_per_block + p) * frame_length >= n_taper
                and (b * periods_per_block + p + 1) * frame_length <= n - n_taper
            ],
            dtype=np.int64,
        )
        settings.update(
            frame_s=frame_length / fs, periods_per_block=periods_per_block,
            settle_periods=settle_periods, n_blocks=n_blocks,
        )  # fmt: skip
    drive = TimeHistory(fs, names, x, {"source": f"rigctl excitation ({signal})", **settings})
    return Excitation(
        drive=drive, signal=signal, spectrum=spectrum, band_hz=band, rms_m=tuple(rms.tolist()),
        seed=int(seed), frame_length=frame_length, segment_starts=starts,
        taper_samples=n_taper, settings=settings,
    )  # fmt: skip


@dataclass(frozen=True)
class ExcitationPeaks:
    """Peak |displacement|, |velocity| and |acceleration| of one drive channel.

    Velocity and acceleration are sample differences (what the rig's loop
    sees between consecutive setpoints), in m/s and m/s^2; the ``*_time_s``
    fields say where each peak happens (s from the first sample).
    """

    channel: str
    displacement_m: float
    velocity_m_s: float
    acceleration_m_s2: float
    displacement_time_s: float
    velocity_time_s: float
    acceleration_time_s: float


def _as_drive(excitation: Excitation | TimeHistory) -> TimeHistory:
    if isinstance(excitation, Excitation):
        return excitation.drive
    if isinstance(excitation, TimeHistory):
        return excitation
    raise InputError(f"expected an Excitation or a TimeHistory, got {type(excitation).__name__}")


def predict_excitation_peaks(excitation: Excitation | TimeHistory) -> dict[str, ExcitationPeaks]:
    """Peak displacement, velocity and acceleration per channel of a drive.

    Parameters
    ----------
    excitation : Excitation or TimeHistory
        The drive (m).

    Returns
    -------
    dict of str to ExcitationPeaks
        Keyed by channel name.
    """
    th = _as_drive(excitation)
    x, fs = th.samples, th.sample_rate
    if th.n_samples < 3:
        raise InputError(f"a drive needs at least 3 samples for its peaks, got {th.n_samples}")
    v = np.diff(x, axis=0) * fs
    a = np.diff(x, n=2, axis=0) * fs**2
    out: dict[str, ExcitationPeaks] = {}
    for j, name in enumerate(th.names):
        ix, iv, ia = (int(np.argmax(np.abs(s[:, j]))) for s in (x, v, a))
        out[name] = ExcitationPeaks(
            channel=name,
            displacement_m=float(abs(x[ix, j])),
            velocity_m_s=float(abs(v[iv, j])),
            acceleration_m_s2=float(abs(a[ia, j])),
            displacement_time_s=ix / fs,
            velocity_time_s=(iv + 0.5) / fs,
            acceleration_time_s=(ia + 1) / fs,
        )
    return out


def check_excitation_limits(
    excitation: Excitation | TimeHistory,
    actuators: Sequence[Any] | Mapping[str, Any],
    *,
    margin: float = 1.0,
) -> dict[str, float]:
    """Refuse a drive that would exceed an actuator limit, before any motion.

    Parameters
    ----------
    excitation : Excitation or TimeHistory
        The drive; its channel names are the actuators' ``drive_channel``.
    actuators : sequence of ActuatorConfig, or a RigConfig
        Limits: ``stroke_m`` about ``home_m`` (the drive is taken as the
        setpoint), ``velocity_m_s``, ``acceleration_m_s2``.
    margin : float, optional
        Fraction of each limit the drive may use, in (0, 1]. Default 1.

    Returns
    -------
    dict of str to float
        Per channel, the factor the level could be multiplied by before the
        first limit (times ``margin``) is reached (>= 1 when it fits).

    Raises
    ------
    DriveLimitError
        Naming the channel, the quantity, the value, the limit, the time, and
        the largest RMS level that would fit; also for a channel that drives
        no actuator.
    """
    if not 0 < margin <= 1:
        raise InputError(f"margin must be in (0, 1], got {margin!r}")
    th = _as_drive(excitation)
    if hasattr(actuators, "actuators"):  # a whole RigConfig
        actuators = actuators.actuators
    acts = list(actuators.values()) if isinstance(actuators, Mapping) else list(actuators)
    by_channel = {a.drive_channel: a for a in acts}
    peaks = predict_excitation_peaks(th)
    rms = np.sqrt(np.mean(th.samples**2, axis=0))
    headroom: dict[str, float] = {}
    for j, (name, p) in enumerate(peaks.items()):
        act = by_channel.get(name)
        if act is None:
            raise DriveLimitError(
                f"drive channel {name!r} drives no actuator; the rig's actuators take "
                f"{sorted(by_channel)}",
                channel=name,
            )
        stroke_use = float(np.max(np.abs(th.samples[:, j] - act.home_m)))
        checks = (
            ("displacement about home", stroke_use, act.stroke_m, "m", p.displacement_time_s),
            ("velocity", p.velocity_m_s, act.velocity_m_s, "m/s", p.velocity_time_s),
            ("acceleration", p.acceleration_m_s2, act.acceleration_m_s2, "m/s^2",
             p.acceleration_time_s),
        )  # fmt: skip
        ratios = [margin * lim / val if val > 0 else np.inf for _, val, lim, _, _ in checks]
        headroom[name] = float(min(ratios))
        for (what, value, limit, unit, t), ratio in zip(checks, ratios, strict=True):
            if ratio < 1:
                raise DriveLimitError(
                    f"drive channel {name!r} (actuator {act.name!r}): peak {what} "
                    f"{value:.4g} {unit} at t = {t:.3f} s exceeds {margin:g} x the limit "
                    f"{limit:.4g} {unit}; an RMS level of at most {rms[j] * headroom[name]:.4g} m "
                    f"(now {rms[j]:.4g} m) would fit every limit",
                    channel=name,
                    time_s=t,
                    value=value,
                    limit=limit,
                )
    return headroom
