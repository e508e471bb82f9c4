"""The describing-function update (rigctl/iteration/updates/describing.py) on linear
plants whose true FRF is a known multiple of the model, per response."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.dsp.filtering import apply_frequency_response
from rigctl.errors import InputError, SignalError
from rigctl.iteration.update import DriveIterator, IterationSettings
from rigctl.iteration.updates.describing import describing_factors, describing_update
from rigctl.signals import Channel, TimeHistory
from tests.iteration_support import DRIVES, LVDTS, band_limited_target, second_order_frf

FS = 200.0
#: The "rig" responds 0.6 x the model on the middle LVDT, 1.5 x (with a
#: 20 degree lag) on the rear: what a level-dependent stiffness does to a mode.
TRUE_FACTORS = np.array([0.6, 1.5 * np.exp(-1j * np.radians(20.0))])


def _true_play(frf, drive: np.ndarray) -> np.ndarray:
    H = TRUE_FACTORS[:, None, None] * frf.H
    return apply_frequency_response(drive, FS, H, freq_hz=frf.freq_hz)


def _road_drive(seconds: float = 40.0) -> np.ndarray:
    # One random road, the rear drive the middle one delayed (rank one per line).
    rng = np.random.default_rng(3)
    n = round(FS * seconds)
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1 / FS)
    spec[(f < 0.5) | (f > 8.0)] = 0
    x = np.fft.irfft(spec, n=n)
    k = round(2 * FS)  # quiet ends, as a target's settle time
    env = np.ones(n)
    env[:k] = np.sin(np.linspace(0, np.pi / 2, k)) ** 2
    env[-k:] = env[:k][::-1]
    x = 0.01 * x * env / x.std()
    return np.stack([x, np.concatenate([np.zeros(11), x[:-11]])], axis=1)


def test_factors_recover_the_per_response_gain_of_a_rank_one_road_drive():
    frf = second_order_frf(FS)
    d = _road_drive()
    r = _true_play(frf, d)
    f, a = describing_factors(frf, d, r - r.mean(axis=0), FS, (0.5, 8.0))
    inner = (f > 1.0) & (f < 7.0)
    assert a.shape == (2, f.size)
    for i in range(2):
        assert np.median(np.abs(a[i, inner] - TRUE_FACTORS[i])) < 0.03 * abs(TRUE_FACTORS[i])
    assert np.all(a[:, f > 9.0] == 1.0)  # outside the band the model is kept


def test_one_describing_step_converges_where_the_classic_step_does_not():
    frf = second_order_frf(FS)
    target = band_limited_target(FS)
    s = IterationSettings(gain=1.0, band_hz=(0.3, 12.0), update="classic")
    it = DriveIterator(frf, target, s, list(DRIVES))
    d1 = it.frf_initial_drive().samples
    r1 = _true_play(frf, d1)
    opts = dict(it.inverse_options)
    d2 = describing_update(frf, d1, target.samples, r1, FS, gain=1.0, inverse_options=opts)
    t = target.samples

    def err(d):
        r = _true_play(frf, d)
        e = (t - t.mean(0)) - (r - r.mean(0))
        return 100 * np.sqrt((e**2).mean(0) / ((t - t.mean(0)) ** 2).mean(0))

    first = err(d1)
    assert first.min() > 15.0  # the model is 40-50% off
    assert err(d2).max() < 0.1 * first.min()  # one step of the re-fitted model


def test_the_iterator_takes_the_describing_step_first_and_resumes_identically():
    # The anderson update's first step (no previous pair to mix with) is the
    # describing step.
    frf = second_order_frf(FS)
    target = band_limited_target(FS)
    s = IterationSettings(update="anderson", band_hz=(0.3, 12.0))

    def run():
        it = DriveIterator(frf, target, s, list(DRIVES))
        d = it.frf_initial_drive()
        errs = []
        for k in range(1, 4):
            r = TimeHistory(
                FS, [Channel(n, "m", "lvdt") for n in LVDTS], _true_play(frf, d.samples)
            )
            step = it.step(k, d, r)
            errs.append(step.worst_rms_error_pct)
            if k == 1:
                assert step.next_step == "describing"
            if step.next_drive is None:
                break
            d = step.next_drive
        return errs, d.samples

    errs, last = run()
    assert errs[1] < 0.2 * errs[0]
    errs2, last2 = run()
    assert errs2 == errs and np.array_equal(last, last2)  # deterministic


def test_bad_inputs_are_refused():
    frf = second_order_frf(FS)
    d = _road_drive()
    with pytest.raises(SignalError, match=r"drive and response lengths differ \(8000, 7999\)"):
        describing_factors(frf, d, d[:-1], FS, (0.5, 8.0))
    with pytest.raises(
        InputError,
        match="update must be one of 'classic', 'anderson', 'newton', got 'describing'",
    ):
        IterationSettings(update="describing")


def test_the_rig_configuration_selects_the_update_and_refuses_a_dropped_one():
    from rigctl.config import load_rig_config
    from rigctl.errors import ConfigError

    rig = load_rig_config(env={}, overrides={"iteration.update": "anderson"})
    assert IterationSettings.from_config(rig.iteration).update == "anderson"
    for dropped in ("adaptive", "describing"):
        with pytest.raises(ConfigError, match="'classic', 'anderson' or 'newton'"):
            load_rig_config(env={}, overrides={"iteration.update": dropped})
