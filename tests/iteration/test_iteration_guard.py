"""Before a drive is played (rigctl/iteration/guard.py and the fallbacks of
DriveIterator): on a linear plant the FRF's prediction is exact, so a drive
the limits would ruin is caught before it is played."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.dsp.metrics import band_rms_error_pct
from rigctl.iteration.guard import disagreement_pct, predicted_error_pct, predicted_response
from rigctl.iteration.update import DriveIterator, IterationSettings
from tests.iteration_support import DRIVES, band_limited_target, plant, second_order_frf

FS = 200.0


@pytest.fixture(scope="module")
def frf():
    return second_order_frf(FS)


@pytest.fixture(scope="module")
def target():
    return band_limited_target(FS, seconds=40.0)


def test_the_prediction_of_a_linear_plant_is_its_response(frf, target):
    play = plant(frf)
    it = DriveIterator(frf, target, IterationSettings(), list(DRIVES))
    d1 = it.frf_initial_drive()
    d2 = d1.replace(
        samples=0.7 * d1.samples + 0.001 * np.sin(np.arange(d1.n_samples) / 50)[:, None]
    )
    r1, r2 = play(d1).samples, play(d2).samples
    pred = predicted_response(frf, d1.samples, r1, d2.samples, FS)
    np.testing.assert_allclose(pred, r2, atol=1e-9 * np.abs(r2).max())
    err = predicted_error_pct(
        frf, target.samples, d1.samples, r1, d2.samples, fs_hz=FS, error_band_hz=(0.3, 40.0)
    )
    np.testing.assert_allclose(
        err, band_rms_error_pct(target.samples, r2, FS, (0.3, 40.0)), rtol=1e-6
    )


def test_disagreement_is_relative_to_the_models_change():
    x = np.random.default_rng(0).standard_normal((4000, 2))
    np.testing.assert_allclose(disagreement_pct(x, x, FS, (0.3, 40.0)), 0.0, atol=1e-9)
    np.testing.assert_allclose(disagreement_pct(x, -x, FS, (0.3, 40.0)), 200.0, rtol=1e-9)
    np.testing.assert_allclose(disagreement_pct(x, 0.5 * x, FS, (0.3, 40.0)), 50.0, rtol=1e-9)
    assert np.all(np.isinf(disagreement_pct(0 * x, x, FS, (0.3, 40.0))))


def _limit_above(peak_m: float):
    """Drive limits that ruin any drive over ``peak_m`` (a brutal clip to rest)."""

    def limit(drive):
        if np.abs(drive.samples).max() <= peak_m:
            return drive
        return drive.replace(samples=np.zeros_like(drive.samples))

    return limit


@pytest.mark.parametrize("update", ["classic", "anderson"])
def test_a_drive_predicted_worse_as_played_falls_back_to_a_smaller_step(frf, target, update):
    play = plant(frf)
    full = DriveIterator(frf, target, IterationSettings(), list(DRIVES)).frf_initial_drive()
    s = IterationSettings(update=update, tolerance_pct=0.01)
    it = DriveIterator(
        frf, target, s, list(DRIVES), limit=_limit_above(0.8 * np.abs(full.samples).max())
    )
    half = full.replace(samples=0.5 * full.samples)  # about 50% off the target
    step = it.step(1, half, play(half))
    assert step.worst_rms_error_pct == pytest.approx(50.0, abs=2.0)
    # The full step needs the whole drive: clipped to rest as played, it is
    # predicted worse than the 50% it steps from; the half step is not.
    assert step.next_step == "classic (gain 0.5)"
    refused = (
        "describing step (the FRF predicts"
        if update == "anderson"
        else "classic step (the FRF predicts"
    )
    msg = next(n for n in step.notices if n.startswith("iteration 1: not played: "))
    assert refused in msg and "the classic (gain 0.5) step is (predicted" in msg
    # Linear plant: what was predicted is what the rig does.
    got = band_rms_error_pct(target.samples, play(step.next_drive).samples, FS, (0.3, 40.0))
    np.testing.assert_allclose(list(step.predicted_rms_error_pct.values()), got, rtol=1e-4)
    assert max(got) < 0.6 * step.worst_rms_error_pct


def test_when_no_drive_is_predicted_better_nothing_is_played(frf, target):
    play = plant(frf)
    it = DriveIterator(
        frf,
        target,
        IterationSettings(update="anderson", tolerance_pct=0.01),
        list(DRIVES),
        limit=_limit_above(0.0),
    )
    d = it.frf_initial_drive()
    d = d.replace(samples=0.5 * d.samples)
    step = it.step(1, d, play(d))
    assert step.next_drive is None and step.stopped == "no_improvement"
    assert step.next_step is None and step.best_iteration == 1
    assert any("no update's drive is predicted to do better than" in n for n in step.notices)
    # Every step was asked, down to the smallest classic one.
    msg = next(n for n in step.notices if "not played" in n)
    assert "the describing step" in msg and "the classic step" in msg
    assert f"classic (gain {0.0625:.3g})" in msg
