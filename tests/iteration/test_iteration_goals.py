"""Iteration on the default simulated rig (nonlinear, sensor noise) with the
shipped example target: what it reaches, measured, not timed.

The default update (``newton``) meets the issue's goal on the shipped target
(tests/cli/test_iterate.py runs it through the command line); these tests
pin the rest: the same road at half the amplitude converges within 5
iterations; on the full target the adaptive and describing-function updates
are well ahead of the classic one, the Anderson-mixed describing update
ahead of both, and the Newton steps on the calibrated vehicle model ahead of
all of them, also when the configured vehicle data are 15-20% off.
"""

from __future__ import annotations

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
    ident = identify_rig(default_rig, IdentifySettings.from_config(
        default_rig.iteration.identify), handle_signals=False)
    p = tmp_path_factory.mktemp("frf") / "frf.mcap"
    save_identification(p, ident)
    return p


def _run(rig, target, frf, session, **changes):
    s = IterationSettings.from_config(rig.iteration, max_iterations=5, **changes)
    return run_session(rig, target, session, settings=s, frf_path=frf,
                       play_options={"handle_signals": False})


def test_half_amplitude_road_meets_3_percent_within_5_iterations(default_rig, frf_file,
                                                                  tmp_path):
    t = read_time_history(EXAMPLE_TARGET, "/target")
    d = read_time_history(EXAMPLE_TARGET, "/drive")
    half = tmp_path / "half.mcap"
    write_mcap(half, {"/target": t.replace(samples=0.5 * t.samples),
                      "/drive": d.replace(samples=0.5 * d.samples)})
    res = _run(default_rig, half, frf_file, tmp_path / "s")
    assert res.converged
    assert res.iterations <= 5
    assert all(v <= 3.0 for v in res.rms_error_pct.values()), res.rms_error_pct


def test_the_improved_updates_beat_the_classic_one_and_newton_beats_them_all(
        default_rig, frf_file, tmp_path):
    updates = ("classic", "adaptive", "describing", "anderson", "newton")
    runs = {u: _run(default_rig, EXAMPLE_TARGET, frf_file, tmp_path / u, update=u,
                    initial_drive="frf") for u in updates}
    # Same first drive, same rig: the first iterations agree exactly.
    firsts = [r.history[0]["rms_error_pct"] for r in runs.values()]
    assert all(f == firsts[0] for f in firsts)
    worst = {u: max(r.rms_error_pct.values()) for u, r in runs.items()}
    for u in ("adaptive", "describing"):
        assert worst[u] < 0.75 * worst["classic"] and worst[u] < 6.0, worst
    # The describing re-fit acts from iteration 1's pair on (the secant needs two).
    second = {u: max(runs[u].history[1]["rms_error_pct"].values())
              for u in ("adaptive", "describing")}
    assert second["describing"] < 0.85 * second["adaptive"], second
    # Mixing the last two iterations is ahead of both after five.
    assert worst["anderson"] < min(worst["adaptive"], worst["describing"]), worst
    assert worst["anderson"] < 4.0, worst
    # The model steps: the goal (3% on both LVDTs within 5 iterations).
    assert worst["newton"] < worst["anderson"], worst
    assert runs["newton"].converged and runs["newton"].iterations <= 5, worst


def test_newton_calibrates_a_vehicle_whose_data_are_off(default_rig, frf_file, tmp_path):
    # The lab's vehicle data are never exact: stiffnesses 15% high, I_r 15%
    # low, lambda 30% low, tyres 20% stiff, unsprung masses 20% heavy (the
    # one the calibration does not fit). The sim keeps the true vehicle.
    v = default_rig.vehicle
    off = v.model_copy(update={
        "stiffness_per_mass": [1.15 * k for k in v.stiffness_per_mass],
        "inertia_ratio": 0.85 * v.inertia_ratio, "damping_lambda_s": 0.7 * v.damping_lambda_s,
        "tyre_stiffness_n_m": [1.2 * k for k in v.tyre_stiffness_n_m],
        "unsprung_mass_kg": [1.2 * m for m in v.unsprung_mass_kg]})
    from rigctl.iteration import run as run_module

    real = run_module._iterator

    def with_wrong_vehicle(rig, frf, target, settings):
        return real(rig.model_copy(update={"vehicle": off}), frf, target, settings)

    run_module._iterator = with_wrong_vehicle
    try:
        res = _run(default_rig, EXAMPLE_TARGET, frf_file, tmp_path / "s", update="newton")
    finally:
        run_module._iterator = real
    calibrations = [n for n in res.notices if "vehicle model calibrated" in n]
    assert len(calibrations) == 2, res.notices
    # The calibration undoes the error: front stiffness x ~0.87 = 1/1.15.
    assert "front stiffness x0.8" in calibrations[0], calibrations[0]
    assert res.converged and res.iterations <= 5, res.rms_error_pct
