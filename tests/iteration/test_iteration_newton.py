"""Newton steps on the calibrated vehicle model (rigctl/iteration/updates/newton.py)
on a synthetic rig whose truth is known: the trailer-on-the-rig model with
other parameters than the configured ones, a servo lag, hardening springs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rigctl.config import load_rig_config
from rigctl.dsp.filtering import apply_frequency_response, fade_ends
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.metrics import band_rms_error_pct
from rigctl.errors import InputError
from rigctl.iteration.guard import predicted_error_pct
from rigctl.iteration.update import DriveIterator, IterationSettings
from rigctl.iteration.updates.newton import (
    FACTOR_BOUND,
    FACTOR_NAMES,
    Calibration,
    NewtonModel,
    suspension_lvdts,
)
from rigctl.signals import Channel, TimeHistory
from rigctl.vehicle.onrig import RigVehicleModel
from tests.iteration_support import DRIVES, band_limited_noise, band_limited_target

FS = 200.0
LVDTS3 = ("front_lvdt", "middle_lvdt", "rear_lvdt")
POSTS = ("middle_actuator", "rear_actuator")
#: The true vehicle on the configured one: stiffnesses, I_r, lambda, tyres.
TRUE_FACTORS = (1.1, 1.05, 1.12, 0.9, 1.3, 0.85)
#: The true hardening (m^-2): extra tension k_i c_i x_i^3.
TRUE_HARDENING = np.array([80.0, 120.0, 100.0])
OPTS = {
    "method": "tikhonov",
    "regularisation": 1e-3,
    "condition_limit": 1e3,
    "band_hz": (0.3, 40.0),
}


def _actuator(f: np.ndarray) -> np.ndarray:
    """The posts' servo: 30 Hz first-order lag and 2 ms delay, no cross-talk."""
    a = np.exp(-2j * np.pi * f * 0.002) / (1 + 1j * f / 30.0)
    out = np.zeros((2, 2, f.size), dtype=complex)
    out[0, 0] = out[1, 1] = a
    return out


@pytest.fixture(scope="module")
def configured():
    return RigVehicleModel.from_config(load_rig_config(env={}).vehicle)


@pytest.fixture(scope="module")
def truth(configured):
    v = np.asarray(TRUE_FACTORS)
    return replace(
        configured,
        spring_n_m=configured.spring_n_m * v[:3],
        inertia_ratio=configured.inertia_ratio * v[3],
        damping_lambda_s=configured.damping_lambda_s * v[4],
        tyre_n_m=configured.tyre_n_m * v[5],
    )


@pytest.fixture(scope="module")
def frf(truth):
    """What an identification gives: the drives to the LVDTs and the posts."""
    f = np.arange(0.0, FS / 2 + 1e-9, 0.125)
    a = _actuator(f)
    h = np.concatenate([np.einsum("oaf,aif->oif", truth.post_response(f), a), a])
    return FrequencyResponse(f, h, np.ones((5, f.size)), DRIVES, (*LVDTS3, *POSTS))


def _play(truth, drive: np.ndarray, hardening=TRUE_HARDENING) -> np.ndarray:
    """The three deflections (m) for a drive (m): ``r = H d + G n(r)`` by
    fixed-point passes (a contraction at these levels)."""

    def h(f):  # evaluated exactly on the record's own lines
        return np.einsum("oaf,aif->oif", truth.post_response(f), _actuator(f))

    linear = apply_frequency_response(drive, FS, h)
    g = truth.tension_response
    r = linear
    for _ in range(200):
        n = truth.spring_n_m * hardening * r**3
        r_new = linear + apply_frequency_response(n - n.mean(axis=0), FS, g)
        if np.max(np.abs(r_new - r)) < 1e-10:
            return r_new
        r = r + 0.5 * (r_new - r)  # relaxed: the body modes amplify the springs' feedback
    raise AssertionError("the synthetic rig's fixed point did not converge")


def _noise_drive(rms_m: float, seconds: float = 32.0, seed: int = 3) -> np.ndarray:
    x = band_limited_noise(FS, seconds, (0.3, 20.0), seed)
    # Faded to rest, then 4 s at rest at each end (a target's lead-in and
    # lead-out): the response rings down inside the record.
    x = fade_ends(rms_m * x / x.std(axis=0), round(FS))
    rest = np.zeros((round(4 * FS), 2))
    return np.concatenate([rest, x, rest])


