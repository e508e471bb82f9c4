"""CSV time histories: exact round trips, hand-written files, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigctl.errors import FormatError
from rigctl.io.csv import read_csv, write_csv
from rigctl.signals import Channel, TimeHistory


def _write(tmp_path: Path, text: str, name: str = "a.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_hand_written_file_with_unit_row(tmp_path: Path) -> None:
    p = _write(tmp_path, "time,middle_lvdt,rear_lvdt\ns,m,m\n0.0,1,2\n0.5,3,4\n1.0,5,6\n")
    th = read_csv(p)
    assert th.sample_rate == 2.0
    assert th.names == ("middle_lvdt", "rear_lvdt")
    assert [c.unit for c in th.channels] == ["m", "m"]
    np.testing.assert_array_equal(th.samples, [[1, 2], [3, 4], [5, 6]])
    assert th.metadata["source"] == str(p)


def test_file_without_unit_row_and_with_start_time(tmp_path: Path) -> None:
    p = _write(tmp_path, "time,x\n10.0,1\n10.1,2\n10.2,3\n")
    th = read_csv(p)
    assert th.start_time == 10.0
    assert th.sample_rate == pytest.approx(10.0, rel=1e-12)
    assert th.channels[0].unit == ""


@pytest.mark.parametrize("rate", [1000.0, 256.0, 102.4, 4006.571051566778, 1 / 3])
def test_round_trip_is_exact(tmp_path: Path, rate: float) -> None:
    rng = np.random.default_rng(1)
    th = TimeHistory(
        rate,
        [
            Channel("middle_lvdt", "m", "lvdt", "middle deflection, at the axle"),
            Channel("rear_drive", "m", "setpoint"),
        ],
        rng.normal(size=(1234, 2)) * [1e-3, 1e5],
        start_time=-0.25,
    )
    p = tmp_path / "r.csv"
    write_csv(p, th)
    back = read_csv(p)
    assert back == th  # rate, channels (kind, description), start time, bits
    assert back.channels == th.channels


def test_written_file_is_plain_csv(tmp_path: Path) -> None:
    th = TimeHistory(4.0, [Channel("a", "m", "lvdt")], [0.1, 0.2])
    p = tmp_path / "w.csv"
    write_csv(p, th)
    lines = p.read_text().splitlines()
    assert lines[-4:] == ["time,a", "s,m", "0.0,0.1", "0.25,0.2"]
    assert all(line.startswith("#") for line in lines[:-4])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "empty: no header row"),
        ("x,a\ns,m\n0,1\n1,2\n", "the first column is 'x', expected a time column"),
        ("time\ns\n0\n1\n", "no channel columns"),
        ("time,a,\ns,m,m\n0,1,2\n1,2,3\n", "column 3 has no name"),
        ("time,a\ns,m,m\n0,1\n", "line 2: the unit row has 3 columns"),
        ("time,a\nms,m\n0,1\n1,2\n", "line 2: time unit 'ms' is not 's'"),
        ("time,a\ns,m\n0,1\n1\n", "line 4: 1 columns, the header has 2"),
        ("time,a\ns,m\n0,1\n1,abc\n", "line 4, column 'a': 'abc' is not a number"),
        ("time,a\ns,m\n0,1\n1,nan\n", "line 4, column 'a': value 'nan' is not finite"),
        ("time,a\ns,m\n0,1\n", "at least 2 samples"),
        ("time,a\ns,m\n0,1\n2,1\n1,1\n", "not strictly increasing at sample 2"),
        ("time,a\ns,m\n0,1\n1,1\n3,1\n", "not uniformly sampled"),
        ("time,a,a\ns,m,m\n0,1,1\n1,1,1\n", "duplicate column names"),
        ("#sample_rate_hz,50\ntime,a\n0,1\n1,1\n", "contradicts the time column"),
        ("#sample_rate_hz,fast\ntime,a\n0,1\n1,1\n", "'fast' is not a number"),
    ],
)
def test_malformed(tmp_path: Path, text: str, match: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(FormatError, match=match) as info:
        read_csv(p)
    assert str(p) in str(info.value)


def test_not_text(tmp_path: Path) -> None:
    p = tmp_path / "b.csv"
    p.write_bytes(b"time,a\n\xff\xfe\x00\x01")
    with pytest.raises(FormatError, match="not UTF-8 text"):
        read_csv(p)
    with pytest.raises(FormatError, match="file not found"):
        read_csv(tmp_path / "none.csv")


def test_writer_refuses_a_channel_named_time(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="named like the time column"):
        write_csv(tmp_path / "t.csv", TimeHistory(1.0, ["time"], [1.0, 2.0]))


def test_nan_written_but_refused_on_read(tmp_path: Path) -> None:
    th = TimeHistory(1.0, ["a"], [1.0, np.nan], allow_nonfinite=True)
    write_csv(tmp_path / "n.csv", th)
    with pytest.raises(FormatError, match="is not finite"):
        read_csv(tmp_path / "n.csv")
