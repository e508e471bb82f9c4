"""Drive updates on synthetic plants: exact linear systems and a saturating one."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rigctl.dsp.excitation import generate_excitation
from rigctl.dsp.frf import FrequencyResponse, estimate_frf
from rigctl.dsp.inverse import invert_frf
from rigctl.dsp.metrics import rms_error_pct
from rigctl.dsp.update import (
    AdaptiveUpdater,
    band_gains,
    correction_filter,
    drive_correction,
    initial_drive,
    update_drive,
)
from rigctl.errors import InputError, SignalError
from rigctl.signals import TimeHistory

FS = 200.0
DRIVES = ("middle_drive", "rear_drive")
RESPONSES = ("middle_lvdt", "rear_lvdt")


@pytest.fixture
def plant_system(modal_system_class):
    """Trailer-like 2x2: close bounce and pitch modes plus a hop mode, at 200 Hz."""
    return modal_system_class(
        FS,
        [(1.6, 0.2), (2.1, 0.15), (9.0, 0.3)],
        [[1.0, 0.5, 0.3], [0.7, -1.0, 0.2]],
        [[1.0, 0.4, 0.5], [0.6, -0.9, 0.4]],
    )


def _true_drive(seconds=60.0, seed=5):
    """A road-like drive with quiet lead-in and lead-out (2 s and 4 s), so the
    target it makes starts and ends at rest: every part of it is reachable."""
    d = generate_excitation(DRIVES, sample_rate_hz=FS, duration_s=seconds, rms_m=0.01,
                            band_hz=(0.5, 15.0), seed=seed).drive.samples  # fmt: skip
    return np.vstack([np.zeros((400, 2)), d, np.zeros((800, 2))])


def _exact_frf(system, n=2048):
    f = np.fft.rfftfreq(n, 1 / FS)
    return FrequencyResponse(f, system.frf(f), np.ones((2, f.size)), DRIVES, RESPONSES)


def test_initial_drive_from_the_exact_frf_reproduces_a_linear_target(plant_system):
    target = plant_system.simulate(_true_drive())
    inv = invert_frf(_exact_frf(plant_system), regularisation=1e-4, band_hz=(0.2, 30.0))
    tgt = TimeHistory(FS, RESPONSES, target)
    drive = initial_drive(tgt, inv)
    assert isinstance(drive, TimeHistory) and drive.names == DRIVES
    assert drive.channels[0].kind == "setpoint"
    err = rms_error_pct(target, plant_system.simulate(drive.samples))
    assert np.all(err < 1.0)
    # A drive is a drive: same result from plain arrays.
    assert np.allclose(initial_drive(target, inv, FS), drive.samples)


def test_update_is_linear_in_gain_and_zero_error_changes_nothing(plant_system):
    inv = invert_frf(_exact_frf(plant_system), band_hz=(0.2, 30.0))
    rng = np.random.default_rng(0)
    d = rng.standard_normal((4000, 2)) * 1e-3
    t = rng.standard_normal((4000, 2)) * 1e-3
    assert np.array_equal(update_drive(d, t, t, inv, fs_hz=FS), d)
    full = drive_correction(t, inv, FS, gain=1.0)
    assert np.allclose(drive_correction(t, inv, FS, gain=0.5), 0.5 * full)
    only_middle = drive_correction(t, inv, FS, gain=[1.0, 0.0])
    assert np.allclose(only_middle[:, 0], full[:, 0]) and np.all(only_middle[:, 1] == 0)
    shaped = np.ones((2, inv.freq_hz.size))
    shaped[:, inv.freq_hz > 5] = 0.0
    C = correction_filter(inv, shaped)
    assert np.all(C[:, :, inv.freq_hz > 5] == 0)
    assert np.array_equal(C[:, :, inv.freq_hz <= 5], inv.H_inv[:, :, inv.freq_hz <= 5])
    new = update_drive(d, t, np.zeros_like(t), inv, gain=0.8, fs_hz=FS)
    assert np.allclose(new - d, 0.8 * full)


def test_time_histories_are_matched_by_name_and_a_drive_comes_back(plant_system):
    inv = invert_frf(_exact_frf(plant_system), band_hz=(0.2, 30.0))
    n = 2000
    drive = TimeHistory(FS, DRIVES, np.zeros((n, 2)))
    target = TimeHistory(FS, RESPONSES, np.ones((n, 2)) * 1e-3)
    rec = TimeHistory(FS, ("rear_lvdt", "middle_accel", "middle_lvdt"), np.zeros((n, 3)))
    new = update_drive(drive, target, rec, inv)
    assert isinstance(new, TimeHistory) and new.names == DRIVES
    with pytest.raises(SignalError, match="response has no channel 'middle_lvdt'"):
        update_drive(drive, target, rec.select(["rear_lvdt"]), inv)
    with pytest.raises(SignalError, match="lengths differ"):
        update_drive(drive, target, rec.slice(0, 1.0), inv)
    with pytest.raises(SignalError, match="sampled at"):
        update_drive(drive, target, rec, inv, fs_hz=100.0)


def test_bad_gains_are_refused(plant_system):
    inv = invert_frf(_exact_frf(plant_system))
    with pytest.raises(InputError, match="one per drive"):
        correction_filter(inv, [1.0, 1.0, 1.0])
    with pytest.raises(InputError, match=r"within \[0, 2\]"):
        correction_filter(inv, 3.0)
    with pytest.raises(InputError, match="min_gain"):
        AdaptiveUpdater(_exact_frf(plant_system), min_gain=0.0)
    with pytest.raises(InputError, match="model_data"):
        AdaptiveUpdater(_exact_frf(plant_system), model_data="broyden")
    with pytest.raises(InputError, match="needs a FrequencyResponse"):
        AdaptiveUpdater(inv)


def _identify(plant, level_m=0.002, seconds=300.0):
    exc = generate_excitation(DRIVES, sample_rate_hz=FS, duration_s=seconds, rms_m=level_m,
                              band_hz=(0.2, 20.0), seed=1)  # fmt: skip
    x = exc.drive.samples
    return estimate_frf(x, plant(x), FS, segment_length=2048, input_names=DRIVES,
                        output_names=RESPONSES)  # fmt: skip


def _iterate(plant, frf, target, updater_kwargs, n_iter, options):
    """RMS error (max over channels, %) of responses 1..n_iter."""
    if updater_kwargs is None:
        inv = invert_frf(frf, **options)
        drive = initial_drive(target, inv, FS)
    else:
        up = AdaptiveUpdater(frf, gain=0.8, **updater_kwargs, **options)
        drive = up.initial_drive(target, FS)
    errors = []
    for _ in range(n_iter):
        response = plant(drive)
        errors.append(float(rms_error_pct(target, response).max()))
        if updater_kwargs is None:
            drive = update_drive(drive, target, response, inv, gain=0.8, fs_hz=FS)
        else:
            drive = up.update(drive, target, response, FS)
    return np.array(errors)


def test_classic_iteration_converges_to_the_noise_floor_on_a_linear_plant(
    plant_system, saturating_plant_class
):
    plant = saturating_plant_class(plant_system, saturation=1e6, noise_std=0.0, seed=2)
    target = plant(_true_drive())
    noisy = saturating_plant_class(plant_system, saturation=1e6, noise_std=5e-5, seed=3)
    frf = _identify(noisy)
    errors = _iterate(noisy, frf, target, None, 5, {"band_hz": (0.2, 20.0),
                                                   "regularisation": 1e-2})  # fmt: skip
    floor = 100 * 5e-5 / np.sqrt(np.mean(target**2, axis=0)).min()
    assert errors[0] < 5.0
    assert errors[-1] < 2.5 * floor
    assert np.all(np.diff(errors[:3]) < 0)


def test_adaptive_update_beats_the_classic_update_on_a_saturating_plant(
    plant_system, saturating_plant_class
):
    # A softening specimen: tanh saturation at the linear response's RMS, so
    # at the test level it has ~35 % less gain than identified at 2 mm.
    linear_rms = np.sqrt(np.mean(plant_system.simulate(_true_drive()) ** 2))
    clean = saturating_plant_class(plant_system, linear_rms, 0.0, seed=2)
    target = clean(_true_drive())
    noise = 0.005 * np.sqrt(np.mean(target**2))
    options = {"band_hz": (0.2, 20.0), "regularisation": 1e-2}
    frf = _identify(saturating_plant_class(plant_system, linear_rms, noise, seed=3))
    runs = {
        name: _iterate(
            saturating_plant_class(plant_system, linear_rms, noise, seed=4),
            frf,
            target,
            kwargs,
            10,
            options,
        )
        for name, kwargs in (
            ("classic", None),
            ("model", {"adapt_gain": False}),
            ("adaptive", {}),
        )
    }
    classic, model, adaptive = runs["classic"], runs["model"], runs["adaptive"]

    def iterations_to(errors, goal):
        hit = np.flatnonzero(errors <= goal)
        return int(hit[0]) + 1 if hit.size else None

    # Measured: classic 17.3 -> 2.6 %, model update alone 17.3 -> 2.0 %,
    # model update and band gains 17.3 -> 1.65 % after 10 responses; 3 % is
    # reached at response 9 (classic) and 7 (adaptive).
    assert adaptive[-1] < 0.8 * classic[-1]
    assert model[-1] < 0.9 * classic[-1]
    assert iterations_to(adaptive, 3.0) <= iterations_to(classic, 3.0) - 1
    assert np.all(adaptive[1:6] < classic[1:6])


def test_band_gains_blend_smoothly_into_the_default():
    f = np.linspace(0.0, 50.0, 5001)
    g = band_gains(f, [(1.0, 3.0, 0.4), (20.0, 30.0, 0.0)], default=0.8, edge_octaves=0.5)
    assert np.all(g[(f >= 1) & (f <= 3)] == pytest.approx(0.4))
    assert np.all(g[(f >= 20) & (f <= 30)] == 0)
    assert np.all(g[(f > 3 * np.sqrt(2)) & (f < 20 / np.sqrt(2))] == pytest.approx(0.8))
    # steepest step: gain change 0.4 over the raised cosine at 1 / sqrt(2) Hz
    bound = 0.4 * (np.pi / 2) / (np.sqrt(0.5) * np.log(2) * 0.5) * 0.01
    assert np.max(np.abs(np.diff(g))) < bound
    with pytest.raises(InputError, match="a gain band is"):
        band_gains(f, [(1.0, 2.0)])


def test_model_update_learns_a_gain_change_in_one_iteration(plant_system, modal_system_class):
    # The specimen at the test level has half the stiffness-free gain it was
    # identified with: a linear plant, so the operating-level H1 is exact.
    frf = _exact_frf(plant_system)
    target = plant_system.simulate(_true_drive())

    def half(drive):
        return 0.5 * plant_system.simulate(drive)

    options = {"band_hz": (0.2, 20.0), "regularisation": 1e-3}
    up = AdaptiveUpdater(frf, gain=1.0, adapt_gain=False, **options)
    d1 = up.initial_drive(target, FS)
    r1 = half(d1)
    assert rms_error_pct(target, r1).min() == pytest.approx(50.0, abs=2.0)
    d2 = up.update(d1, target, r1, FS)
    rich = (frf.freq_hz > 0.6) & (frf.freq_hz < 12.0)
    ratio = up.model.H[:, :, rich] / frf.H[:, :, rich]
    assert np.median(np.abs(ratio - 0.5)) < 0.01
    # Newton-like: the second response is close, the classic one only halves the error.
    classic = update_drive(d1, target, r1, invert_frf(frf, **options), gain=1.0, fs_hz=FS)
    err_adaptive = rms_error_pct(target, half(d2)).max()
    err_classic = rms_error_pct(target, half(classic)).max()
    assert err_classic == pytest.approx(25.0, abs=2.0)
    assert err_adaptive < 5.0
    json.dumps(up.history)
    assert up.history[0]["iteration"] == 1 and 0 < up.history[0]["model_trust"] <= 1


def test_secant_model_data_is_measured_too(plant_system, saturating_plant_class):
    # The "delta" variant (module docstring): lower final error, not monotone.
    linear_rms = np.sqrt(np.mean(plant_system.simulate(_true_drive()) ** 2))
    target = saturating_plant_class(plant_system, linear_rms, 0.0, seed=2)(_true_drive())
    noise = 0.005 * np.sqrt(np.mean(target**2))
    options = {"band_hz": (0.2, 20.0), "regularisation": 1e-2}
    frf = _identify(saturating_plant_class(plant_system, linear_rms, noise, seed=3))
    plant = saturating_plant_class(plant_system, linear_rms, noise, seed=4)
    delta = _iterate(plant, frf, target, {"model_data": "delta", "adapt_gain": False}, 10, options)
    plant = saturating_plant_class(plant_system, linear_rms, noise, seed=4)
    classic = _iterate(plant, frf, target, None, 10, options)
    assert delta[-1] < 0.6 * classic[-1]
    assert delta[3] < 0.6 * classic[3]
    assert np.any(np.diff(delta) > 0)  # the excursion the docstring warns about
    with pytest.raises(SignalError, match="changed length"):
        up = AdaptiveUpdater(frf, **options)
        d = up.initial_drive(target, FS)
        up.update(d, target, target, FS)
        up.update(d[:-10], target[:-10], target[:-10], FS)
