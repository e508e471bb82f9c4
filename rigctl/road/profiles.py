"""Road profiles on a distance axis: building and checking them, removing a
profilometer's parabola, band-passing wavelengths, distance to time at a
speed, and the three axles' inputs with the wheelbase delays."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import ndimage

from rigctl.dsp.filtering import apply_frequency_response
from rigctl.errors import InputError, ModelError, SignalError
from rigctl.road.speed import SpeedProfile, n_road_samples
from rigctl.signals import Channel, TimeHistory

__all__ = ["band_pass", "make_profile", "profile_to_time", "remove_parabola", "wheel_inputs"]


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
    speed_m_s: float | SpeedProfile,
    sample_rate_hz: float,
    *,
    channel: str | None = None,
) -> TimeHistory:
    """Road inputs under the front, middle and rear wheels.

    Time 0 is the front wheel on the profile's first sample; the middle and
    rear wheels follow ``(alpha+beta) L`` and ``(alpha+gamma) L`` behind,
    i.e. delayed by ``(alpha+beta) L / v`` and ``(alpha+gamma) L / v``. Before
    a wheel reaches the profile it sees the first elevation, after it leaves
    the last one. With a :class:`~rigctl.road.speed.SpeedProfile` the front
    wheel is at ``s(t)`` of the varying speed and the others ``(alpha+beta) L``
    and ``L`` behind it (their delays then vary).

    Returns
    -------
    TimeHistory
        Channels ``front_road, middle_road, rear_road`` (kind road, m): the
        paper's ``X_F, Y_F, Z_F``.
    """
    p = _track(_check_profile(profile), channel)
    fs = _positive("sample_rate_hz", sample_rate_hz, "Hz")
    alpha, beta, gamma, wheelbase = _geometry(vehicle)
    behind = np.array([0.0, alpha + beta, alpha + gamma]) * wheelbase
    if isinstance(speed_m_s, SpeedProfile):
        length = (p.n_samples - 1) / p.sample_rate
        n = n_road_samples(length, speed_m_s, fs)
        front = p.start_time + speed_m_s.distance_at(np.arange(n) / fs)
        step = speed_m_s.max_speed_m_s / fs
        values = np.column_stack([_resample_to(p, front - b, step)[:, 0] for b in behind])
        meta = dict(p.metadata, axis="time", x_unit="s", speed_table=speed_m_s.to_dict())
        return TimeHistory(fs, _wheel_channels(), values, meta)
    v = _positive("speed_m_s", speed_m_s, "m/s")
    step = v / fs
    n = math.floor((p.n_samples - 1) / p.sample_rate / step + 1e-9) + 1
    front = p.start_time + step * np.arange(n)
    values = np.column_stack([_resample_to(p, front - b, step)[:, 0] for b in behind])
    meta = dict(
        p.metadata, axis="time", x_unit="s", speed_m_s=v, wheel_delays_s=(behind / v).tolist()
    )
    return TimeHistory(fs, _wheel_channels(), values, meta)


def _wheel_channels() -> list[Channel]:
    return [
        Channel(f"{axle}_road", "m", "road", f"road input under the {axle} wheel ({sym})")
        for axle, sym in (("front", "X_F"), ("middle", "Y_F"), ("rear", "Z_F"))
    ]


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
