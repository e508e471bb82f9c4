"""The secant (Broyden) FRF update and its step (rigctl/iteration/updates/secant.py)
on linear plants whose true FRF differs from the identified one by known
complex factors."""

from __future__ import annotations

import dataclasses

import numpy as np

from rigctl.dsp.filtering import apply_frequency_response
from rigctl.dsp.inverse import invert_frf
from rigctl.iteration.update import DriveIterator, IterationSettings
from rigctl.iteration.updates.base import PairHistory
from rigctl.iteration.updates.classic import ClassicStep
from rigctl.iteration.updates.secant import EPS_RELATIVE, SecantStep, secant_frf_update
from tests.iteration_support import (
    DRIVES,
    band_limited_noise,
    band_limited_target,
    second_order_frf,
)

FS = 200.0
BAND = (0.3, 12.0)
OPTS = {"method": "tikhonov", "regularisation": 1e-3, "condition_limit": 1e3, "band_hz": BAND}
#: The rig's response per unit identified response on each output (rows).
TRUE_FACTORS = np.array([0.6, 1.5 * np.exp(-1j * np.radians(20.0))])


def _true_h(frf):
    return TRUE_FACTORS[:, None, None] * frf.H


def _play(frf, drive: np.ndarray) -> np.ndarray:
    return apply_frequency_response(drive, FS, _true_h(frf), freq_hz=frf.freq_hz)


def _lines(frf, lo: float, hi: float) -> np.ndarray:
    return (frf.freq_hz >= lo) & (frf.freq_hz <= hi)


def test_a_well_excited_change_moves_the_frf_to_the_rig_in_band_only():
    frf = second_order_frf(FS)
    dd = 0.01 * band_limited_noise(FS, 120.0, (0.2, 20.0), seed=3)  # both inputs, independent
    upd = secant_frf_update(frf, dd, _play(frf, dd), FS, BAND)
    inner = _lines(frf, 1.0, 8.0)
    miss_before = np.abs(frf.H - _true_h(frf))[..., inner]
    miss_after = np.abs(upd.H - _true_h(frf))[..., inner]
    # the regularisation leaves ~EPS/(1+EPS) of the miss; estimation noise a little more
    ratio = np.median(miss_after / miss_before)
    assert ratio < 2.5 * EPS_RELATIVE / (1 + EPS_RELATIVE)
    outside = ~_lines(frf, BAND[0] * 2**-0.25, BAND[1] * 2**0.25)  # beyond the band's edges
    assert np.array_equal(upd.H[..., outside], frf.H[..., outside])
    assert upd.estimator == "secant" and upd.settings["secant_updates"] == 1
    assert np.array_equal(upd.freq_hz, frf.freq_hz) and upd.input_names == frf.input_names


def test_a_rank_one_change_corrects_only_the_direction_it_excited():
    # The two posts' road drives are one road delayed: per line, one direction.
    frf = second_order_frf(FS)
    x = 0.01 * band_limited_noise(FS, 120.0, (0.2, 20.0), seed=4)[:, :1]
    dd = np.hstack([x, x])
    upd = secant_frf_update(frf, dd, _play(frf, dd), FS, BAND)
    inner = _lines(frf, 1.0, 8.0)
    along, across = np.array([1.0, 1.0]), np.array([1.0, -1.0])
    true_along = np.einsum("oif,i->of", _true_h(frf), along)[:, inner]
    got_along = np.einsum("oif,i->of", upd.H, along)[:, inner]
    old_along = np.einsum("oif,i->of", frf.H, along)[:, inner]
    assert np.median(np.abs(got_along - true_along) / np.abs(old_along - true_along)) < 0.25
    got_across = np.einsum("oif,i->of", upd.H, across)[:, inner]
    old_across = np.einsum("oif,i->of", frf.H, across)[:, inner]
    assert np.median(np.abs(got_across - old_across) / np.abs(old_across)) < 0.02