def _model(configured, frf, target_names=("middle_lvdt", "rear_lvdt")):
    return NewtonModel(
        configured,
        frf,
        drive_channels=DRIVES,
        actuator_channels=POSTS,
        lvdts=LVDTS3,
        target_channels=target_names,
        fs_hz=FS,
        inverse_options=OPTS,
    )


def _below(x: np.ndarray, f_hz: float) -> np.ndarray:
    """``x`` without its content above ``f_hz``."""
    spec = np.fft.rfft(x, axis=0)
    spec[np.fft.rfftfreq(x.shape[0], 1 / FS) > f_hz] = 0
    return np.fft.irfft(spec, n=x.shape[0], axis=0)


def _rms_pct(t: np.ndarray, r: np.ndarray) -> np.ndarray:
    t, r = t - t.mean(0), r - r.mean(0)
    return 100 * np.sqrt(((t - r) ** 2).mean(0) / (t**2).mean(0))


def test_calibration_recovers_the_vehicle_and_its_springs(configured, frf, truth):
    model = _model(configured, frf)
    d = _noise_drive(0.012)
    r = _play(truth, d)
    assert np.abs(r[:, 1:]).max() > 0.05  # deep in the springs' progression
    model.add_pair(d, r)
    cal = model.calibrate()
    np.testing.assert_allclose(cal.factors, TRUE_FACTORS, rtol=0.02)
    np.testing.assert_allclose(cal.hardening_per_m2, TRUE_HARDENING, rtol=0.05)
    assert cal.residual_pct < 1.0 and cal.n_pairs == 1
    msg = cal.message(1)
    assert msg.startswith("iteration 1: vehicle model calibrated on 1 pair(s): ")
    assert all(name in msg for name in FACTOR_NAMES)


def test_one_newton_step_lands_on_the_target_of_a_hardening_rig(configured, frf, truth):
    target = band_limited_target(FS, seconds=40.0)
    t = 2.0 * target.samples  # 20 mm RMS, 60 mm peaks: springs up to 2x stiffer
    model = _model(configured, frf)
    d1 = _noise_drive(0.012)
    r1 = _play(truth, d1)
    model.add_pair(d1, r1)
    model.calibrate()
    d2 = model.step(d1, r1, t, r1[:, 1:], gain=1.0)
    # The step corrects up to MODEL_TOP_HZ (16 Hz); the springs' harmonics of
    # the 0.5-8 Hz target above it are left to the Anderson steps after it.
    err = _rms_pct(_below(t, 12.0), _below(_play(truth, d2)[:, 1:], 12.0)).max()
    # The same step without the spring law (a perfect linear model).
    model.hardening = np.zeros(3)
    d2_linear = model.step(d1, r1, t, r1[:, 1:], gain=1.0)
    err_linear = _rms_pct(_below(t, 12.0), _below(_play(truth, d2_linear)[:, 1:], 12.0)).max()
    assert err < 2.0, err
    assert err_linear > 5 * err, (err, err_linear)


def test_the_model_names_what_it_lacks(configured, frf):
    assert suspension_lvdts(["rear_lvdt", "lvdt_x", "front_lvdt"]) == (
        "front_lvdt",
        "lvdt_x",
        "rear_lvdt",
    )
    assert suspension_lvdts(["a", "b", "c"]) == ("a", "b", "c")
    with pytest.raises(
        InputError,
        match=r"one LVDT per suspension .* 2 LVDT channel\(s\): "
        r"middle_lvdt, rear_lvdt",
    ):
        suspension_lvdts(["middle_lvdt", "rear_lvdt"])
    with pytest.raises(
        InputError,
        match=r"matches the middle and rear LVDTs .* the target's "
        r"channels are middle_accel, rear_accel",
    ):
        _model(configured, frf, ("middle_accel", "rear_accel"))
    lvdt_only = frf.select(outputs=list(LVDTS3))
    with pytest.raises(
        InputError,
        match=r"needs the actuator positions in the FRF .* "
        r"middle_actuator, rear_actuator",
    ):
        _model(configured, lvdt_only)
    model = _model(configured, frf)
    with pytest.raises(InputError, match="no pair to calibrate"):
        model.calibrate()
    model.add_pair(np.zeros((400, 2)), np.ones((400, 3)))
    with pytest.raises(InputError, match=r"pairs of different lengths \(400 and 401"):
        model.add_pair(np.zeros((401, 2)), np.ones((401, 3)))


def _lvdt_history(r3: np.ndarray) -> TimeHistory:
    return TimeHistory(FS, [Channel(n, "m", "lvdt") for n in LVDTS3], r3)


