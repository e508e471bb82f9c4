"""Iteration on the default simulated rig (nonlinear, sensor noise) with the
shipped example target: what it reaches, measured, not timed.

The default update (``newton``) meets the issue's goal on the shipped target
(tests/cli/test_iterate.py runs it through the command line); these tests
pin the rest: the same road at half the amplitude converges within 5
iterations; on the full target the Anderson-mixed describing update is
well ahead of the classic one, and the Newton steps on the calibrated
vehicle model ahead of both, also when the configured vehicle data are 15-20% off; with data
far off (stiffnesses x0.5, x1.8) the model steps are not played and no
iteration is worse than the one before; LVDT offsets at ride height are
zeroed away.
"""

from __future__ import annotations

import json
from itertools import pairwise

import numpy as np
import pytest

from rigctl.config import load_rig_config
from rigctl.io.mcap import read_time_history, write_mcap
from rigctl.iteration import IterationSettings, identify_rig, run_session, save_identification
from rigctl.iteration.identify import IdentifySettings
from tests.iteration_support import EXAMPLE_TARGET

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


@pytest.fixture(scope="module")
def default_rig():
    return load_rig_config(env={})


@pytest.fixture(scope="module")
def frf_file(default_rig, tmp_path_factory):
    ident = identify_rig(
        default_rig,
        IdentifySettings.from_config(default_rig.iteration.identify),
        handle_signals=False,
    )
    p = tmp_path_factory.mktemp("frf") / "frf.mcap"
    save_identification(p, ident)
    return p


def _run(rig, target, frf, session, on_event=None, **changes):
    s = IterationSettings.from_config(rig.iteration, **{"max_iterations": 5, **changes})
    return run_session(
        rig,
        target,
        session,
        settings=s,
        frf_path=frf,
        on_event=on_event,
        play_options={"handle_signals": False},
    )


def _with_vehicle(monkeypatch, vehicle):
    """The iteration's vehicle model from ``vehicle``; the sim keeps the true one."""
    from rigctl.iteration import run as run_module

    real = run_module._iterator

    def iterator(rig, frf, target, settings, **kw):
        return real(rig.model_copy(update={"vehicle": vehicle}), frf, target, settings, **kw)

    monkeypatch.setattr(run_module, "_iterator", iterator)


def test_half_amplitude_road_meets_3_percent_within_5_iterations(default_rig, frf_file, tmp_path):
    t = read_time_history(EXAMPLE_TARGET, "/target")
    d = read_time_history(EXAMPLE_TARGET, "/drive")
    half = tmp_path / "half.mcap"
    write_mcap(
        half,
        {
            "/target": t.replace(samples=0.5 * t.samples),
            "/drive": d.replace(samples=0.5 * d.samples),
        },
    )
    res = _run(default_rig, half, frf_file, tmp_path / "s")
    assert res.converged
    assert res.iterations <= 5
    assert all(v <= 3.0 for v in res.rms_error_pct.values()), res.rms_error_pct


def test_the_improved_updates_beat_the_classic_one_and_newton_beats_them_all(
    default_rig, frf_file, tmp_path
):
    updates = ("classic", "anderson", "newton")
    runs = {
        u: _run(default_rig, EXAMPLE_TARGET, frf_file, tmp_path / u, update=u, initial_drive="frf")
        for u in updates
    }
    # Same first drive, same rig: the first iterations agree exactly.
    firsts = [r.history[0]["rms_error_pct"] for r in runs.values()]
    assert all(f == firsts[0] for f in firsts)
    worst = {u: max(r.rms_error_pct.values()) for u, r in runs.items()}
    # Re-fitting the model at the test level and mixing the last two
    # iterations is well ahead of the fixed FRF after five.
    assert worst["anderson"] < 0.75 * worst["classic"], worst
    assert worst["anderson"] < 4.0, worst
    # The model steps: the goal (3% on both LVDTs within 5 iterations).
    assert worst["newton"] < worst["anderson"], worst
    assert runs["newton"].converged and runs["newton"].iterations <= 5, worst


