"""The iteration procedure on synthetic linear plants (no rig): convergence,
the divergence guard, determinism."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.errors import InputError
from rigctl.iteration.update import DriveIterator, IterationSettings
from tests.iteration_support import DRIVES, band_limited_target, plant, second_order_frf


def _run(settings: IterationSettings, plant_gain: float, n: int):
    frf = second_order_frf()
    target = band_limited_target()
    it = DriveIterator(frf, target, settings, list(DRIVES))
    play = plant(frf, plant_gain)
    drive = it.frf_initial_drive()
    steps = []
    for k in range(1, n + 1):
        step = it.step(k, drive, play(drive))
        steps.append(step)
        if step.next_drive is None:
            break
        drive = step.next_drive
    return it, steps


@pytest.mark.parametrize("update", ["classic"])
def test_an_exact_model_converges_at_once_and_a_wrong_gain_geometrically(update):
    # Exact model: the first drive H^-1 target reproduces the target up to the
    # band edges and the regularisation.
    s = IterationSettings(
        tolerance_pct=0.5, max_iterations=6, gain=0.8, update=update, band_hz=(0.3, 40.0)
    )
    _, steps = _run(s, 1.0, 6)
    assert steps[0].worst_rms_error_pct < 2.0
    # The plant has 25% less gain than the model: error after k classic steps
    # is (1 - 0.8 * 0.75)^k of the first one, 0.4 per step.
    _, steps = _run(s, 0.75, 4)
    errs = [st.worst_rms_error_pct for st in steps]
    assert errs[0] == pytest.approx(25.0, rel=0.1)
    assert errs[1] / errs[0] == pytest.approx(0.4, abs=0.08)
    assert errs[-1] < 0.25 * errs[1]


def test_divergence_guard_reduces_the_gain_and_keeps_the_best_drive():
    # The plant has 3x the model's gain: g * 3 = 2.4 > 2, the classic update
    # overshoots and the error grows; the guard halves the gain (1.2 < 2
    # converges) and restarts from the best drive.
    s = IterationSettings(tolerance_pct=1.0, max_iterations=10, gain=0.8, update="classic")
    it, steps = _run(s, 3.0, 10)
    grew = [st for st in steps if st.notices]
    assert grew, "the guard never acted"
    first = grew[0]
    assert "gain reduced to 0.4" in first.notices[0]
    assert "going back to the drive of iteration 1" in first.notices[0]
    assert first.best_iteration == 1
    assert first.next_gain == pytest.approx(0.4)
    assert steps[-1].converged
    assert steps[-1].worst_rms_error_pct <= 1.0
    assert it.best[0] == steps[-1].iteration


def test_guard_stops_below_the_minimum_gain_with_the_best_drive():
    # 20x too much gain: no gain >= min_gain converges (0.05 * 20 = 1 ... the
    # first drive is already 1900% off, every step makes it worse).
    s = IterationSettings(
        tolerance_pct=1.0, max_iterations=12, gain=0.8, update="classic", min_gain=0.2
    )
    it, steps = _run(s, -1.0, 12)
    assert steps[-1].stopped == "diverged"
    assert steps[-1].next_drive is None
    assert "stopping with the best drive (iteration 1" in steps[-1].notices[-1]
    assert it.best[0] == 1


def test_the_procedure_is_deterministic():
    s = IterationSettings(tolerance_pct=0.1, max_iterations=3, update="anderson")
    _, a = _run(s, 0.8, 3)
    _, b = _run(s, 0.8, 3)
    for x, y in zip(a, b, strict=True):
        assert x.metrics == y.metrics
        if x.next_drive is not None:
            assert np.array_equal(x.next_drive.samples, y.next_drive.samples)


def test_a_mean_offset_is_reported_apart_from_the_rms_error():
    frf = second_order_frf()
    target = band_limited_target()
    it = DriveIterator(frf, target, IterationSettings(), list(DRIVES))
    shifted = target.replace(samples=target.samples - 0.002)  # pumped down 2 mm
    m = it.metrics(shifted)
    for ch in target.names:
        assert m[ch]["rms_error_pct"] == pytest.approx(0.0, abs=1e-9)
        assert m[ch]["correlation"] == pytest.approx(1.0)
        assert m[ch]["mean_error"] == pytest.approx(0.002)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("tolerance_pct", 0.0, "tolerance must be > 0"),
        ("gain", 3.0, r"gain must be in \(0, 2\]"),
        ("update", "adaptive", "update must be one of 'classic', 'anderson', 'newton', "
         "got 'adaptive'"),
        ("initial_drive", "zero", "initial drive must be"),
        ("drive_limit_action", "ignore", "drive_limit_action must be 'clip' or 'stop'"),
    ],
)  # fmt: skip
def test_bad_settings_are_refused(field, value, match):
    with pytest.raises(InputError, match=match):
        IterationSettings(**{field: value})
