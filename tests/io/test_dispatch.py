"""rigctl.io.read_time_history / write_time_history: dispatch by extension."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigctl.errors import FormatError
from rigctl.io import EXTENSIONS, format_of, read_time_history, write_time_history
from rigctl.signals import Channel, TimeHistory


@pytest.fixture
def drive() -> TimeHistory:
    t = np.arange(2000) / 1000.0
    x = np.column_stack([0.01 * np.sin(2 * np.pi * 1.7 * t), 0.008 * np.sin(2 * np.pi * 2.1 * t)])
    return TimeHistory(
        1000.0,
        [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")],
        x,
    )


@pytest.mark.parametrize("ext", [".csv", ".mcap", ".rsp", ".drv", ".tim", ".erd", ".CSV"])
def test_every_extension_round_trips(tmp_path: Path, drive: TimeHistory, ext: str) -> None:
    if ext == ".mcap":
        pytest.importorskip("rigctl.io.mcap")
    path = tmp_path / f"drive{ext}"
    write_time_history(path, drive)
    back = read_time_history(path)
    assert back.names == drive.names
    assert back.n_samples == drive.n_samples
    fmt = format_of(path)
    if fmt == "rpc3":  # int16 by default: half a count of max|x|/32752
        assert np.abs(back.samples - drive.samples).max() <= 0.01 / 32752 / 2 * (1 + 1e-9)
    else:
        np.testing.assert_array_equal(back.samples, drive.samples)


def test_options_reach_the_writer(tmp_path: Path, drive: TimeHistory) -> None:
    path = tmp_path / "d.drv"
    write_time_history(path, drive, data_type="float32", byteorder="big")
    back = read_time_history(path)
    np.testing.assert_array_equal(back.samples, drive.samples.astype(np.float32))
    assert back.metadata["rpc3"]["DATA_TYPE"] == "FLOATING_POINT"


def test_mcap_topic(tmp_path: Path, drive: TimeHistory) -> None:
    pytest.importorskip("rigctl.io.mcap")
    path = tmp_path / "d.mcap"
    write_time_history(path, drive, topic="/drive")
    assert read_time_history(path, topic="/drive").names == drive.names


def test_unknown_extension_lists_known_ones(tmp_path: Path, drive: TimeHistory) -> None:
    for call in (
        lambda: read_time_history(tmp_path / "x.mat"),
        lambda: write_time_history(tmp_path / "x.mat", drive),
        lambda: read_time_history(tmp_path / "noext"),
    ):
        with pytest.raises(FormatError, match="unknown file extension") as info:
            call()
        for ext in EXTENSIONS:
            assert ext in str(info.value)


def test_bad_options_and_topics(tmp_path: Path, drive: TimeHistory) -> None:
    with pytest.raises(FormatError, match=r"option\(s\) data_type do not apply to csv files"):
        write_time_history(tmp_path / "a.csv", drive, data_type="int16")
    with pytest.raises(FormatError, match="topic '/drive' given, but rpc3 files have no topics"):
        read_time_history(tmp_path / "a.rsp", topic="/drive")


@pytest.mark.parametrize("ext", [".csv", ".rsp", ".erd", ".mcap"])
def test_road_profile_stays_a_profile(tmp_path: Path, ext: str) -> None:
    if ext == ".mcap":
        pytest.importorskip("rigctl.io.mcap")
    rng = np.random.default_rng(2)
    profile = TimeHistory(
        1 / 0.05,
        [Channel("left", "m", "road"), Channel("right", "m", "road")],
        rng.normal(size=(400, 2)) * 0.01,
        {"axis": "distance", "x_unit": "m"},
    )
    path = tmp_path / f"road{ext}"
    write_time_history(path, profile)
    back = read_time_history(path)
    assert back.metadata["axis"] == "distance"
    assert back.metadata["x_unit"] == "m"
    assert [c.kind for c in back.channels] == ["road", "road"]
    assert back.sample_rate == pytest.approx(20.0, rel=1e-15)
    if ext == ".csv":
        assert path.read_text().splitlines()[-402:-400] == ["distance,left,right", "m,m,m"]