def test_newton_calibrates_a_vehicle_whose_data_are_off(
    default_rig, frf_file, tmp_path, monkeypatch
):
    # The lab's vehicle data are never exact: stiffnesses 15% high, I_r 15%
    # low, lambda 30% low, tyres 20% stiff, unsprung masses 20% heavy (the
    # one the calibration does not fit). The sim keeps the true vehicle.
    v = default_rig.vehicle
    off = v.model_copy(
        update={
            "stiffness_per_mass": [1.15 * k for k in v.stiffness_per_mass],
            "inertia_ratio": 0.85 * v.inertia_ratio,
            "damping_lambda_s": 0.7 * v.damping_lambda_s,
            "tyre_stiffness_n_m": [1.2 * k for k in v.tyre_stiffness_n_m],
            "unsprung_mass_kg": [1.2 * m for m in v.unsprung_mass_kg],
        }
    )
    _with_vehicle(monkeypatch, off)
    res = _run(default_rig, EXAMPLE_TARGET, frf_file, tmp_path / "s", update="newton")
    calibrations = [n for n in res.notices if "vehicle model calibrated" in n]
    assert len(calibrations) == 2, res.notices
    # The calibration undoes the error: front stiffness x ~0.87 = 1/1.15.
    assert "front stiffness x0.8" in calibrations[0], calibrations[0]
    assert res.converged and res.iterations <= 5, res.rms_error_pct


@pytest.mark.parametrize("scale", [0.5, 1.8])
def test_newton_plays_no_model_step_its_calibration_does_not_earn(
    default_rig, frf_file, tmp_path, monkeypatch, scale
):
    # The configured stiffnesses x0.5 (x1.8): beyond the calibration's bound.
    # Before the guard, x0.5's model step took the error from 36.7 to 71.9%.
    v = default_rig.vehicle
    _with_vehicle(
        monkeypatch,
        v.model_copy(update={"stiffness_per_mass": [scale * k for k in v.stiffness_per_mass]}),
    )
    res = _run(
        default_rig, EXAMPLE_TARGET, frf_file, tmp_path / "s", update="newton", max_iterations=4
    )
    worst = [max(h["rms_error_pct"].values()) for h in res.history]
    assert all(b <= a for a, b in pairwise(worst)), worst
    assert not any(h["next_step"] == "model" for h in res.history)
    refusals = [
        n
        for n in res.notices
        if "not played: the model step (its calibration is "
        "not trusted: at the calibration bound" in n
    ]
    assert len(refusals) == 2, res.notices  # both model steps, each with its reason
    bound = "x1.500" if scale < 1 else "x0.667"
    assert f"middle stiffness {bound}" in refusals[0] and f"rear stiffness {bound}" in refusals[0]
    assert "fit residual" in refusals[0] and "above the limit 15%" in refusals[0]
    if scale > 1:
        assert "negative hardening on the middle spring" in refusals[0]


