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
    _resample_to,
    _track,
    band_pass,
    profile_to_time,
    remove_parabola,
)
from rigctl.road.speed import SpeedProfile, n_road_samples
from rigctl.signals import Channel, TimeHistory
from rigctl.vehicle.response import (
    road_deflections,
    shaker_transfer,
    wheel_to_deflection,
)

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


def _varying_inputs(
    p: TimeHistory,
    model: Any,
    speed: SpeedProfile,
    fs: float,
    *,
    taper_s: float,
    n_settle: int,
) -> tuple[np.ndarray, float, int]:
    """The three wheels' road inputs (n, 3) at a varying speed, framed by
    ``n_settle`` samples of level road; the front input's RMS on the road (m)
    and the taper's length (samples).

    The front wheel's input is the profile at ``s(t)`` (tapered in time as at
    a constant speed); a wheel ``d`` behind it is where the front wheel was
    when it was at ``s(t) - d``, so it sees the front input at time
    ``t(s(t) - d)``: the same tapered road, read at the varying delay.
    """
    from scipy import ndimage

    length = (p.n_samples - 1) / p.sample_rate
    n = n_road_samples(length, speed, fs)
    t_road = np.arange(n) / fs
    s_front = np.minimum(speed.distance_at(t_road), length)
    front = _resample_to(p, p.start_time + s_front, speed.max_speed_m_s / fs)[:, 0]
    road_rms = float(np.sqrt(np.mean(front**2)))
    n_taper = min(round(taper_s * fs), front.size // 2)
    front = fade_ends(front[:, None].copy(), n_taper)[:, 0]
    framed = np.concatenate([np.zeros(n_settle), front, np.zeros(n_settle)])
    t = (np.arange(framed.size) - n_settle) / fs
    s = speed.distance_at(t)
    par = model.params
    cols = [framed]
    for behind in ((par.alpha + par.beta) * par.wheelbase_m, par.wheelbase_m):
        when = speed.time_at(s - behind)  # s, from the road's start
        cols.append(
            ndimage.map_coordinates(
                framed, [when * fs + n_settle], order=3, mode="constant", cval=0.0
            )
        )
    return np.column_stack(cols), road_rms, n_taper


def _three_input_response(model: Any):
    """Deflections ``X_2, X_3`` and EQ 24 drives ``Y_F, Z_F`` per unit input of
    each wheel (4, 3, n_f): the drives are the middle and rear inputs plus
    ``G_lab^-1 G[1:, 0]`` times the front's (the front stands on the fixed
    support in the laboratory)."""

    def response(f: np.ndarray) -> np.ndarray:
        G = wheel_to_deflection(model, f)  # (3, 3, n_f)
        # shaker_transfer = G_lab^-1 G[1:, 0] + the middle/rear delays at any
        # speed (and the f -> 0 limit where G_lab is singular): take the delays off
        v = 1.0
        par = model.params
        tau = np.array([par.alpha + par.beta, 1.0]) * par.wheelbase_m / v
        front = shaker_transfer(model, f, v, match="x2x3") - np.exp(
            -2j * np.pi * f[None, :] * tau[:, None]
        )
        out = np.zeros((4, 3, f.size), dtype=complex)
        out[:2] = G[1:3]
        out[2:, 0] = front
        out[2, 1] = 1.0
        out[3, 2] = 1.0
        return out

    return response


def target_from_road(
    profile: TimeHistory,
    vehicle: Any,
    speed_m_s: float | SpeedProfile,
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
    speed_m_s : float or SpeedProfile
        Constant vehicle speed (m/s), > 0, or a speed that varies along the
        road (:class:`~rigctl.road.speed.SpeedProfile`, a time or distance
        to speed table): the wheels' inputs then follow the varying speed,
        each wheel at its own varying delay behind the front one.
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
    varying = speed_m_s if isinstance(speed_m_s, SpeedProfile) else None
    v = varying.min_speed_m_s if varying else _positive("speed_m_s", speed_m_s, "m/s")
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
    n_settle = math.ceil(settle_s * fs)
    if varying is not None:
        x, road_rms, n_taper = _varying_inputs(
            p, model, varying, fs, taper_s=taper_s, n_settle=n_settle
        )
        n_road = x.shape[0] - 2 * n_settle
        out = apply_frequency_response(x, fs, _three_input_response(model), method=method)
    else:
        road = profile_to_time(p, v, fs).samples[:, 0]
        road_rms = float(np.sqrt(np.mean(road**2)))
        n_taper = min(round(taper_s * fs), road.size // 2)
        road = fade_ends(road[:, None].copy(), n_taper)[:, 0]
        n_road = road.size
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
    if varying is not None:  # the mean speed over the road: its length over the travel time
        v = (p.n_samples - 1) / p.sample_rate / (max(n_road - 1, 1) / fs)
    meta = {
        "source": str(profile.metadata.get("source", "")),
        "vehicle": model.params.name if hasattr(model.params, "name") else "",
        "speed_m_s": v,
        "speed_kmh": v * 3.6,
        "sample_rate_hz": fs,
        "road_start_s": n_settle / fs,
        "road_duration_s": n_road / fs,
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
    if varying is not None:
        meta["speed_table"] = varying.to_dict()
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
