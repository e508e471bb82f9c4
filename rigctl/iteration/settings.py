"""How to iterate: :class:`IterationSettings`, the ``[iteration]`` section of
the rig configuration plus the command line's changes, as the drive
iterator (:mod:`rigctl.iteration.update`) and the session
(:mod:`rigctl.iteration.run`) use it and as a session stores it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rigctl.errors import InputError
from rigctl.iteration.updates import UPDATE_STEPS
from rigctl.iteration.updates.newton import DEFAULT_MODEL_STEPS

__all__ = ["UPDATES", "IterationSettings"]

#: The drive updates: the classic step, the describing function after
#: Anderson mixing, and Newton steps on the calibrated vehicle model then the
#: secant and Anderson steps (the default).
UPDATES = tuple(UPDATE_STEPS)


@dataclass(frozen=True)
class IterationSettings:
    """How to iterate (``IterationConfig`` plus command-line changes).

    The fields are those of :class:`rigctl.config.IterationConfig` (its
    ``zero`` section flattened into ``zero_s`` and ``zero_drift_limit``).
    ``error_band_hz`` None judges the error in the correction band
    ``band_hz`` (:attr:`error_band`); an error band must lie inside it.
    """

    tolerance_pct: float = 3.0
    max_iterations: int = 8
    gain: float = 1.0
    update: str = "newton"
    initial_drive: str = "auto"
    inverse: str = "tikhonov"
    regularisation: float = 1e-3
    condition_limit: float = 1e3
    band_hz: tuple[float, float] = (0.3, 40.0)
    drive_limit_action: str = "clip"
    min_gain: float = 0.05
    fade_s: float = 1.0
    liftoff_fraction: float = 0.05
    model_steps: int = DEFAULT_MODEL_STEPS
    error_band_hz: tuple[float, float] | None = None
    repeat_best: str = "auto"
    model_residual_limit_pct: float = 15.0
    model_disagreement_limit_pct: float = 150.0
    zero_s: float = 2.0
    zero_drift_limit: float = 1.0

    @property
    def error_band(self) -> tuple[float, float]:
        """The band of the judged RMS error (Hz): ``error_band_hz`` or the correction band."""
        return tuple(self.error_band_hz or self.band_hz)  # type: ignore[return-value]

    def __post_init__(self) -> None:
        checks = (
            (self.tolerance_pct > 0, f"tolerance must be > 0 %, got {self.tolerance_pct}"),
            (self.max_iterations >= 1, f"max iterations must be >= 1, got {self.max_iterations}"),
            (0 < self.gain <= 2, f"gain must be in (0, 2], got {self.gain}"),
            (self.update in UPDATES,
             f"update must be one of {', '.join(repr(u) for u in UPDATES)}, got "
             f"{self.update!r}"),
            (self.initial_drive in ("auto", "frf", "model"),
             f"initial drive must be 'auto', 'frf' or 'model', got {self.initial_drive!r}"),
            (self.drive_limit_action in ("clip", "stop"),
             f"drive_limit_action must be 'clip' or 'stop', got {self.drive_limit_action!r}"),
            (0 < self.min_gain <= self.gain, f"min_gain must be in (0, gain], got {self.min_gain}"),
            (self.fade_s >= 0, f"fade_s must be >= 0 s, got {self.fade_s}"),
            (0 <= self.liftoff_fraction < 1,
             f"liftoff_fraction must be in [0, 1), got {self.liftoff_fraction}"),
            (self.model_steps >= 0, f"model_steps must be >= 0, got {self.model_steps}"),
            (self.repeat_best in ("auto", "always", "never"),
             f"repeat_best must be 'auto', 'always' or 'never', got {self.repeat_best!r}"),
            (self.model_residual_limit_pct > 0,
             f"model_residual_limit_pct must be > 0 %, got {self.model_residual_limit_pct}"),
            (self.model_disagreement_limit_pct > 0,
             f"model_disagreement_limit_pct must be > 0 %, got "
             f"{self.model_disagreement_limit_pct}"),
            (self.zero_s >= 0, f"zero_s must be >= 0 s, got {self.zero_s}"),
            (self.zero_drift_limit > 0,
             f"zero_drift_limit must be > 0 noise std, got {self.zero_drift_limit}"),
        )  # fmt: skip
        for ok, msg in checks:
            if not ok:
                raise InputError(msg)
        if self.error_band_hz is not None:
            lo, hi = self.error_band_hz
            if not 0 < lo < hi:
                raise InputError(
                    f"the error band must satisfy 0 < low < high Hz, got {lo:g}-{hi:g} Hz"
                )
            if lo < self.band_hz[0] or hi > self.band_hz[1]:
                raise InputError(
                    f"the error band {lo:g}-{hi:g} Hz must lie inside the correction band "
                    f"{self.band_hz[0]:g}-{self.band_hz[1]:g} Hz: no update corrects the error "
                    f"outside it"
                )

    @classmethod
    def from_config(cls, config: Any, **changes: Any) -> IterationSettings:
        base = {k: getattr(config, k) for k in (
            "tolerance_pct", "max_iterations", "gain", "update", "initial_drive", "inverse",
            "regularisation", "condition_limit", "drive_limit_action", "fade_s",
            "liftoff_fraction", "model_steps", "repeat_best", "model_residual_limit_pct",
            "model_disagreement_limit_pct")}  # fmt: skip
        base["band_hz"] = tuple(config.band_hz)
        band = config.error_band_hz
        base["error_band_hz"] = None if band is None else tuple(band)
        base["zero_s"] = config.zero.duration_s
        base["zero_drift_limit"] = config.zero.drift_limit
        base.update({k: v for k, v in changes.items() if v is not None})
        return cls(**base)

    def to_dict(self) -> dict[str, Any]:
        return {
            **self.__dict__,
            "band_hz": list(self.band_hz),
            "error_band_hz": None if self.error_band_hz is None else list(self.error_band_hz),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> IterationSettings:
        # A session recorded before fade_s and liftoff_fraction existed ran
        # without them, and one recorded before the zeroing without it:
        # resuming it so gives the result it would have given.
        band = data.get("error_band_hz")
        return cls(
            **{
                "fade_s": 0.0,
                "liftoff_fraction": 0.0,
                "zero_s": 0.0,
                **data,
                "band_hz": tuple(data["band_hz"]),
                "error_band_hz": None if band is None else tuple(band),
            }
        )
