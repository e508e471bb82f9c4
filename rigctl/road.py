"""Road profiles, and the targets and drives the rig needs to reproduce them.

A *profile* is a :class:`~rigctl.signals.TimeHistory` on a distance axis:
``sample_rate`` in samples per metre, ``start_time`` the distance of the
first sample (m), ``metadata["axis"] == "distance"``, channels of kind
``road`` in m (what :func:`rigctl.io.read_time_history` returns for ERD and
distance-based CSV files, and what :func:`make_profile` builds).

The chain of the paper ("Calculating laboratory excitations from pavement
profiles") is:

1. :func:`remove_parabola`: a profilometer's double integration leaves a
   parabola; the paper subtracts a 2nd-order regression fit. Optionally
   :func:`band_pass` keeps a band of wavelengths.
2. :func:`profile_to_time`: distance to time at a constant speed,
   interpolated onto the rig's sample rate (the paper: 0.0496465 m spacing
   to 100 Hz).
3. :func:`target_from_road`: the on-road suspension deflections ``X_2, X_3``
   (the targets, EQs 15-17) and the EQ 24 shaker drives ``Y_F, Z_F``
   (the model's ``shaker_transfer(match="x2x3")``) from the front-wheel
   road input, filtered without wrap-around
   (:func:`rigctl.dsp.filtering.apply_frequency_response`).

:func:`wheel_inputs` gives the three axles' road inputs with the wheelbase
delays ``(alpha+beta) L / v`` and ``(alpha+gamma) L / v``, for on-road
simulation. :func:`iso8608_profile` synthesises ISO 8608 roads of classes
A to H (:data:`ISO8608_CLASSES`, :func:`iso8608_rms`).

Lead-in and lead-out (so that a drive never commands a step): the road
input is faded in and out over ``taper_s`` seconds of travel (raised
cosine), framed by ``settle_s`` seconds of level road at each end, by
default long enough for the body modes to decay to 0.1 % after the rear
wheel leaves the profile; finally the targets and drives are faded to zero
over the outer ``fade_s`` seconds, where they are already at that level. The
drive file therefore starts and ends at exactly zero with zero slope.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from scipy import ndimage

from rigctl.dsp.filtering import apply_frequency_response, fade_ends
from rigctl.errors import InputError, ModelError, SignalError
from rigctl.signals import Channel, TimeHistory

__all__ = [
    "ISO8608_BAND",
    "ISO8608_CLASSES",
    "N0_CYCLES_PER_M",
    "band_pass",
    "iso8608_gd",
    "iso8608_profile",
    "iso8608_rms",
    "make_profile",
    "profile_to_time",
    "remove_parabola",
    "settling_time",
    "target_from_road",
    "wheel_inputs",
]

#: Reference spatial frequency of ISO 8608 (cycles/m).
N0_CYCLES_PER_M = 0.1
#: Geometric-mean displacement PSD ``Gd(n0)`` (m^3) of each ISO 8608 class:
#: 16e-6 m^3 for A, times 4 per class.
ISO8608_CLASSES = {c: 16e-6 * 4.0**k for k, c in enumerate("ABCDEFGH")}
#: Spatial-frequency band of ISO 8608 (cycles/m): wavelengths 90.9 m to 0.353 m.
#: Over it a class C road has an RMS of 15.2 mm; the often quoted "about
#: 16 mm" is the band 0.01-10 cycles/m (wavelengths up to 100 m).
ISO8608_BAND = (0.011, 2.83)


# --------------------------------------------------------------------------- profiles


def make_profile(
    elevation_m: Any,
    spacing_m: float,
    *,
    names: Sequence[str] = ("elevation",),
    start_m: float = 0.0,
    metadata: dict[str, Any] | None = None,
) -> TimeHistory:
    """Build a profile (a distance-axis time history) from elevations.

    Parameters
    ----------
    elevation_m : array_like, shape (n,) or (n, n_tracks)
        Road elevation (m), one column per wheel track.
    spacing_m : float
        Distance between samples (m), > 0.
    names : sequence of str
        Channel names, one per track.
    start_m : float
        Distance of the first sample (m).
    metadata : dict, optional
        Extra metadata; ``axis``, ``x_unit`` and ``spacing_m`` are set here.
    """
    spacing = _positive("spacing_m", spacing_m, "m")
    meta = dict(metadata or {})
    meta.update(axis="distance", x_unit="m", spacing_m=spacing)
    chans = [Channel(n, "m", "road", "road elevation") for n in names]
    return TimeHistory(1.0 / spacing, chans, elevation_m, meta, start_time=start_m)


def _positive(name: str, value: Any, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number ({unit}), got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise InputError(f"{name} must be finite and > 0 {unit}, got {value!r}")
    return v


def _check_profile(profile: Any) -> TimeHistory:
    if not isinstance(profile, TimeHistory):
        raise SignalError(f"profile must be a TimeHistory, got {type(profile).__name__}")
    axis = profile.metadata.get("axis")
    if axis != "distance":
        raise SignalError(
            f"profile must be on a distance axis (metadata axis='distance', sample_rate in "
            f"samples per metre), got axis={axis!r}"
        )
    if profile.n_samples < 2:
        raise SignalError(
            f"profile is empty or too short: {profile.n_samples} sample(s), need >= 2"
        )
    return profile


def remove_parabola(profile: TimeHistory) -> TimeHistory:
    """Subtract the least-squares 2nd-order polynomial in distance from each
    track (the paper's removal of the profilometer's parabola).

    The fitted coefficients (m, m/m, m/m^2 about the profile's mid-point)
    are stored in ``metadata["parabola"]`` per channel.
    """
    p = _check_profile(profile)
    s = p.time
    mid, half = 0.5 * (s[0] + s[-1]), 0.5 * (s[-1] - s[0])
    u = (s - mid) / half  # on [-1, 1] for a well-conditioned fit
    coef = np.polynomial.polynomial.polyfit(u, p.samples, 2)  # (3, n_channels)
    fitted = np.polynomial.polynomial.polyval(u, coef).T
    scale = np.array([1.0, 1.0 / half, 1.0 / half**2])[:, None]
    meta = dict(p.metadata, detrend="parabola")
    meta["parabola"] = {
        c: (coef[:, i : i + 1] * scale).ravel().tolist() for i, c in enumerate(p.names)
    }
    return p.replace(samples=p.samples - fitted, metadata=meta)


def band_pass(
    profile: TimeHistory,
    wavelength_m: tuple[float | None, float | None],
    *,
    order: int = 4,
) -> TimeHistory:
    """Keep a band of wavelengths, zero phase (features stay in place).

    Parameters
    ----------
    profile : TimeHistory
        A profile (distance axis).
    wavelength_m : (shortest, longest)
        Wavelength limits (m); either may be None (no limit on that side).
    order : int
        Order of each Butterworth edge; the response is the squared
        magnitude (zero phase, -6 dB at the limits).
    """
    p = _check_profile(profile)
    short, long = wavelength_m
    if short is not None:
        short = _positive("shortest wavelength", short, "m")
        if short < 2.0 / p.sample_rate:
            raise InputError(
                f"shortest wavelength {short:g} m is below twice the profile spacing "
                f"({2.0 / p.sample_rate:g} m)"
            )
    if long is not None:
        long = _positive("longest wavelength", long, "m")
    if short is not None and long is not None and not short < long:
        raise InputError(f"wavelength band must be (shortest, longest), got ({short}, {long})")
    response = _butterworth_band(
        None if long is None else 1.0 / long, None if short is None else 1.0 / short, order
    )
    y = apply_frequency_response(p.samples, p.sample_rate, _per_channel(response, p.n_channels))
    return p.replace(samples=y, metadata=dict(p.metadata, wavelength_band_m=[short, long]))


def _butterworth_band(low: float | None, high: float | None, order: int):
    """Squared Butterworth magnitude with edges at ``low``/``high`` (same unit as f)."""

    def response(f: np.ndarray) -> np.ndarray:
        g = np.ones_like(f)
        if low is not None:
            g *= f ** (2 * order) / (f ** (2 * order) + low ** (2 * order))
        if high is not None:
            g /= 1.0 + (f / high) ** (2 * order)
        return g

    return response


def _per_channel(response, n: int):
    """A scalar response applied to each of ``n`` channels independently."""
    eye = np.eye(n)[:, :, None]
    return lambda f: eye * response(f)[None, None, :]


def _resample_to(p: TimeHistory, distances: np.ndarray, spacing_out: float) -> np.ndarray:
    """Cubic-spline values of each track at ``distances`` (m), held constant
    beyond the ends, low-passed first when the new spacing is coarser."""
    samples = p.samples
    spacing_in = 1.0 / p.sample_rate
    if spacing_out > spacing_in:
        # anti-aliasing: cut at 0.8 of the new Nyquist wavenumber
        cut = 0.8 / (2.0 * spacing_out)
        samples = apply_frequency_response(
            samples, p.sample_rate, _per_channel(_butterworth_band(None, cut, 8), p.n_channels)
        )
    index = (distances - p.start_time) * p.sample_rate
    return np.column_stack(
        [
            ndimage.map_coordinates(samples[:, i], [index], order=3, mode="nearest")
            for i in range(p.n_channels)
        ]
    )


def profile_to_time(profile: TimeHistory, speed_m_s: float, sample_rate_hz: float) -> TimeHistory:
    """Travel along a profile at constant speed, sampled at the rig's rate.

    Parameters
    ----------
    profile : TimeHistory
        A profile (distance axis).
    speed_m_s : float
        Vehicle speed (m/s), > 0.
    sample_rate_hz : float
        Output sample rate (Hz), > 0.

    Returns
    -------
    TimeHistory
        The elevation under a point moving at ``speed_m_s``, starting at the
        profile's first sample (time 0) and ending at or before its last,
        ``metadata["axis"] == "time"``. Cubic-spline interpolation; when the
        new distance step ``speed / rate`` is coarser than the profile's
        spacing the profile is low-passed first (anti-aliasing).
    """
    p = _check_profile(profile)
    v = _positive("speed_m_s", speed_m_s, "m/s")
    fs = _positive("sample_rate_hz", sample_rate_hz, "Hz")
    step = v / fs
    n = math.floor((p.n_samples - 1) / p.sample_rate / step + 1e-9) + 1
    d = p.start_time + step * np.arange(n)
    meta = dict(p.metadata, axis="time", x_unit="s", speed_m_s=v, profile_start_m=p.start_time)
    return TimeHistory(fs, p.channels, _resample_to(p, d, step), meta)


def _geometry(vehicle: Any) -> tuple[float, float, float, float]:
    """alpha, beta, gamma and L (m) of a VehicleConfig, VehicleParameters or model."""
    v = getattr(vehicle, "params", vehicle)
    try:
        return float(v.alpha), float(v.beta), float(v.gamma), float(v.wheelbase_m)
    except AttributeError:
        raise ModelError(
            f"vehicle must be a VehicleConfig, VehicleParameters or PitchPlaneModel, "
            f"got {type(vehicle).__name__}"
        ) from None


def wheel_inputs(
    profile: TimeHistory,
    vehicle: Any,
    speed_m_s: float,
    sample_rate_hz: float,
    *,
    channel: str | None = None,
) -> TimeHistory:
    """Road inputs under the front, middle and rear wheels.

    Time 0 is the front wheel on the profile's first sample; the middle and
    rear wheels follow ``(alpha+beta) L`` and ``(alpha+gamma) L`` behind,
    i.e. delayed by ``(alpha+beta) L / v`` and ``(alpha+gamma) L / v``. Before
    a wheel reaches the profile it sees the first elevation, after it leaves
    the last one.

    Returns
    -------
    TimeHistory
        Channels ``front_road, middle_road, rear_road`` (kind road, m): the
        paper's ``X_F, Y_F, Z_F``.
    """
    p = _track(_check_profile(profile), channel)
    v = _positive("speed_m_s", speed_m_s, "m/s")
    fs = _positive("sample_rate_hz", sample_rate_hz, "Hz")
    alpha, beta, gamma, wheelbase = _geometry(vehicle)
    step = v / fs
    n = math.floor((p.n_samples - 1) / p.sample_rate / step + 1e-9) + 1
    front = p.start_time + step * np.arange(n)
    behind = np.array([0.0, alpha + beta, alpha + gamma]) * wheelbase
    values = np.column_stack([_resample_to(p, front - b, step)[:, 0] for b in behind])
    chans = [
        Channel(f"{axle}_road", "m", "road", f"road input under the {axle} wheel ({sym})")
        for axle, sym in (("front", "X_F"), ("middle", "Y_F"), ("rear", "Z_F"))
    ]
    meta = dict(
        p.metadata, axis="time", x_unit="s", speed_m_s=v, wheel_delays_s=(behind / v).tolist()
    )
    return TimeHistory(fs, chans, values, meta)


def _track(p: TimeHistory, channel: str | None) -> TimeHistory:
    """One track: the named channel, the only one, or the mean of all (the
    axle-average input of a pitch-plane model, which has no roll)."""
    if channel is not None:
        return p.select([channel])
    if p.n_channels == 1:
        return p
    mean = p.samples.mean(axis=1)
    meta = dict(p.metadata, track=f"mean of {', '.join(p.names)}")
    return p.replace(
        channels=[Channel("elevation", "m", "road", "mean of the tracks")],
        samples=mean,
        metadata=meta,
    )


# --------------------------------------------------------------------------- ISO 8608


def iso8608_gd(road_class: str) -> float:
    """``Gd(n0)`` (m^3) of an ISO 8608 class ``"A"`` .. ``"H"``."""
    key = str(road_class).strip().upper()
    if key not in ISO8608_CLASSES:
        raise InputError(
            f"road_class must be one of the ISO 8608 classes {', '.join(ISO8608_CLASSES)}, "
            f"got {road_class!r}"
        )
    return ISO8608_CLASSES[key]


def _check_band(band: tuple[float, float]) -> tuple[float, float]:
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError):
        raise InputError(f"band must be (low, high) in cycles/m, got {band!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise InputError(f"band must be (low, high) cycles/m with 0 < low < high, got {band!r}")
    return lo, hi


def iso8608_rms(road_class: str, band: tuple[float, float] = ISO8608_BAND) -> float:
    """RMS elevation (m) of an ISO 8608 road over a spatial-frequency band:
    ``sqrt(Gd(n0) n0^2 (1/n_low - 1/n_high))`` for the slope -2 of the
    standard (``band`` in cycles/m)."""
    lo, hi = _check_band(band)
    return math.sqrt(iso8608_gd(road_class) * N0_CYCLES_PER_M**2 * (1.0 / lo - 1.0 / hi))


def iso8608_profile(
    road_class: str,
    length_m: float,
    *,
    spacing_m: float = 0.05,
    seed: int | None = None,
    band: tuple[float, float] = ISO8608_BAND,
) -> TimeHistory:
    """A synthetic ISO 8608 road profile.

    A sum of cosines at the harmonics ``n_i = i / length`` (cycles/m) inside
    ``band``, amplitudes ``sqrt(2 Gd(n_i) dn)`` with ``Gd(n) = Gd(n0)
    (n/n0)^-2``, ``n0 = 0.1`` cycles/m, and phases uniform on [0, 2 pi) from
    ``numpy.random.default_rng(seed)``; summed by one inverse FFT. The mean
    square over the length is exactly ``sum(Gd(n_i) dn)`` (stored as
    ``metadata["rms_m"]``), the Riemann sum of :func:`iso8608_rms`.

    Parameters
    ----------
    road_class : str
        ``"A"`` (very good) to ``"H"`` (very poor).
    length_m : float
        Profile length (m), at least 4 spacings.
    spacing_m : float
        Sample spacing (m); the band is cut at 0.9 of the Nyquist wavenumber.
    seed : int, optional
        Seed of the phases; the same seed gives the same profile.
    band : (low, high)
        Spatial-frequency band (cycles/m), default :data:`ISO8608_BAND`.
    """
    gd0 = iso8608_gd(road_class)
    length = _positive("length_m", length_m, "m")
    spacing = _positive("spacing_m", spacing_m, "m")
    lo, hi = _check_band(band)
    n = round(length / spacing)
    if n < 4:
        raise InputError(f"length_m {length:g} m is shorter than 4 spacings of {spacing:g} m")
    dn = 1.0 / (n * spacing)
    freq = np.arange(n // 2 + 1) * dn
    inside = (freq >= lo) & (freq <= min(hi, 0.9 / (2.0 * spacing)))
    if not inside.any():
        raise InputError(
            f"no harmonic of a {n * spacing:g} m profile at {spacing:g} m spacing lies in the "
            f"band {lo:g}-{hi:g} cycles/m"
        )
    gd = np.zeros_like(freq)
    gd[inside] = gd0 * (freq[inside] / N0_CYCLES_PER_M) ** -2
    amplitude = np.sqrt(2.0 * gd * dn)
    rng = np.random.default_rng(seed)
    phase = rng.uniform(0.0, 2.0 * np.pi, freq.size)
    # irfft of (n/2) A e^{j phi} is sum A cos(2 pi n_i s + phi)
    z = np.fft.irfft(0.5 * n * amplitude * np.exp(1j * phase), n=n)
    key = str(road_class).strip().upper()
    meta = {
        "source": f"iso8608:{key}",
        "road_class": key,
        "seed": seed,
        "gd_n0_m3": gd0,
        "band_cycles_per_m": [float(freq[inside][0]), float(freq[inside][-1])],
        "rms_m": float(math.sqrt(np.sum(gd * dn))),
    }
    return make_profile(z, spacing, metadata=meta)


# --------------------------------------------------------------------------- targets


def settling_time(model: Any, speed_m_s: float, level: float = 1e-3) -> float:
    """Time (s) for the body response to decay to ``level`` of its size
    after the rear wheel leaves the road: ``L / v + ln(1/level) / min(zeta w)``
    over the model's modes."""
    modes = model.modes()
    decay = float(np.min(modes.damping_ratios * 2 * np.pi * modes.frequencies_hz))
    if decay <= 0:
        raise ModelError("the vehicle model is undamped: its response never settles")
    return model.params.wheelbase_m / speed_m_s + math.log(1.0 / level) / decay


def target_from_road(
    profile: TimeHistory,
    vehicle: Any,
    speed_m_s: float,
    sample_rate_hz: float,
    *,
    channel: str | None = None,
    detrend: Literal["parabola", "mean", "none"] = "mean",
    wavelength_m: tuple[float | None, float | None] | None = None,
    taper_s: float = 2.0,
    settle_s: float | None = None,
    fade_s: float = 1.0,
    target_channels: tuple[str, str] = ("middle_lvdt", "rear_lvdt"),
    drive_channels: tuple[str, str] = ("middle_drive", "rear_drive"),
    method: Literal["padded", "overlap-add", "auto"] = "auto",
) -> tuple[TimeHistory, TimeHistory]:
    """On-road targets and model-based shaker drives for a road profile.

    Parameters
    ----------
    profile : TimeHistory
        A profile (distance axis); several tracks are averaged unless
        ``channel`` names one.
    vehicle : VehicleConfig or PitchPlaneModel
        The pitch-plane model of the vehicle.
    speed_m_s : float
        Constant vehicle speed (m/s), > 0.
    sample_rate_hz : float
        The rig's sample rate (Hz).
    detrend : {"parabola", "mean", "none"}
        Remove a 2nd-order regression (measured profiles), the mean, or nothing.
    wavelength_m : (shortest, longest), optional
        Band-pass the profile first (m), see :func:`band_pass`.
    taper_s : float
        Fade the road in and out over this much travel time (s).
    settle_s : float, optional
        Level road before and after the profile (s); default
        ``settling_time(model, v) + fade_s``, rounded up to 0.1 s.
    fade_s : float
        The outputs are faded to zero over the outer ``fade_s`` (s) of the
        lead-in and lead-out, so the drive starts and ends at exactly 0.
    method : {"padded", "overlap-add", "auto"}
        Filtering method of :func:`apply_frequency_response`.

    Returns
    -------
    target, drive : TimeHistory
        ``target``: the deflections ``X_2, X_3`` of the model on the road
        (kind lvdt, m); ``drive``: the EQ 24 shaker displacements ``Y_F,
        Z_F`` (kind setpoint, m) that give the same deflections on the rig.
        Same time base: the front wheel meets the profile's first sample at
        ``metadata["road_start_s"]`` (the lead-in).
    """
    from rigctl.vehicle.model import PitchPlaneModel

    model = (
        vehicle if isinstance(vehicle, PitchPlaneModel) else PitchPlaneModel.from_config(vehicle)
    )
    p = _track(_check_profile(profile), channel)
    v = _positive("speed_m_s", speed_m_s, "m/s")
    fs = _positive("sample_rate_hz", sample_rate_hz, "Hz")
    if detrend == "parabola":
        p = remove_parabola(p)
    elif detrend == "mean":
        p = p.replace(
            samples=p.samples - p.samples.mean(), metadata=dict(p.metadata, detrend="mean")
        )
    elif detrend != "none":
        raise InputError(f"detrend must be 'parabola', 'mean' or 'none', got {detrend!r}")
    if wavelength_m is not None:
        p = band_pass(p, wavelength_m)
    road = profile_to_time(p, v, fs).samples[:, 0]
    road_rms = float(np.sqrt(np.mean(road**2)))
    fade_s = float(fade_s)
    if not fade_s >= 0:
        raise InputError(f"fade_s must be >= 0 s, got {fade_s!r}")
    if settle_s is None:
        settle_s = math.ceil(10 * (settling_time(model, v) + fade_s)) / 10
    settle_s = _positive("settle_s", settle_s, "s")
    if fade_s > settle_s:
        raise InputError(f"fade_s ({fade_s:g} s) must not exceed settle_s ({settle_s:g} s)")
    taper_s = float(taper_s)
    if not taper_s >= 0:
        raise InputError(f"taper_s must be >= 0 s, got {taper_s!r}")
    n_taper = min(round(taper_s * fs), road.size // 2)
    road = fade_ends(road[:, None].copy(), n_taper)[:, 0]
    n_settle = math.ceil(settle_s * fs)
    x = np.concatenate([np.zeros(n_settle), road, np.zeros(n_settle)])

    def response(f: np.ndarray) -> np.ndarray:
        deflections = model.road_deflections(f, v)[1:3]  # X_2, X_3 per X_F
        shakers = model.shaker_transfer(f, v, match="x2x3")  # Y_F, Z_F per X_F
        return np.concatenate([deflections, shakers])[:, None, :]

    out = apply_frequency_response(x, fs, response, method=method)
    n_fade = round(fade_s * fs)
    # what the fade removes (or, without a fade, the end values): a check that
    # the lead-in and lead-out were long enough
    n_check = max(n_fade, 1)
    residual = float(max(np.abs(out[:n_check]).max(), np.abs(out[out.shape[0] - n_check :]).max()))
    out = fade_ends(out, n_fade)
    meta = {
        "source": str(profile.metadata.get("source", "")),
        "vehicle": model.params.name if hasattr(model.params, "name") else "",
        "speed_m_s": v,
        "speed_kmh": v * 3.6,
        "sample_rate_hz": fs,
        "road_start_s": n_settle / fs,
        "road_duration_s": road.size / fs,
        "road_rms_m": road_rms,
        "lead_in_s": n_settle / fs,
        "lead_out_s": n_settle / fs,
        "taper_s": n_taper / fs,
        "fade_s": n_fade / fs,
        "end_residual_m": residual,
        "profile_start_m": profile.start_time,
        "profile_length_m": (profile.n_samples - 1) / profile.sample_rate,
        "detrend": detrend,
        "match": "x2x3",
    }
    for key in ("road_class", "seed", "track"):
        if key in p.metadata:
            meta[key] = p.metadata[key]
    target = TimeHistory(
        fs,
        [
            Channel(
                target_channels[0], "m", "lvdt", "middle suspension deflection on the road (X_2)"
            ),
            Channel(
                target_channels[1], "m", "lvdt", "rear suspension deflection on the road (X_3)"
            ),
        ],
        out[:, :2],
        dict(meta, role="target"),
    )
    drive = TimeHistory(
        fs,
        [
            Channel(drive_channels[0], "m", "setpoint", "middle shaker drive from the model (Y_F)"),
            Channel(drive_channels[1], "m", "setpoint", "rear shaker drive from the model (Z_F)"),
        ],
        out[:, 2:],
        dict(meta, role="drive"),
    )
    return target, drive
