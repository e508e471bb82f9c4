"""What one iteration of :class:`rigctl.iteration.update.DriveIterator`
measured and decided: :class:`StepResult`, as the session stores it."""

from __future__ import annotations

from dataclasses import dataclass, field

from rigctl.signals import TimeHistory

__all__ = ["StepResult"]


@dataclass
class StepResult:
    """What one iteration measured and decided.

    Attributes
    ----------
    iteration : int
    metrics : dict
        Per channel: ``rms_error_pct`` (in the error band, the judged
        figure), ``rms_error_full_pct``, ``below_band_pct``,
        ``above_band_pct`` (their squares add up to the full figure's),
        ``peak_error_pct``, ``correlation``, ``target_rms``,
        ``response_rms``, ``mean_error``.
    worst_rms_error_pct : float
        The worst channel's judged figure.
    converged : bool
        Every channel within the tolerance.
    gain : float
        The gain that made this iteration's drive (nominal x guard factor).
    next_gain : float
    best_iteration : int
    next_drive : TimeHistory or None
        None when the iteration stops (converged, or the guard gave up).
    notices : list of str
    stopped : str or None
        Why no next drive: ``"converged"``, ``"diverged"``, ``"no_improvement"``
        (no update's drive was predicted better than the current one).
    next_step : str or None
        The step that made ``next_drive`` (``"model"``, ``"anderson"``,
        ``"describing"``, ``"classic"``, with its gain when reduced).
    predicted_rms_error_pct : dict or None
        The next drive's judged figure per channel as its own update predicts
        it (the FRF's prediction; the calibrated model's for a model step).
    """

    iteration: int
    metrics: dict[str, dict[str, float]]
    worst_rms_error_pct: float
    converged: bool
    gain: float
    next_gain: float
    best_iteration: int
    next_drive: TimeHistory | None
    notices: list[str] = field(default_factory=list)
    stopped: str | None = None
    next_step: str | None = None
    predicted_rms_error_pct: dict[str, float] | None = None

    def rms_error_pct(self) -> dict[str, float]:
        return {ch: m["rms_error_pct"] for ch, m in self.metrics.items()}

    def rms_error_full_pct(self) -> dict[str, float]:
        return {ch: m["rms_error_full_pct"] for ch, m in self.metrics.items()}
