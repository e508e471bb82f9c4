"""FRF files (``save_identification`` / ``load_frf``): the FRF's arrays as
float64 array messages, bit-exact, and files of the first format (arrays as
JSON lists in the ``/frf`` record) still read."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigctl.dsp.frf import FrequencyResponse
from rigctl.errors import FormatError
from rigctl.io import mcap as M
from rigctl.iteration.identify import Identification, load_frf, save_identification
from rigctl.signals import TimeHistory

DATA = Path(__file__).parent / "io" / "data"


def _v1_values():
    # As tests/io/data/frf_v1.mcap was written (exact binary fractions).
    f = np.arange(33) * 0.25
    k = np.arange(3 * 2 * 33, dtype=float).reshape(3, 2, 33)
    return (
        f,
        (k / 64.0 - 1.0) + 1j * (k / 128.0),
        (np.arange(99.0).reshape(3, 33) % 8) / 8.0,
        (k % 16) / 16.0,
    )


def _identification(frf: FrequencyResponse) -> Identification:
    ex = TimeHistory(16.0, list(frf.input_names), np.zeros((32, len(frf.input_names))))
    resp = TimeHistory(16.0, list(frf.output_names), np.ones((32, len(frf.output_names))))
    return Identification(frf, ex, resp, {"seed": 3}, ["a notice"])


def _bits(a: np.ndarray | None) -> bytes | None:
    return None if a is None else np.ascontiguousarray(a).tobytes()


def _same(a: FrequencyResponse, b: FrequencyResponse) -> bool:
    return (
        all(_bits(getattr(a, n)) == _bits(getattr(b, n))
            for n in ("freq_hz", "H", "coherence", "ordinary_coherence", "partial_coherence"))
        and (a.input_names, a.output_names, a.estimator, a.settings, a.n_averages)
        == (b.input_names, b.output_names, b.estimator, b.settings, b.n_averages)
    )  # fmt: skip


@pytest.mark.parametrize("partial", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_frf_round_trips_bit_exact_as_arrays(tmp_path, seed, partial):
    rng = np.random.default_rng(seed)
    n_out, n_in, n_f = 5, 2, 257
    H = rng.standard_normal((n_out, n_in, n_f)) + 1j * rng.standard_normal((n_out, n_in, n_f))
    H[0, 0, :3] = [np.nan, np.inf, -0.0]  # bit patterns JSON could not keep
    coh = rng.random((n_out, n_f))
    part = rng.random((n_out, n_in, n_f)) if partial else None
    frf = FrequencyResponse(
        np.linspace(0.0, 50.0, n_f), H, coh, ("md", "rd"), tuple(f"o{i}" for i in range(n_out)),
        "Hv", {"window": "hann", "overlap": 0.5}, 11, rng.random((n_out, n_in, n_f)), part,
    )  # fmt: skip
    path = save_identification(tmp_path / "frf.mcap", _identification(frf))
    assert _same(load_frf(path), frf)
    assert set(M.list_topics(path)) == {"/frf", "/frf/arrays", "/settings", "/excitation",
                                        "/response"}  # fmt: skip
    record = M.read_records(path, "/frf")[0]
    assert "H" not in record and record["arrays"] == "/frf/arrays"
    arrays = M.read_arrays(path, "/frf/arrays")
    assert arrays["H"].shape == (n_out, n_in, n_f, 2)
    assert _bits(arrays["H"][..., 0]) == _bits(H.real) and _bits(arrays["H"][..., 1]) == _bits(
        H.imag
    )
    assert ("partial_coherence" in arrays) == partial


def test_frf_file_of_the_first_format_is_read():
    """frf_v1.mcap was written by rigctl at commit 9a2b0b0: the FRF as JSON
    lists in the /frf record, no array topic."""
    path = DATA / "frf_v1.mcap"
    assert "/frf/arrays" not in M.list_topics(path)
    assert "H" in M.read_records(path, "/frf")[0]
    f, H, coh, ordc = _v1_values()
    expected = FrequencyResponse(
        f, H, coh, ("middle_drive", "rear_drive"), ("a", "b", "c"), "H1",
        {"sample_rate_hz": 16.0, "resolution_hz": 0.25}, 7, ordc, None,
    )  # fmt: skip
    assert _same(load_frf(path), expected)


def _frf_file(tmp_path: Path, record: dict, arrays: dict | None) -> Path:
    path = tmp_path / "bad.mcap"
    M.write_mcap(path, {}, records={"/frf": [record]}, arrays=arrays)
    return path


def test_damaged_frf_files_are_refused_naming_the_problem(tmp_path):
    f, H, coh, _ = _v1_values()
    rec = {"input_names": ["i", "j"], "output_names": ["a", "b", "c"], "estimator": "H1",
           "settings": {}, "n_averages": 1, "arrays": "/frf/arrays"}  # fmt: skip
    good = {"freq_hz": f, "H": np.stack([H.real, H.imag], axis=-1), "coherence": coh}
    assert load_frf(_frf_file(tmp_path, rec, {"/frf/arrays": good})).H.tobytes() == H.tobytes()
    with pytest.raises(FormatError, match="names array topic '/frf/arrays', which the file lacks"):
        load_frf(_frf_file(tmp_path, rec, None))
    no_coh = {k: v for k, v in good.items() if k != "coherence"}
    with pytest.raises(FormatError, match=r"lacks the arrays \['coherence'\]"):
        load_frf(_frf_file(tmp_path, rec, {"/frf/arrays": no_coh}))
    with pytest.raises(FormatError, match=r"H must have shape \(outputs, inputs, n_f, 2\)"):
        load_frf(_frf_file(tmp_path, rec, {"/frf/arrays": {**good, "H": H.real}}))
    with pytest.raises(FormatError, match=r"unknown keys \['extra'\]"):
        load_frf(_frf_file(tmp_path, {**rec, "extra": 1}, {"/frf/arrays": good}))
    with pytest.raises(FormatError, match="output and 2 input names"):
        load_frf(_frf_file(tmp_path, {**rec, "output_names": ["a"]}, {"/frf/arrays": good}))
    with pytest.raises(FormatError, match="missing 'input_names'"):
        bad = {k: v for k, v in rec.items() if k != "input_names"}
        load_frf(_frf_file(tmp_path, bad, {"/frf/arrays": good}))
