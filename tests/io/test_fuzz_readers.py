"""Corrupted files: whatever the damage, the readers raise FormatError (or
return a valid time history), never anything else.

Each reader gets a valid file and hypothesis-chosen corruptions: truncation,
byte flips, header value edits, line edits. Examples are bounded so the
module runs in seconds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigctl.errors import FormatError
from rigctl.io.csv import read_csv, write_csv
from rigctl.io.erd import read_erd, write_erd
from rigctl.io.rpc3 import read_rpc3, write_rpc3
from rigctl.signals import Channel, TimeHistory

FUZZ = settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

# Values a header or a cell might be corrupted to: numbers out of range,
# non-numbers, non-finite, empty, huge.
NASTY = st.sampled_from(
    [
        "",
        "0",
        "-1",
        "1",
        "2",
        "7",
        "1e9",
        "99999999999999999999",
        "nan",
        "inf",
        "-inf",
        "abc",
        "1.5",
        "-0",
        "0x10",
        "  ",
        "BINARY_IEEE_BIG_END",
        "ASCII",
        "FLOATING_POINT",
        "SHORT_INTEGER",
        "1e-320",
        "1e308",
        "\u00e9",
        ",",
        "END",
    ]
) | st.text(max_size=12)


def _history(n: int = 300) -> TimeHistory:
    rng = np.random.default_rng(5)
    return TimeHistory(
        200.0,
        [Channel("middle_lvdt", "m", "lvdt", "d"), Channel("rear_load", "N", "load")],
        rng.normal(size=(n, 2)) * [0.01, 1e4],
        {"axis": "distance"},
    )


def _check(reader, path: Path) -> None:
    try:
        th = reader(path)
    except FormatError as exc:
        assert str(path) in str(exc)
        return
    assert isinstance(th, TimeHistory)
    assert np.isfinite(th.samples).all()


def _corrupt_bytes(data: bytes, cut: int | None, flips: list[tuple[int, int]]) -> bytes:
    b = bytearray(data)
    for pos, val in flips:
        b[pos % len(b)] = val
    if cut is not None:
        b = b[: cut % (len(b) + 1)]
    return bytes(b)


# --------------------------------------------------------------------------- RPC III


@pytest.fixture(params=["int16", "float32"])
def rpc_bytes(request, tmp_path: Path) -> bytes:
    p = tmp_path / "valid.rsp"
    write_rpc3(p, _history(), data_type=request.param, pts_per_frame=64, frames_per_group=2)
    return p.read_bytes()


@FUZZ
@given(
    cut=st.none() | st.integers(0, 10**6),
    flips=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=8),
)
def test_rpc3_truncation_and_byte_flips(tmp_path: Path, rpc_bytes: bytes, cut, flips) -> None:
    p = tmp_path / "f.rsp"
    p.write_bytes(_corrupt_bytes(rpc_bytes, cut, flips))
    _check(read_rpc3, p)


@FUZZ
@given(record=st.integers(0, 40), value=NASTY)
def test_rpc3_header_value_edits(tmp_path: Path, rpc_bytes: bytes, record: int, value) -> None:
    b = bytearray(rpc_bytes)
    raw = value.encode("utf-8")[:96]
    b[record * 128 + 32 : record * 128 + 128] = raw.ljust(96, b"\0")
    p = tmp_path / "h.rsp"
    p.write_bytes(bytes(b))
    _check(read_rpc3, p)


@FUZZ
@given(data=st.binary(max_size=2048))
def test_rpc3_random_bytes_after_a_valid_magic(tmp_path: Path, rpc_bytes: bytes, data) -> None:
    p = tmp_path / "r.rsp"
    p.write_bytes(rpc_bytes[:384] + data)
    _check(read_rpc3, p)


def test_real_file_truncated_everywhere(tmp_path: Path, rpc3_dir: Path) -> None:
    raw = (rpc3_dir / "test1-5ch-250hz.rsp").read_bytes()
    p = tmp_path / "t.rsp"
    for cut in range(0, len(raw), 997):
        p.write_bytes(raw[:cut])
        with pytest.raises(FormatError):
            read_rpc3(p)


# --------------------------------------------------------------------------- text formats


def _text_file(tmp_path: Path, kind: str) -> str:
    p = tmp_path / f"valid.{kind}"
    th = _history(40)
    (write_csv if kind == "csv" else write_erd)(p, th)
    return p.read_text()


LINE_EDIT = st.tuples(
    st.sampled_from(["delete", "duplicate", "replace", "cell"]), st.integers(0, 100), NASTY
)


def _edit_lines(text: str, edits, cut) -> str:
    lines = text.split("\n")
    for op, i, value in edits:
        i %= len(lines)
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "replace":
            lines[i] = value
        else:
            cells = lines[i].replace(",", " ").split()
            if cells:
                cells[i % len(cells)] = value
            lines[i] = (", " if "," in lines[i] else " ").join(cells)
        if not lines:
            lines = [""]
    out = "\n".join(lines)
    return out if cut is None else out[: cut % (len(out) + 1)]


@pytest.mark.parametrize("kind", ["csv", "erd"])
@FUZZ
@given(edits=st.lists(LINE_EDIT, max_size=4), cut=st.none() | st.integers(0, 10**5))
def test_text_line_edits(tmp_path: Path, kind: str, edits, cut) -> None:
    text = _edit_lines(_text_file(tmp_path, kind), edits, cut)
    p = tmp_path / f"e.{kind}"
    p.write_text(text, encoding="utf-8")
    _check(read_csv if kind == "csv" else read_erd, p)


@pytest.mark.parametrize("kind", ["csv", "erd"])
@FUZZ
@given(
    flips=st.lists(st.tuples(st.integers(0, 10**5), st.integers(0, 255)), min_size=1, max_size=6)
)
def test_text_byte_flips(tmp_path: Path, kind: str, flips) -> None:
    raw = _text_file(tmp_path, kind).encode()
    p = tmp_path / f"b.{kind}"
    p.write_bytes(_corrupt_bytes(raw, None, flips))
    _check(read_csv if kind == "csv" else read_erd, p)
