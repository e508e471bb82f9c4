"""Regularised FRF inversion, band windows and their diagnostics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rigctl.dsp.bands import band_weight
from rigctl.dsp.frf import FrequencyResponse
from rigctl.dsp.inverse import invert_frf
from rigctl.errors import InputError


def _frf(H, freq=None, coherence=None):
    n_out, n_in, n_f = H.shape
    f = np.linspace(0.5, 50.0, n_f) if freq is None else freq
    coh = np.ones((n_out, n_f)) if coherence is None else coherence
    return FrequencyResponse(
        f, H, coh, tuple(f"d{i}" for i in range(n_in)), tuple(f"r{o}" for o in range(n_out))
    )


def _random_H(n_out, n_in, n_f, seed):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n_out, n_in, n_f)) + 1j * rng.standard_normal((n_out, n_in, n_f))


def _apply(H_inv, H):
    return np.einsum("iof,ojf->ijf", H_inv, H)


@pytest.mark.parametrize("method", ["tikhonov", "tsvd"])
def test_well_conditioned_square_system_is_inverted_exactly(method):
    H = _random_H(2, 2, 64, 1) + 5 * np.eye(2)[:, :, None]  # well conditioned
    inv = invert_frf(_frf(H), method=method, regularisation=0.0, coherence_weighting="none")
    assert inv.H_inv.shape == (2, 2, 64)
    assert np.allclose(_apply(inv.H_inv, H), np.eye(2)[:, :, None], atol=1e-12)
    assert np.all(inv.rank == 2) and not inv.truncated.any()
    expected = np.array([np.linalg.cond(H[:, :, k]) for k in range(64)])
    assert np.allclose(inv.condition_number, expected)


def test_small_tikhonov_parameter_is_nearly_exact_on_a_good_system():
    H = _random_H(2, 2, 16, 2) + 5 * np.eye(2)[:, :, None]
    inv = invert_frf(_frf(H), regularisation=1e-4, coherence_weighting="none")
    # Filter factor s^2 / (s^2 + (lambda s_max)^2) with cond < 10: error < 1e-6.
    assert np.allclose(_apply(inv.H_inv, H), np.eye(2)[:, :, None], atol=1e-6)


def test_rank_deficient_lines_are_regularised_not_blown_up():
    H = _random_H(2, 2, 32, 3)
    u = np.array([1.0, 2.0])
    H[:, :, 10] = np.outer(u, [1.0, -1.0])  # exactly rank one
    H[:, :, 11] = np.outer(u, [1.0, -1.0]) + 1e-9 * np.eye(2)  # nearly so
    lam = 1e-2
    tik = invert_frf(_frf(H), regularisation=lam, coherence_weighting="none")
    s_max = np.linalg.svd(H[:, :, 11], compute_uv=False)[0]
    # max over s of s / (s^2 + (lam s_max)^2) is 1 / (2 lam s_max)
    assert np.linalg.norm(tik.H_inv[:, :, 11], 2) <= 1 / (2 * lam * s_max) * (1 + 1e-9)
    assert np.all(np.isfinite(tik.H_inv))
    assert tik.rank[10] == 1 and tik.rank[11] == 1 and tik.truncated[10]
    assert np.isinf(tik.condition_number[10]) and tik.condition_number[11] > 1e8
    tsvd = invert_frf(_frf(H), method="tsvd", condition_limit=1e3, coherence_weighting="none")
    for k in (10, 11):
        Hk, Ik = H[:, :, k], tsvd.H_inv[:, :, k]
        assert np.allclose(Hk @ Ik @ Hk, Hk, atol=1e-8)  # the kept direction is inverted
        assert np.linalg.norm(Ik, 2) < 1.0 / (np.linalg.svd(Hk, compute_uv=False)[0] / 1e3)
    assert tsvd.rank[10] == 1 and tsvd.rank[0] == 2
    diag = tsvd.diagnostics()
    json.dumps(diag)
    assert diag["truncated_lines"] >= 2 and diag["singular_lines"] == 1


def test_tall_system_matches_numpy_lstsq_with_and_without_weights():
    H = _random_H(4, 2, 8, 4)
    e = _random_H(4, 1, 8, 5)[:, 0, :]  # a response error per line
    w = np.array([1.0, 2.0, 0.5, 3.0])
    for weights in (None, w):
        inv = invert_frf(_frf(H), regularisation=0.0, coherence_weighting="none",
                         channel_weights=weights)  # fmt: skip
        W = np.ones(4) if weights is None else w
        for k in range(8):
            ref, *_ = np.linalg.lstsq(W[:, None] * H[:, :, k], W * e[:, k], rcond=None)
            assert np.allclose(inv.H_inv[:, :, k] @ e[:, k], ref, atol=1e-12)
    named = invert_frf(_frf(H), regularisation=0.0, coherence_weighting="none",
                       channel_weights={"r1": 2.0, "r3": 3.0, "r2": 0.5})  # fmt: skip
    ref = invert_frf(_frf(H), regularisation=0.0, coherence_weighting="none", channel_weights=w)
    assert np.allclose(named.H_inv, ref.H_inv)


def test_coherence_scales_the_trust_in_each_response():
    H = _random_H(2, 2, 8, 6) + 5 * np.eye(2)[:, :, None]
    coh = np.vstack([np.full(8, 0.5), np.linspace(0.1, 1.0, 8)])
    plain = invert_frf(_frf(H), regularisation=0.0, coherence_weighting="none")
    scaled = invert_frf(_frf(H, coherence=coh), regularisation=0.0)
    assert np.allclose(scaled.H_inv, plain.H_inv * coh[None, :, :])
    gated = invert_frf(_frf(H, coherence=coh), regularisation=0.0, min_coherence=0.45)
    assert np.all(gated.H_inv[:, 1, :3] == 0)  # coherence 0.1, 0.23, 0.36 < 0.45
    assert np.all(gated.H_inv[:, 1, 4:] != 0)


def test_band_limiting_has_smooth_raised_cosine_edges():
    f = np.arange(0.0, 100.0, 0.01)
    w = band_weight(f, (2.0, 40.0), edge_octaves=0.5)
    assert np.all(w[(f >= 2) & (f <= 40)] == 1)
    assert np.all(w[(f <= 2 / np.sqrt(2)) | (f >= 40 * np.sqrt(2))] == 0)
    # half-way (in octaves) through each edge the weight is one half
    assert band_weight(np.array([2 * 2**-0.25, 40 * 2**0.25]), (2.0, 40.0), edge_octaves=0.5) \
        == pytest.approx([0.5, 0.5])  # fmt: skip
    # No jumps: the steepest step on the 0.01 Hz grid is the raised cosine's
    # slope (pi/2) / (f ln2 * edge_octaves) at the bottom of the lower edge.
    bound = (np.pi / 2) / (2 / np.sqrt(2) * np.log(2) * 0.5) * 0.01
    assert 0.5 * bound < np.max(np.abs(np.diff(w))) < bound
    assert w[0] == 0  # never DC
    H = np.ones((1, 1, f.size), dtype=complex)
    inv = invert_frf(_frf(H, freq=f), regularisation=0.0, band_hz=(2.0, 40.0), edge_octaves=0.5)
    assert np.allclose(inv.H_inv[0, 0].real, w)
    hard = band_weight(f, (2.0, 40.0), edge_octaves=0)
    assert np.array_equal(hard, ((f >= 2) & (f <= 40)).astype(float))


def test_bad_options_are_refused():
    good = _frf(_random_H(2, 2, 4, 7))
    with pytest.raises(InputError, match="method must be one of"):
        invert_frf(good, method="pinv")
    with pytest.raises(InputError, match="regularisation must be >= 0"):
        invert_frf(good, regularisation=-1)
    with pytest.raises(InputError, match="condition_limit must be > 1"):
        invert_frf(good, condition_limit=1)
    with pytest.raises(InputError, match="2 values"):
        invert_frf(good, channel_weights=[1, 2, 3])
    with pytest.raises(InputError, match=r"\['r9'\] not among the responses"):
        invert_frf(good, channel_weights={"r9": 1.0})
    with pytest.raises(InputError, match="not all 0"):
        invert_frf(good, channel_weights=[0, 0])
    with pytest.raises(InputError, match="needs a FrequencyResponse"):
        invert_frf(np.ones((2, 2, 4)))
    with pytest.raises(InputError, match="0 < low < high"):
        invert_frf(good, band_hz=(5, 1))
    with pytest.raises(InputError, match="coherence_weighting"):
        invert_frf(good, coherence_weighting="sqrt")
    with pytest.raises(InputError, match="edge_octaves"):
        band_weight(np.ones(3), (1, 2), edge_octaves=-1)
