"""What one case of a programme needs: the rig at a vehicle load, the road
profile, the target at a speed, and the assessment of the iterated run."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rigctl.errors import ConfigError, InputError
from rigctl.programme.config import LoadCase, RoadSpec, TargetSettings
from rigctl.road.speed import SpeedProfile

if TYPE_CHECKING:
    from rigctl.config import RigConfig
    from rigctl.signals import TimeHistory

__all__ = ["assess_session", "case_target", "load_road", "rig_for_load", "write_target"]

logger = logging.getLogger(__name__)


def rig_for_load(rig: RigConfig, load: LoadCase, iteration: dict[str, Any]) -> RigConfig:
    """The rig carrying the vehicle at ``load``, with the programme's iteration settings.

    A payload adds sprung mass ``m -> m + payload`` and keeps each spring's
    stiffness ``k_i`` (so ``k_i / m`` falls by ``m / (m + payload)``), the
    dampers (``c_i = lambda k_i``) and the inertia ratio: a payload spread
    like the body's own mass.

    Raises
    ------
    ConfigError
        A vehicle file or iteration setting the models refuse (naming it).
    """
    from pydantic import ValidationError

    from rigctl.config import RigConfig, load_vehicle_config

    vehicle = load_vehicle_config(load.vehicle) if load.vehicle else rig.vehicle
    if load.payload_kg:
        m0 = vehicle.mass_kg
        m1 = m0 + load.payload_kg
        vehicle = vehicle.model_validate(
            {
                **vehicle.model_dump(),
                "mass_kg": m1,
                "stiffness_per_mass": tuple(k * m0 / m1 for k in vehicle.stiffness_per_mass),
                "name": f"{vehicle.name}+{load.payload_kg:g}kg",
            }
        )
    data = rig.model_dump()
    data["vehicle"] = vehicle.model_dump()
    data["iteration"] = {**data["iteration"], **iteration}
    try:
        return RigConfig.model_validate(data)
    except ValidationError as exc:
        from rigctl.config.loading import format_validation_error

        raise ConfigError(
            format_validation_error(exc, f"programme load {load.name!r}", model=RigConfig)
        ) from None


def load_road(road: RoadSpec, settings: TargetSettings) -> TimeHistory:
    """The profile of ``road``: synthesised (ISO 8608) or read from its file.

    Raises
    ------
    InputError
        A file that is not a distance-axis profile, a length longer than it.
    """
    from rigctl.road import iso8608_profile

    if road.iso_class is not None:
        length = road.length_m or settings.length_m
        return iso8608_profile(
            road.iso_class, length, spacing_m=road.spacing_m, seed=road.seed or 0
        )
    from rigctl.io import read_time_history

    assert road.profile is not None  # the model's validator: one of the two
    try:
        profile = read_time_history(road.profile)
    except InputError as exc:
        raise InputError(f"road {road.name!r}: {exc}") from None
    if profile.metadata.get("axis") != "distance":
        raise InputError(
            f"road {road.name!r}: {road.profile} is not a road profile (its samples are on a "
            f"{profile.metadata.get('axis') or 'time'} axis, a profile needs distance)"
        )
    profile = profile.replace(metadata=dict(profile.metadata, source=road.profile))
    if road.length_m is not None:
        have = (profile.n_samples - 1) / profile.sample_rate
        if road.length_m > have + 1e-9:
            raise InputError(
                f"road {road.name!r}: length_m {road.length_m:g} m is longer than the "
                f"profile's {have:g} m"
            )
        profile = profile.slice(
            profile.start_time, profile.start_time + road.length_m + 0.5 / profile.sample_rate
        )
    return profile


def case_target(
    profile: TimeHistory,
    road: RoadSpec,
    *,
    rig: RigConfig,
    speed: float | SpeedProfile,
    settings: TargetSettings,
) -> tuple[TimeHistory, TimeHistory, dict[str, Any]]:
    """The target, model drive and metadata of one case (as ``rigctl target
    from-road``); ``speed`` in km/h, or a
    :class:`~rigctl.road.speed.SpeedProfile` (m/s)."""
    from rigctl.road import target_from_road
    from rigctl.vehicle.model import PitchPlaneModel

    model = PitchPlaneModel.from_config(rig.vehicle)
    detrend = road.detrend or ("mean" if road.iso_class else "parabola")
    try:
        target, drive = target_from_road(
            profile,
            model,
            speed if isinstance(speed, SpeedProfile) else speed / 3.6,
            rig.sample_rate_hz,
            channel=road.channel,
            detrend=detrend,
            wavelength_m=settings.wavelength_m,
            taper_s=settings.taper_s,
            settle_s=settings.settle_s,
        )
    except InputError as exc:
        raise InputError(f"road {road.name!r}: {exc}") from None
    meta = {k: v for k, v in drive.metadata.items() if k not in ("role", "created") and _plain(v)}
    meta.update(road=road.name, road_class=road.road_class, vehicle=rig.vehicle.name)
    if isinstance(speed, SpeedProfile):
        meta["speed_table"] = json.dumps(speed.to_dict())
    return target, drive, meta


def write_target(path: Path, target: TimeHistory, drive: TimeHistory, meta: dict[str, Any]) -> None:
    """Write a case's target file (``/target``, ``/drive``, ``/metadata``), crash-safe."""
    from rigctl.io.mcap import write_mcap
    from rigctl.iteration.session import atomic_path

    with atomic_path(path) as tmp:
        write_mcap(
            tmp,
            {"/target": target, "/drive": drive},
            records={"/metadata": [meta]},
            metadata={"created_by": "rigctl programme run", "road": str(meta.get("road", ""))},
        )


def _plain(v: Any) -> bool:
    return isinstance(v, (str, int, float, bool)) and not (
        isinstance(v, float) and not math.isfinite(v)
    )


def assess_session(session: Path, rig: RigConfig) -> dict[str, Any]:
    """The road-friendliness measures of a session's best iteration
    (:func:`rigctl.assess.assess_wheel_forces`), as ``rigctl assess --json``.

    Raises
    ------
    InputError
        No completed iteration, or a response without the load cells.
    """
    from rigctl.assess import assess_wheel_forces, wheel_forces
    from rigctl.io.mcap import read_time_history
    from rigctl.iteration import session as ses

    done = ses.completed_iterations(session)
    if not done:
        raise InputError(f"{session}: no completed iteration to assess")
    summary = (
        ses.read_json(session / ses.SUMMARY_FILE) if (session / ses.SUMMARY_FILE).exists() else {}
    )
    best = summary.get("best_iteration") or done[-1]
    d = ses.iteration_dir(session, best)
    metrics = ses.read_json(d / ses.METRICS_FILE)
    history = read_time_history(d / ses.RESPONSE_FILE, "/response")
    static = metrics.get("static_load_n")
    missing = [a.force_channel for a in rig.actuators if a.force_channel not in history.names]
    if missing:
        raise InputError(
            f"{session} iteration {best}: the response has no load-cell channel "
            f"{', '.join(missing)}: nothing to assess the wheel forces from"
        )
    forces = wheel_forces(history, rig, static_n=static if isinstance(static, dict) else None)
    assessment = assess_wheel_forces(forces, liftoff_fraction=rig.iteration.liftoff_fraction)
    return {"iteration": best, **assessment.to_dict()}
