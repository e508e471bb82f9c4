"""The procedures' settings: identification excitation, zeroing at rest and
drive-file iteration."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from rigctl.config.bounds import MAX_DURATION_S, ConfigModel, check_band

__all__ = ["IdentifyConfig", "IterationConfig", "ZeroConfig"]


class IdentifyConfig(ConfigModel):
    """System identification excitation (``rigctl identify``)."""

    # Pink noise over 0.3-30 Hz at 0.7 mm RMS peaks near half of the default
    # actuators' velocity (1 m/s) and acceleration (60 m/s^2) limits.
    level_rms_m: float = Field(
        0.0007, gt=0, le=0.5, description="RMS displacement per actuator (m)"
    )
    band_hz: tuple[float, float] = Field((0.3, 30.0), description="excitation band (Hz)")
    duration_s: float = Field(120.0, gt=0, le=MAX_DURATION_S, description="excitation (s)")
    spectrum: Literal["white", "pink"] = "pink"
    signal: Literal["random", "periodic-random"] = "random"
    segment_s: float = Field(
        8.0, gt=0, le=600.0, description="FRF segment length (s): resolution 1/segment"
    )
    estimator: Literal["H1", "H2", "Hv"] = "H1"
    seed: int = Field(0, ge=0, le=2**63 - 1, description="random generator seed")

    @field_validator("band_hz")
    @classmethod
    def _band(cls, v: tuple[float, float]) -> tuple[float, float]:
        return check_band(v)


class ZeroConfig(ConfigModel):
    """Zeroing at rest before a session's first motion (:mod:`rigctl.runtime.zeroing`)."""

    duration_s: float = Field(
        2.0,
        ge=0,
        le=600,
        description="time the rig is held at rest while every LVDT and load "
        "channel is read (s); 0: no zeroing",
    )
    drift_limit: float = Field(
        1.0,
        gt=0,
        le=1e3,
        description="refuse when a channel's drift (mean of the last third "
        "minus the first) exceeds this many noise standard deviations",
    )


class IterationConfig(ConfigModel):
    """Drive-file iteration (``rigctl iterate``)."""

    tolerance_pct: float = Field(3.0, gt=0, le=100.0, description="RMS error goal per channel (%)")
    max_iterations: int = Field(8, ge=1, le=100)
    gain: float = Field(1.0, gt=0, le=2.0)
    update: Literal["classic", "anderson", "newton"] = "newton"
    inverse: Literal["tikhonov", "tsvd"] = "tikhonov"
    regularisation: float = Field(1e-3, ge=0, le=1e3, description="Tikhonov parameter, relative")
    condition_limit: float = Field(
        1e3, gt=1, le=1e12, description="TSVD condition-number threshold"
    )
    band_hz: tuple[float, float] = Field((0.3, 40.0), description="correction band (Hz)")
    drive_limit_action: Literal["clip", "stop"] = "clip"
    initial_drive: Literal["auto", "frf", "model"] = "auto"
    fade_s: float = Field(
        1.0, ge=0, le=60.0, description="fade of every drive's first and last seconds to rest (s)"
    )
    liftoff_fraction: float = Field(
        0.05,
        ge=0,
        lt=1,
        description="a wheel whose load cell reads below this fraction of "
        "its mean is off its post; those samples are left out of the correction (0: off)",
    )
    model_steps: int = Field(
        2,
        ge=0,
        le=100,
        description="newton update: steps on the calibrated vehicle model "
        "before the data-driven (secant, Anderson) steps take over",
    )
    error_band_hz: tuple[float, float] | None = Field(
        None, description="band of the judged RMS error (Hz), inside band_hz; default band_hz"
    )
    repeat_best: Literal["auto", "always", "never"] = Field(
        "auto",
        description="play the best drive once more at the end for the error budget's "
        "repeatability floor: auto = in virtual time only",
    )
    model_residual_limit_pct: float = Field(
        15.0,
        gt=0,
        le=1000,
        description="newton update: no model step when the calibration's "
        "fit residual exceeds this (%)",
    )
    model_disagreement_limit_pct: float = Field(
        150.0,
        gt=0,
        le=1e4,
        description="newton update: no model step when its predicted "
        "response change and the FRF's differ by more than this (% of the model's)",
    )
    zero: ZeroConfig = Field(default_factory=ZeroConfig)
    identify: IdentifyConfig = Field(default_factory=IdentifyConfig)

    @field_validator("band_hz")
    @classmethod
    def _band(cls, v: tuple[float, float]) -> tuple[float, float]:
        return check_band(v)

    @model_validator(mode="after")
    def _error_band_inside_the_correction_band(self) -> IterationConfig:
        if self.error_band_hz is not None:
            lo, hi = self.error_band_hz
            b_lo, b_hi = self.band_hz
            if not 0 < lo < hi:
                raise ValueError(
                    f"error_band_hz must be (low, high) Hz with 0 < low < high, "
                    f"got {list(self.error_band_hz)}"
                )
            if lo < b_lo or hi > b_hi:
                raise ValueError(
                    f"error_band_hz {list(self.error_band_hz)} must lie inside the "
                    f"correction band band_hz {list(self.band_hz)}: no update "
                    f"corrects the error outside it"
                )
        return self
