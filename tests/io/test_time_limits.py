"""Time axes a recording cannot hold: MCAP stores uint64 nanoseconds (about
584 years). Files whose time axis runs past that used to read and then make
``rigctl convert`` die with ``struct.error``; now they are bad input, refused
on reading (exit 2) before any output file exists."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.errors import FormatError, SignalError
from rigctl.io.csv import read_csv
from rigctl.io.rpc3 import read_rpc3, write_rpc3
from rigctl.signals import MAX_TIME_S, Channel, TimeHistory


def _rpc_with(tmp_path: Path, key: str, value: str, n: int = 64) -> Path:
    p = tmp_path / "x.rsp"
    th = TimeHistory(100.0, [Channel("a", "m", "lvdt")], np.linspace(0, 1, n))
    write_rpc3(p, th)
    raw = bytearray(p.read_bytes())
    for rec in range(0, 4096, 128):
        if raw[rec : rec + 32].rstrip(b"\0").decode("ascii", "replace") == key:
            raw[rec + 32 : rec + 128] = value.encode().ljust(96, b"\0")
            break
    else:
        raise AssertionError(f"no {key} record")
    p.write_bytes(bytes(raw))
    return p


@pytest.mark.parametrize("delta_t", ["2147483647", "3e9", "1e40"])
def test_rpc3_delta_t_past_the_nanosecond_range_is_refused(tmp_path, capsys, delta_t):
    src = _rpc_with(tmp_path, "DELTA_T", delta_t)
    with pytest.raises(
        FormatError,
        match=rf"{src}: DELTA_T = {delta_t} s over 64 samples "
        r"reaches .* uint64 nanosecond",
    ):
        read_rpc3(src)
    out = tmp_path / "out.mcap"
    assert main(["convert", str(src), str(out)]) == 2
    err = capsys.readouterr().err
    assert "DELTA_T" in err and delta_t in err and "Traceback" not in err
    assert not out.exists()  # no partial output
    assert main(["info", str(src)]) == 2


def test_rpc3_delta_t_just_inside_the_range_reads_and_converts(tmp_path):
    # 64 samples spanning 2.8e8 s: odd but representable, so it converts.
    src = _rpc_with(tmp_path, "DELTA_T", "4.4e6")
    th = read_rpc3(src)
    assert th.n_samples == 64 and th.duration < MAX_TIME_S
    out = tmp_path / "out.mcap"
    assert main(["convert", str(src), str(out)]) == 0 and out.is_file()


def test_a_time_history_past_the_range_cannot_be_made():
    with pytest.raises(SignalError, match=r"past the 1\.845e\+10 s"):
        TimeHistory(1 / 3e9, ["a"], np.zeros(10))
    with pytest.raises(SignalError, match="reaches"):
        TimeHistory(1000.0, ["a"], np.zeros(10), start_time=-2e10)


def test_csv_time_column_past_the_range_is_refused(tmp_path, capsys):
    p = tmp_path / "t.csv"
    p.write_text("time,a\ns,m\n0,1\n3e10,2\n6e10,3\n")
    with pytest.raises(FormatError, match=str(p)):
        read_csv(p)
    out = tmp_path / "out.mcap"
    assert main(["convert", str(p), str(out)]) == 2 and not out.exists()
    assert "Traceback" not in capsys.readouterr().err