@pytest.mark.parametrize(("scale", "bound"), [(0.5, "x0.667"), (1.8, "x1.500")])
def test_a_sim_vehicle_far_from_the_configured_one_gets_no_model_step(
    default_rig, tmp_path, scale, bound
):
    # The sim's truth stiffnesses x0.5 (x1.8) against the configured vehicle,
    # the rig identified as it is: the model, told the configured vehicle,
    # cannot fit it within its bound, and no model step is played.
    rig = default_rig.model_validate(
        {
            **default_rig.model_dump(),
            "driver": {
                "name": "sim",
                "settings": {**default_rig.driver.settings, "vehicle": {"stiffness_scale": scale}},
            },
        }
    )
    ident = identify_rig(
        rig, IdentifySettings.from_config(rig.iteration.identify), handle_signals=False
    )
    frf = tmp_path / "frf.mcap"
    save_identification(frf, ident)
    res = _run(rig, EXAMPLE_TARGET, frf, tmp_path / "newton", update="newton", max_iterations=4)
    assert not any(h["next_step"] == "model" for h in res.history)
    refusals = [
        n
        for n in res.notices
        if "not played: the model step (its calibration is "
        "not trusted: at the calibration bound" in n
    ]
    assert len(refusals) == 2, res.notices
    for msg in refusals:
        for f in ("front", "middle", "rear"):
            assert f"{f} stiffness {bound}" in msg, msg
        assert "fit residual" in msg and "above the limit 15%" in msg
    # The model changed nothing: up to the first step that needs two played
    # pairs (the secant one), what was played is what the data-driven update
    # (Anderson) plays on its own.
    alone = _run(
        rig, EXAMPLE_TARGET, frf, tmp_path / "anderson", update="anderson", max_iterations=4
    )
    worst = [max(h["rms_error_pct"].values()) for h in res.history]
    alone_worst = [max(h["rms_error_pct"].values()) for h in alone.history]
    np.testing.assert_allclose(worst[:2], alone_worst[:2], rtol=1e-9)
    assert worst[1] < 0.8 * worst[0]
    # and then the secant step does no worse than Anderson alone (x0.5:
    # 3.9 against 5.8% at iteration 4; x1.8: 12.8 against 12.8%)
    assert worst[-1] <= 1.02 * alone_worst[-1], (worst, alone_worst)
    if scale < 1:
        assert all(b <= a for a, b in pairwise(worst)), worst
    # (x1.8: the target needs some 250 m/s^2 of the rear post against its
    # 60 m/s^2 limit; the clipped Anderson step of iteration 2 plays worse
    # than the FRF predicts it and the divergence guard goes back. That is
    # the update's, not the model's.)


def test_lvdt_offsets_at_ride_height_are_zeroed_away(default_rig, frf_file, tmp_path):
    from rigctl.iteration import resume_session

    def rig_with(offset_m):
        sensors = {c: {"offset": offset_m} for c in ("front_lvdt", "middle_lvdt", "rear_lvdt")}
        return default_rig.model_validate(
            {
                **default_rig.model_dump(),
                "driver": {
                    "name": "sim",
                    "settings": {**default_rig.driver.settings, "sensors": sensors},
                },
            }
        )

    runs = {
        mm: _run(
            rig_with(mm / 1e3),
            EXAMPLE_TARGET,
            frf_file,
            tmp_path / f"s{mm}",
            max_iterations=3,
            tolerance_pct=0.1,
        )
        for mm in (0, 10, 20)
    }
    errors = {mm: [list(h["rms_error_pct"].values()) for h in r.history] for mm, r in runs.items()}
    for mm in (10, 20):
        np.testing.assert_allclose(errors[mm], errors[0], atol=0.01)
        zero = json.loads((tmp_path / f"s{mm}" / "session.json").read_text())["zero"]
        for c in ("front_lvdt", "middle_lvdt", "rear_lvdt"):
            assert zero["channels"][c]["mean"] == pytest.approx(mm / 1e3, abs=5e-6)
        assert runs[mm].zero == zero
    # Without the zeroing the newton model cubes the offset: the result moves.
    raw = _run(
        rig_with(0.02),
        EXAMPLE_TARGET,
        frf_file,
        tmp_path / "raw",
        max_iterations=3,
        tolerance_pct=0.1,
        zero_s=0.0,
    )
    assert raw.zero is None
    assert abs(max(raw.history[-1]["rms_error_pct"].values()) - max(errors[0][-1])) > 0.3
    # A resumed session reuses its zeroing: nothing is read at rest again.
    events = []
    more = resume_session(
        tmp_path / "s20",
        max_iterations=4,
        on_event=lambda kind, data: events.append(kind),
        play_options={"handle_signals": False},
    )
    assert "zero" not in events and more.zero == runs[20].zero and more.iterations == 4
