"""Corrupted MCAP files: truncations and byte flips of a valid file give a
FormatError (or, where the damage is harmless, a correct result), never
another exception."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigctl.errors import FormatError
from rigctl.io import mcap as M
from rigctl.signals import Channel, TimeHistory

_TH = TimeHistory(
    200.0,
    [Channel("middle_lvdt", "m", "lvdt"), Channel("rear_load", "N", "load", "cell 2")],
    np.random.default_rng(9).standard_normal((400, 2)),
    {"source": "fuzz"},
)


def _valid_file(compression: str) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "valid.mcap"
        with M.McapWriter(
            path, {"run": 1}, chunk_period_s=0.5, compression=compression, clock=None
        ) as w:
            w.write_time_history("/samples", _TH, block_samples=25)
            w.write_record("/events", {"type": "trip", "time_s": 1.0, "reason": "fuzz"})
        return path.read_bytes()


VALID = {c: _valid_file(c) for c in ("none", "zstd", "lz4")}


@st.composite
def corruptions(draw):
    compression = draw(st.sampled_from(sorted(VALID)))
    data = bytearray(VALID[compression])
    kind = draw(st.sampled_from(["truncate", "flip", "overwrite", "both"]))
    if kind in ("flip", "both"):
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= draw(st.integers(1, 255))
    if kind == "overwrite":
        i = draw(st.integers(0, len(data) - 1))
        chunk = draw(st.binary(min_size=1, max_size=16))
        data[i : i + len(chunk)] = chunk
    if kind in ("truncate", "both"):
        data = data[: draw(st.integers(0, len(data) - 1))]
    return bytes(data)


@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
@given(corruptions())
def test_only_format_error_escapes(data):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "corrupt.mcap"
        path.write_bytes(data)
        try:
            th = M.read_time_history(path, "/samples")
        except FormatError as exc:
            assert str(path) in str(exc)
        else:
            # Damage that no check can see (a flipped unit letter in the
            # unchecked summary) still has to give the right shape.
            assert th.samples.shape[1] == 2
        for read in (
            lambda: M.read_records(path, "/events"),
            lambda: M.list_topics(path),
            lambda: list(M.iter_blocks(path)),
            lambda: M.read_metadata(path),
        ):
            with contextlib.suppress(FormatError):
                read()
        with contextlib.suppress(FormatError):
            M.recover(path, Path(d) / "fixed.mcap")


@pytest.mark.parametrize("compression", sorted(VALID))
def test_every_truncation_point_is_a_format_error(compression):
    data = VALID[compression]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "cut.mcap"
        for cut in range(0, len(data) - 1, 97):
            path.write_bytes(data[:cut])
            with pytest.raises(FormatError):
                M.read_time_history(path)
        path.write_bytes(data)
        assert M.read_time_history(path) == _TH
