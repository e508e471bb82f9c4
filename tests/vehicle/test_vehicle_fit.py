"""Fitting I_r, k_i/m and lambda to laboratory drives and deflections: data
simulated with known parameters plus noise, the fit recovers them."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from rigctl.errors import ModelError
from rigctl.signals import TimeHistory
from rigctl.vehicle import PitchPlaneModel, fit_lab_response, fit_lab_time_histories, simulate

FS = 100.0
NOISE = 0.02  # measurement noise, fraction of the deflection RMS
# the stated tolerance: parameters within 1.5 % with 2 % noise on a 60 s record
TOLERANCE = 0.015


def _lab_record(params, seconds=60.0, seed=3, noise=NOISE):
    n = int(seconds * FS)
    rng = np.random.default_rng(seed)
    sos = scipy.signal.butter(4, [0.3, 8.0], btype="band", fs=FS, output="sos")
    drives = scipy.signal.sosfilt(sos, rng.standard_normal((n, 2)), axis=0) * 0.01
    wheels = np.column_stack([np.zeros(n), drives])
    clean = simulate(PitchPlaneModel(params), wheels, FS).deflections
    noisy = clean + noise * clean.std(axis=0) * rng.standard_normal(clean.shape)
    return drives, noisy


def _assert_recovered(found, truth, tol):
    assert found.inertia_ratio == pytest.approx(truth.inertia_ratio, rel=tol)
    np.testing.assert_allclose(found.stiffness_per_mass, truth.stiffness_per_mass, rtol=tol)
    assert found.damping_lambda_s == pytest.approx(truth.damping_lambda_s, rel=tol)


def test_fit_from_table2_recovers_table3(table2, table3):
    # the paper's step: start from the modal-test parameters, fit to lab data
    drives, deflections = _lab_record(table3)
    result = fit_lab_response(drives, deflections[:, 1:], FS, table2)
    assert result.success
    _assert_recovered(result.parameters, table3, TOLERANCE)
    # the residual is the noise, down from a poor start
    assert max(result.relative_rms_error) == pytest.approx(NOISE, rel=0.1)
    assert min(result.initial_relative_rms_error) > 0.3
    assert result.parameters.alpha == table2.alpha  # geometry kept


def test_fit_with_equal_tandem_and_front_deflection(coupled):
    truth = coupled.with_values(stiffness_per_mass=(40.0, 47.0, 47.0))
    drives, deflections = _lab_record(truth, seed=5)
    start = truth.with_values(
        inertia_ratio=0.17, stiffness_per_mass=(36.0, 50.0, 50.0), damping_lambda_s=0.015
    )
    result = fit_lab_response(
        drives,
        deflections,
        FS,
        start,
        equal_tandem=True,
        deflection_axles=("front", "middle", "rear"),
    )
    k = result.parameters.stiffness_per_mass
    assert k[1] == k[2]
    _assert_recovered(result.parameters, truth, TOLERANCE)


def test_fit_keeps_damping_when_asked(table3):
    drives, deflections = _lab_record(table3, noise=0.0, seconds=30.0)
    start = table3.with_values(inertia_ratio=0.15, damping_lambda_s=0.02)
    result = fit_lab_response(drives, deflections[:, 1:], FS, start, fit_damping=False)
    assert result.parameters.damping_lambda_s == 0.02


def test_fit_from_time_histories_with_settling(table3, table2):
    drives, deflections = _lab_record(table3, seconds=40.0)
    drive = TimeHistory(FS, ["middle_drive", "rear_drive"], drives)
    response = TimeHistory(FS, ["front_lvdt", "middle_lvdt", "rear_lvdt"], deflections)
    result = fit_lab_time_histories(drive, response, table2, settle_s=2.0)
    _assert_recovered(result.parameters, table3, 0.02)
    with pytest.raises(ModelError, match="response has no channel 'middle_lvdt'"):
        fit_lab_time_histories(drive, response.select(["front_lvdt"]), table2)
    with pytest.raises(ModelError, match="sample rates differ"):
        fit_lab_time_histories(drive.resample(50.0), response, table2)
    with pytest.raises(ModelError, match="does not start with front_, middle_ or rear_"):
        fit_lab_time_histories(
            drive,
            response.rename({"rear_lvdt": "x_lvdt"}),
            table2,
            response_channels=("middle_lvdt", "x_lvdt"),
        )


@pytest.mark.parametrize(
    ("drives", "deflections", "kwargs", "match"),
    [
        (np.zeros((100, 3)), np.ones((100, 2)), {}, r"drives must have shape \(n_samples, 2\)"),
        (np.ones((100, 2)), np.ones((90, 2)), {}, r"deflections must have shape \(100, 2\)"),
        (np.ones((100, 2)), np.zeros((100, 2)), {}, r"identically zero"),
        (np.ones((100, 2)), np.ones((100, 2)), {"settle_s": 5.0}, r"too short to fit"),
        (np.ones((100, 2)), np.ones((100, 2)), {"settle_s": -1.0}, r"settle_s must be"),
        (
            np.ones((100, 2)),
            np.ones((100, 2)),
            {"deflection_axles": ("mid", "rear")},
            r"deflection_axles must be distinct names",
        ),
        (np.full((100, 2), np.nan), np.ones((100, 2)), {}, r"must be finite"),
    ],
)
def test_bad_fit_inputs(table3, drives, deflections, kwargs, match):
    with pytest.raises(ModelError, match=match):
        fit_lab_response(drives, deflections, FS, table3, **kwargs)


def test_zero_damping_start_is_refused(table3):
    with pytest.raises(ModelError, match="initial damping_lambda_s must be > 0"):
        fit_lab_response(
            np.ones((100, 2)), np.ones((100, 2)), FS, table3.with_values(damping_lambda_s=0.0)
        )