def _iterate(it: DriveIterator, truth, n: int):
    d = it.frf_initial_drive()
    steps = []
    for k in range(1, n + 1):
        step = it.step(k, d, _lvdt_history(_play(truth, d.samples)))
        steps.append(step)
        if step.next_drive is None:
            break
        d = step.next_drive
    return steps, d.samples


def test_the_iterator_takes_model_steps_then_anderson_and_replays_identically(
    configured, frf, truth
):
    target = band_limited_target(FS, seconds=40.0)
    target = target.replace(samples=2.0 * target.samples)
    # In band the second model step leaves 0.43% (the rest is below the band):
    # a tolerance below that keeps the iteration going.
    s = IterationSettings(update="newton", tolerance_pct=0.05, model_steps=2)

    def run():
        it = DriveIterator(
            frf,
            target,
            s,
            list(DRIVES),
            vehicle=configured,
            lvdt_channels=LVDTS3,
            actuator_channels=POSTS,
        )
        return _iterate(it, truth, 4)

    steps, last = run()
    calibrated = [
        k
        for k, st in enumerate(steps, 1)
        if any("vehicle model calibrated" in m for m in st.notices)
    ]
    assert calibrated == [1, 2]  # two model steps, then the data-driven updates
    assert [st.next_step for st in steps[:2]] == ["model", "model"]
    assert all(st.next_step != "model" for st in steps[2:])
    errs = [st.worst_rms_error_pct for st in steps]
    assert errs[1] < 0.15 * errs[0], errs
    # What is left is below the correction band: the cubic springs turn the
    # target's 0.5-8 Hz into slow sag too, which the posts cannot undo.
    r = _play(truth, last)[:, 1:]
    t = target.samples
    e = np.fft.rfft((t - t.mean(0)) - (r - r.mean(0)), axis=0)
    f = np.fft.rfftfreq(t.shape[0], 1 / FS)
    below = np.sqrt((np.abs(e[f < 0.3]) ** 2).sum(0) / (np.abs(e) ** 2).sum(0))
    assert np.all(below > 0.75), below
    steps2, last2 = run()
    assert [st.worst_rms_error_pct for st in steps2] == errs and np.array_equal(last, last2)


def test_without_a_vehicle_model_newton_says_so_and_takes_the_data_driven_steps(frf, truth):
    target = band_limited_target(FS, seconds=40.0)
    runs = {}
    for update in ("newton", "anderson"):
        it = DriveIterator(
            frf, target, IterationSettings(update=update, tolerance_pct=0.01), list(DRIVES)
        )
        runs[update] = _iterate(it, truth, 3)
    (steps, _), (steps_a, _) = runs["newton"], runs["anderson"]
    assert any(
        "the newton update needs a model of the vehicle on the rig" in m
        and "no model steps, the data-driven steps from the start" in m
        for m in steps[0].notices
    )
    assert not any("newton" in m for st in steps[1:] for m in st.notices)
    # no model step: the second drive is Anderson's own first (describing)
    # step; from the third on the secant step has two pairs to learn from
    assert steps[0].next_step == steps_a[0].next_step == "describing"
    assert np.array_equal(steps[0].next_drive.samples, steps_a[0].next_drive.samples)
    assert "secant" in [st.next_step for st in steps]
    # and it does better: 0.26% at iteration 3 against Anderson's 0.81%
    assert steps[2].worst_rms_error_pct < 0.5 * steps_a[2].worst_rms_error_pct


def test_a_calibration_names_what_makes_it_untrustworthy():
    peak = (0.03, 0.06, 0.08)  # m, front/middle/rear
    good = Calibration((1.1, 0.95, 1.02, 0.9, 1.3, 0.85), (99.0, 105.0, 97.0), 2.4, 1)
    assert good.problems(peak, residual_limit_pct=15.0) == []
    # A linear spring fitted a little below zero by noise (1.4% softer at 60 mm) is fine.
    assert (
        Calibration((1.0,) * 6, (0.0, -4.0, 2.0), 3.0, 1).problems(peak, residual_limit_pct=15.0)
        == []
    )
    pinned = Calibration(
        (FACTOR_BOUND, 1 / FACTOR_BOUND, 1.0, 0.9, FACTOR_BOUND, 1.0),
        (99.0, -50.0, -200.0),
        28.4,
        1,
    )
    problems = pinned.problems(peak, residual_limit_pct=15.0)
    assert problems[0] == (
        "at the calibration bound (x0.667..x1.5 of the configured vehicle): "
        "front stiffness x1.500, middle stiffness x0.667, lambda x1.500"
    )
    # -50 m^-2 at 60 mm: 18% softer; -200 at 80 mm: the tangent k(1 + 3 c x^2) < 0.
    assert problems[1].startswith(
        "negative hardening on the middle spring (c = -50 m^-2, 18% softer at its 60 mm peak"
    )
    assert problems[2].startswith(
        "negative stiffness: the rear spring's fitted law (c = -200 m^-2)"
    )
    assert problems[3] == "fit residual 28.4% above the limit 15%"
    assert pinned.factors_at_bound() == ["front stiffness", "middle stiffness", "lambda"]


