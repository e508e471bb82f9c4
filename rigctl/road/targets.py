"""Targets and drives from a road profile: the on-road suspension
deflections (EQs 15-17) and the EQ 24 shaker drives, with lead-in and
lead-out so that a drive never commands a step."""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from rigctl.dsp.filtering import apply_frequency_response, fade_ends
from rigctl.errors import InputError, ModelError
from rigctl.road.profiles import (
    _check_profile,
    _positive,
    _track,
    band_pass,
    profile_to_time,
    remove_parabola,
)
from rigctl.signals import Channel, TimeHistory
from rigctl.vehicle.response import road_deflections, shaker_transfer

__all__ = ["settling_time", "target_from_road"]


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
        deflections = road_deflections(model, f, v)[1:3]  # X_2, X_3 per X_F
        shakers = shaker_transfer(model, f, v, match="x2x3")  # Y_F, Z_F per X_F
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