def _history(k, target, drive, response, previous):
    return PairHistory(
        iteration=k,
        target=target,
        drive=drive,
        response=response,
        base_drive=drive,
        base_response=response,
        previous=previous,
        diverged=False,
        weight=None,
        fs_hz=FS,
        error_band_hz=BAND,
        as_played=lambda raw: (raw, raw),
    )


def _rms_pct(t: np.ndarray, r: np.ndarray) -> float:
    t, r = t - t.mean(0), r - r.mean(0)
    return float((100 * np.sqrt(((t - r) ** 2).mean(0) / (t**2).mean(0))).max())


def _iterate(frf, step, target, n: int = 5):
    """Errors of ``n`` plays; the secant step falls back to classic until it has two pairs."""
    classic = ClassicStep(frf, invert_frf(frf, **OPTS))
    d = DriveIterator(frf, target, IterationSettings(band_hz=BAND), list(DRIVES))
    d = d.frf_initial_drive().samples
    target = target.samples
    errs, preds, previous = [], [], None  # the played errors; each step's own prediction
    for k in range(1, n + 1):
        r = _play(frf, d)
        errs.append(_rms_pct(target, r))
        h = _history(k, target, d, r, previous)
        cand = step.propose(h, 1.0)
        if cand is None:
            cand = classic.propose(h, 1.0)
        preds.append(float(cand.predicted_pct.max()))
        previous, d = (d, r), cand.drive
    return errs, preds


def test_the_secant_step_converges_where_the_classic_step_crawls():
    frf = second_order_frf(FS)
    target = band_limited_target(FS)
    classic_errs, _ = _iterate(frf, ClassicStep(frf, invert_frf(frf, **OPTS)), target)
    secant_errs, preds = _iterate(frf, SecantStep(frf, OPTS), target)
    target = target.samples
    assert classic_errs[0] == secant_errs[0] and classic_errs[1] == secant_errs[1]
    # classic contracts by |1 - 1/0.6| = 0.67 per step on the first output
    assert classic_errs[-1] > 0.15 * classic_errs[0]
    assert secant_errs[-1] < 0.2 * classic_errs[-1]
    # a Newton step's own prediction is its FRF's fit of the error: small
    # whatever the rig does, which is why the guard judges clipping, not this
    assert all(p < 1.0 for p in preds)


def test_the_secant_step_waits_for_two_pairs_and_ignores_a_repeated_drive():
    frf = second_order_frf(FS)
    target = band_limited_target(FS).samples
    step = SecantStep(frf, OPTS)
    d = 0.5 * target
    r = _play(frf, d)
    assert step.propose(_history(1, target, d, r, None), 1.0) is None
    assert step.propose(_history(2, target, d, r, (d, r)), 1.0) is None  # nothing changed
    assert step.frf is frf


def test_a_step_the_identified_frf_predicts_worse_is_refused_with_both_figures():
    # A learnt FRF gone wrong (a tenth of the rig's gain): its own prediction
    # of its tenfold step is good, the identified FRF's is not.
    frf = second_order_frf(FS)
    target = band_limited_target(FS).samples
    step = SecantStep(frf, OPTS)
    d = 0.5 * target
    step.propose(_history(1, target, d, _play(frf, d), None), 1.0)
    d2 = 0.6 * target
    r2 = _play(frf, d2)
    wrong = dataclasses.replace(frf, H=0.1 * frf.H)
    # as if it had learnt that from pair 2 already (so this call learns nothing more)
    step.frf, step._inverse, step._seen = wrong, invert_frf(wrong, **OPTS), (2, d2, r2)
    cand = step.propose(_history(2, target, d2, r2, (d, r2)), 1.0)
    assert cand is not None and cand.refused is not None
    assert cand.refused.startswith("the identified FRF predicts ")
    assert "for its drive as played, above the" in cand.refused
    assert cand.predicted_pct.max() < _rms_pct(target, r2)  # its own FRF stood behind it