def _first_step(configured, frf, truth, *, target_scale, rig_hardening, model_hardening=None):
    """Iteration 1 on the synthetic rig: the step, the played pair and the
    next drive's response on the rig."""
    target = band_limited_target(FS, seconds=40.0)
    target = target.replace(samples=target_scale * target.samples)
    s = IterationSettings(update="newton", tolerance_pct=0.05, model_steps=2)
    it = DriveIterator(
        frf,
        target,
        s,
        list(DRIVES),
        vehicle=configured,
        lvdt_channels=LVDTS3,
        actuator_channels=POSTS,
    )
    if model_hardening is not None:
        assert it.model_step is not None
        model = it.model_step.model
        calibrate = model.calibrate

        def wrong_springs():  # the calibration, then a spring law the rig has not
            cal = calibrate()
            model.hardening = np.asarray(model_hardening, dtype=float)
            return cal

        model.calibrate = wrong_springs
    d1 = it.frf_initial_drive()
    r1 = _play(truth, d1.samples, rig_hardening)
    step = it.step(1, d1, _lvdt_history(r1))
    played = _play(truth, step.next_drive.samples, rig_hardening)[:, 1:]
    got = band_rms_error_pct(target.samples, played, FS, s.error_band)
    frf_pred = predicted_error_pct(
        it.frf, target.samples, d1.samples, r1[:, 1:], step.next_drive.samples,
        fs_hz=FS, error_band_hz=s.error_band,
    )  # fmt: skip
    return step, got, frf_pred


def test_a_model_step_is_judged_by_the_models_prediction_where_the_frf_misjudges_it(
    configured, frf, truth
):
    # 30 mm RMS of target on springs that harden with the cube: the FRF,
    # linear, predicts the model step's drive an order of magnitude worse
    # than the rig plays it; the calibrated model predicts what it plays.
    step, got, frf_pred = _first_step(
        configured, frf, truth, target_scale=3.0, rig_hardening=TRUE_HARDENING
    )
    assert step.next_step == "model"
    predicted = np.array(list(step.predicted_rms_error_pct.values()))
    np.testing.assert_allclose(predicted, got, rtol=0.15)
    assert got.max() < 0.2 * step.worst_rms_error_pct
    assert np.all(frf_pred > 5 * got), (frf_pred, got)


def test_a_model_that_cannot_predict_its_drive_is_not_played_and_the_frf_step_is(
    configured, frf, truth
):
    # The converse: a linear rig, where the FRF is exact, and a model made to
    # believe in springs five times harder than the default trailer's: its
    # prediction of its own drive does not converge, so the model step is not
    # played; the describing step is, and the rig does what the FRF said.
    step, got, frf_pred = _first_step(
        configured,
        frf,
        truth,
        target_scale=2.0,
        rig_hardening=np.zeros(3),
        model_hardening=5 * TRUE_HARDENING,
    )
    assert step.next_step == "describing"
    msg = next(n for n in step.notices if n.startswith("iteration 1: not played: "))
    assert "the model step (the model's prediction of the drive did not converge" in msg
    np.testing.assert_allclose(list(step.predicted_rms_error_pct.values()), got, rtol=0.15)
    np.testing.assert_allclose(frf_pred, got, rtol=0.15)
    assert got.max() < step.worst_rms_error_pct


def test_the_models_prediction_solves_its_own_spring_law(configured, frf, truth):
    # The prediction of a drive change deep in the springs' progression is
    # what the synthetic rig (its own relaxed fixed point, the true vehicle)
    # does with that drive.
    model = _model(configured, frf)
    d1 = _noise_drive(0.012)
    r1 = _play(truth, d1)
    model.add_pair(d1, r1)
    model.calibrate()
    delta = _noise_drive(0.006, seed=5)
    change = model.predict_change(delta, r1)
    true_change = _play(truth, d1 + delta)[:, 1:] - r1[:, 1:]
    err = np.sqrt(((change - true_change) ** 2).mean(0) / (true_change**2).mean(0))
    assert np.all(err < 0.05), err
