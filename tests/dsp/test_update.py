"""Drive updates on synthetic plants: exact linear systems and a saturating one."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.dsp.excitation import generate_excitation
from rigctl.dsp.frf import FrequencyResponse, estimate_frf
from rigctl.dsp.inverse import invert_frf
from rigctl.dsp.metrics import rms_error_pct
from rigctl.dsp.update import (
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


def _identify(plant, level_m=0.002, seconds=300.0):
    exc = generate_excitation(DRIVES, sample_rate_hz=FS, duration_s=seconds, rms_m=level_m,
                              band_hz=(0.2, 20.0), seed=1)  # fmt: skip
    x = exc.drive.samples
    return estimate_frf(x, plant(x), FS, segment_length=2048, input_names=DRIVES,
                        output_names=RESPONSES)  # fmt: skip


def _iterate(plant, frf, target, n_iter, options):
    """RMS error (max over channels, %) of responses 1..n_iter, classic update."""
    inv = invert_frf(frf, **options)
    drive = initial_drive(target, inv, FS)
    errors = []
    for _ in range(n_iter):
        response = plant(drive)
        errors.append(float(rms_error_pct(target, response).max()))
        drive = update_drive(drive, target, response, inv, gain=0.8, fs_hz=FS)
    return np.array(errors)


def test_classic_iteration_converges_to_the_noise_floor_on_a_linear_plant(
    plant_system, saturating_plant_class
):
    plant = saturating_plant_class(plant_system, saturation=1e6, noise_std=0.0, seed=2)
    target = plant(_true_drive())
    noisy = saturating_plant_class(plant_system, saturation=1e6, noise_std=5e-5, seed=3)
    frf = _identify(noisy)
    errors = _iterate(noisy, frf, target, 5, {"band_hz": (0.2, 20.0),
                                                   "regularisation": 1e-2})  # fmt: skip
    floor = 100 * 5e-5 / np.sqrt(np.mean(target**2, axis=0)).min()
    assert errors[0] < 5.0
    assert errors[-1] < 2.5 * floor
    assert np.all(np.diff(errors[:3]) < 0)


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
