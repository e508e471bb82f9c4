"""ERD road profiles: samples per metre, unit conversion, round trips, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigctl.errors import FormatError
from rigctl.io.erd import read_erd, write_erd
from rigctl.signals import Channel, TimeHistory

PROVAL_LIKE = """ERDFILEV2.00
2,4,1,1,0,0.25,0.0,0
TITLE   I-94 westbound
SHORTNAMleft    right
UNITSNAMmm      mm
XUNITS  m
DATE    2024-05-01
END
  1.5   -2.0
  2.5   -1.0
  3.5    0.0
  4.5    1.0
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "p.erd"
    p.write_text(text)
    return p


def test_profile_reads_as_spatial_history_in_metres(tmp_path: Path) -> None:
    th = read_erd(_write(tmp_path, PROVAL_LIKE))
    assert th.sample_rate == 4.0  # samples per metre: interval 0.25 m
    assert th.metadata["axis"] == "distance"
    assert th.metadata["x_unit"] == "m"
    assert th.names == ("left", "right")
    assert [c.kind for c in th.channels] == ["road", "road"]
    assert [c.unit for c in th.channels] == ["m", "m"]
    np.testing.assert_allclose(
        th.samples, [[1.5e-3, -2e-3], [2.5e-3, -1e-3], [3.5e-3, 0], [4.5e-3, 1e-3]], rtol=1e-15
    )
    assert th.duration == 1.0  # metres of road
    assert th.metadata["title"] == "I-94 westbound"
    assert th.metadata["erd"]["keywords"]["DATE"] == "2024-05-01"
    assert th.metadata["erd"]["units"] == ["mm", "mm"]


def test_feet_interval_and_inch_elevations(tmp_path: Path) -> None:
    text = "ERDFILEV2.00\n1,3,1,1,0,0.5\nUNITSNAMin\nXUNITS  ft\nEND\n1\n2\n3\n"
    th = read_erd(_write(tmp_path, text))
    assert th.sample_rate == pytest.approx(1 / (0.5 * 0.3048), rel=1e-12)
    np.testing.assert_allclose(th["profile_1"], [0.0254, 0.0508, 0.0762], rtol=1e-15)


def test_data_wrapped_over_lines_and_commas(tmp_path: Path) -> None:
    text = "ERDFILEV2.00\n2,3,1,1,0,0.1\nEND\n1, 2, 3\n4 5 6\n"
    th = read_erd(_write(tmp_path, text))
    np.testing.assert_array_equal(th.samples, [[1, 2], [3, 4], [5, 6]])


def test_time_axis_file(tmp_path: Path) -> None:
    th = read_erd(_write(tmp_path, "ERDFILEV2.00\n1,2,1,1,0,0.01\nXUNITS  sec\nEND\n1\n2\n"))
    assert th.metadata["axis"] == "time"
    assert th.sample_rate == 100.0
    assert th.channels[0].kind == "other"


@pytest.mark.parametrize("rate", [1 / 0.0496465, 4.0, 1 / 0.25, 10.0])
def test_profile_round_trip_is_exact(tmp_path: Path, rate: float) -> None:
    rng = np.random.default_rng(0)
    th = TimeHistory(
        rate,
        [Channel("left_wheel_track", "m", "road", "left track"), Channel("right", "m", "road")],
        rng.normal(size=(500, 2)) * 0.01,
        {"axis": "distance", "x_unit": "m", "title": "synthetic class C"},
    )
    p = tmp_path / "r.erd"
    write_erd(p, th)
    back = read_erd(p)
    np.testing.assert_array_equal(back.samples, th.samples)
    assert back.channels == th.channels
    assert abs(back.sample_rate - rate) <= 2 * np.spacing(rate)
    assert back.metadata["axis"] == "distance"
    assert back.metadata["title"] == "synthetic class C"


def test_standard_columns_when_names_fit(tmp_path: Path) -> None:
    th = TimeHistory(
        4.0,
        [Channel("left", "m", "road"), Channel("right", "m", "road")],
        np.zeros((3, 2)),
        {"axis": "distance"},
    )
    write_erd(tmp_path / "c.erd", th)
    lines = (tmp_path / "c.erd").read_text().splitlines()
    assert lines[0] == "ERDFILEV2.00"
    assert lines[1].split(",")[:2] == ["2", "3"]
    assert float(lines[1].split(",")[5]) == 0.25
    # keyword in columns 1-8, then one 8-character column per channel
    assert "SHORTNAMleft    right" in lines
    assert "UNITSNAMm       m" in lines
    assert "XUNITS  m" in lines


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "not an ERD file"),
        ("ERDFILEV1.00\n1,1,1,1,0,1\nEND\n1\n", "not an ERD file: line 1 is 'ERDFILEV1.00'"),
        ("ERDFILEV2.00\n", "truncated: no line 2"),
        ("ERDFILEV2.00\n1,2,3\nEND\n", "line 2 has 3 fields, expected at least 6"),
        ("ERDFILEV2.00\nx,2,1,1,0,1\nEND\n", r"field 1 \(channels\) 'x' is not a number"),
        ("ERDFILEV2.00\n1,2.5,1,1,0,1\nEND\n", "not a whole number"),
        ("ERDFILEV2.00\n0,2,1,1,0,1\nEND\n", "both must be >= 1"),
        ("ERDFILEV2.00\n1,2,1,1,0,-1\nEND\n1\n2\n", "sample interval.*must be > 0"),
        ("ERDFILEV2.00\n1,2,1,1,0,1\n1\n2\n", "no END line"),
        ("ERDFILEV2.00\n1,2,1,1,0,1\nXUNITS  furlong\nEND\n1\n2\n", "XUNITS 'furlong'"),
        (
            "ERDFILEV2.00\n1,3,1,1,0,1\nEND\n1\n2\n",
            "3 samples x 1 channels = 3 values, the data have 2",
        ),
        ("ERDFILEV2.00\n1,2,1,1,0,1\nEND\n1\nzz\n", "data value 'zz' is not a number"),
        ("ERDFILEV2.00\n1,2,1,1,0,1\nEND\n1\nnan\n", "sample 1: value nan is not finite"),
    ],
)
def test_malformed(tmp_path: Path, text: str, match: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(FormatError, match=match) as info:
        read_erd(p)
    assert str(p) in str(info.value)


def test_writer_errors(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="may not contain commas"):
        write_erd(tmp_path / "a.erd", TimeHistory(1.0, ["a,b"], [1.0]))
    with pytest.raises(FormatError, match="non-finite"):
        write_erd(tmp_path / "a.erd", TimeHistory(1.0, ["a"], [np.inf], allow_nonfinite=True))
    with pytest.raises(FormatError, match="at least one sample"):
        write_erd(tmp_path / "a.erd", TimeHistory(1.0, ["a"], np.zeros((0, 1))))


def test_absurd_channel_count_fails_fast(tmp_path: Path) -> None:
    # Must be refused by the value count, not by sizing lists to 1e20 channels.
    p = _write(tmp_path, "ERDFILEV2.00\n99999999999999999999,1,1,1,0,1\nSHORTNAMa\nEND\n1\n")
    with pytest.raises(FormatError, match="the data have 1"):
        read_erd(p)
