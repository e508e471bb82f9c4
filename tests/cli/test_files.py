"""``rigctl convert`` and ``rigctl info`` through rigctl.cli.main and, once,
through the installed console script."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.io import read_time_history, write_time_history
from rigctl.io.rpc3 import read_rpc3_header
from rigctl.signals import Channel, TimeHistory

PAVE = "belgian-pave-20kph-6ch.rsp"


@pytest.fixture
def csv_drive(tmp_path: Path) -> Path:
    t = np.arange(1000) / 500.0
    th = TimeHistory(
        500.0,
        [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")],
        np.column_stack([0.01 * np.sin(2 * np.pi * t), 0.005 * np.cos(2 * np.pi * t)]),
    )
    p = tmp_path / "drive.csv"
    write_time_history(p, th)
    return p


def test_info_real_file_json(rpc3_dir: Path, capsys) -> None:
    assert main(["info", str(rpc3_dir / PAVE), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "rpc3"
    assert (info["n_samples"], info["n_channels"], info["sample_rate"]) == (76800, 6, 256.0)
    assert info["duration"] == 300.0 and info["duration_unit"] == "s"
    ch = info["channels"][0]
    assert (ch["name"], ch["unit"], ch["kind"]) == ("WFT1@LF_Z_Acceler.RN_1", "g", "other")
    header = read_rpc3_header(rpc3_dir / PAVE)
    ncode_max = float(header["NCODE_STAT1_CHAN_1"].split(",")[0])
    assert abs(ch["max"] - ncode_max) <= float(header["SCALE.CHAN_1"]) * 1.01
    assert {"max", "min", "mean", "std", "rms"} <= set(ch)


def test_info_table(rpc3_dir: Path, capsys) -> None:
    assert main(["info", str(rpc3_dir / "test1-5ch-250hz.rsp")]) == 0
    out = capsys.readouterr().out
    assert "5 channels x 2048 samples at 250 Hz, duration 8.192 s" in out
    assert "D_23magLo" in out and "mm" in out
    header_line = next(line for line in out.splitlines() if "channel" in line and "rms" in line)
    assert header_line.split()[:3] == ["channel", "unit", "kind"]


def test_info_profile_reports_distance(tmp_path: Path, capsys) -> None:
    p = tmp_path / "road.erd"
    p.write_text("ERDFILEV2.00\n1,4,1,1,0,0.5\nUNITSNAMm\nXUNITS  m\nEND\n0\n1\n0\n-1\n")
    assert main(["info", str(p)]) == 0
    out = capsys.readouterr().out
    assert "at 2 samples/m, length 2 m" in out


@pytest.mark.parametrize("ext", [".rsp", ".drv", ".mcap", ".erd", ".csv"])
def test_convert_between_formats(csv_drive: Path, tmp_path: Path, ext: str, capsys) -> None:
    if ext == ".mcap":
        pytest.importorskip("rigctl.io.mcap")
    out = tmp_path / f"out{ext}"
    if ext == ".csv":
        out = tmp_path / "copy.csv"
    assert main(["convert", str(csv_drive), str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert (
        result["format_out"]
        == {".rsp": "rpc3", ".drv": "rpc3", ".mcap": "mcap", ".erd": "erd", ".csv": "csv"}[ext]
    )
    src, back = read_time_history(csv_drive), read_time_history(out)
    assert back.names == src.names
    errors = result["max_abs_error"]
    if ext in (".rsp", ".drv"):  # int16: half a count of max|x| / 32752
        for name in src.names:
            assert 0 < errors[name] <= np.abs(src[name]).max() / 32752 / 2 * (1 + 1e-9)
    else:
        assert set(errors.values()) == {0.0}
        np.testing.assert_array_equal(back.samples, src.samples)


def test_convert_float32_big_endian_and_back(csv_drive: Path, tmp_path: Path, capsys) -> None:
    drv = tmp_path / "d.drv"
    assert (
        main(["convert", str(csv_drive), str(drv), "--data-type", "float32", "--byteorder", "big"])
        == 0
    )
    assert read_rpc3_header(drv)["FORMAT"] == "BINARY_IEEE_BIG_END"
    assert "max |error|" in capsys.readouterr().out
    back_csv = tmp_path / "back.csv"
    assert main(["convert", str(drv), str(back_csv)]) == 0
    assert "read back: identical" in capsys.readouterr().out


def test_convert_real_rpc3_to_mcap(rpc3_dir: Path, tmp_path: Path) -> None:
    pytest.importorskip("rigctl.io.mcap")
    out = tmp_path / "pave.mcap"
    assert main(["convert", str(rpc3_dir / PAVE), str(out), "--out-topic", "/target"]) == 0
    th = read_time_history(out, topic="/target")
    assert th.samples.shape == (76800, 6) and th.sample_rate == 256.0
    np.testing.assert_array_equal(th.samples, read_time_history(rpc3_dir / PAVE).samples)


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["info", "{tmp}/x.mat"], "unknown file extension '.mat'"),
        (["info", "{tmp}/absent.rsp"], "absent.rsp: file not found"),
        (["info", "{tmp}/bad.rsp"], "bad.rsp: not an RPC III file"),
        (["info", "{tmp}/bad.csv"], "line 3, column 'a': 'x' is not a number"),
        (["convert", "{tmp}/bad.csv", "{tmp}/o.rsp"], "bad.csv: line 3"),
        (
            ["convert", "{drive}", "{tmp}/o.csv", "--data-type", "int16"],
            "--data-type and --byteorder apply to RPC III output only",
        ),
        (
            ["convert", "{drive}", "{tmp}/o.rsp", "--out-topic", "/x"],
            "--out-topic applies to MCAP output only",
        ),
        (["convert", "{drive}", "{drive}"], "output is the input file"),
        (["convert", "{drive}", "{tmp}/no/dir/o.rsp"], "cannot write"),
    ],
)
def test_bad_input_exits_2_with_message(
    csv_drive: Path, tmp_path: Path, argv, match, capsys
) -> None:
    (tmp_path / "bad.rsp").write_bytes(b"\x89PNG\r\n" + bytes(600))
    (tmp_path / "bad.csv").write_text("time,a\ns,m\n0,x\n1,2\n")
    args = [a.format(tmp=tmp_path, drive=csv_drive) for a in argv]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert match in err
    assert err.startswith(f"rigctl {args[0]}: error:")


def test_console_script(csv_drive: Path, tmp_path: Path) -> None:
    exe = shutil.which("rigctl")
    if exe is None:
        pytest.skip("the rigctl console script is not installed")
    out = tmp_path / "o.rsp"
    proc = subprocess.run(
        [exe, "convert", str(csv_drive), str(out), "--json"],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["n_samples"] == 1000
    proc = subprocess.run(
        [exe, "info", str(tmp_path / "nothing.tim")],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "nothing.tim: file not found" in proc.stderr
    assert "Traceback" not in proc.stderr
