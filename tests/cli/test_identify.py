"""``rigctl identify`` end to end against the simulated rig."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.io.mcap import list_topics, read_records, read_time_history
from rigctl.iteration.identify import load_frf
from tests.iteration_support import quick_rig_file


@pytest.fixture(autouse=True)
def _no_env_config(monkeypatch):
    monkeypatch.delenv("RIGCTL_CONFIG", raising=False)


def test_identify_writes_the_frf_coherence_and_raw_data(tmp_path, capsys):
    out = tmp_path / "frf.mcap"
    png = tmp_path / "frf.png"
    code = main(
        [
            "identify",
            "-o",
            str(out),
            "--duration",
            "40",
            "--segment-s",
            "4",
            "--config",
            str(quick_rig_file(tmp_path)),
            "--plot",
            str(png),
            "--json",
        ]
    )
    s = json.loads(capsys.readouterr().out)
    assert code == 0
    assert set(list_topics(out)) == {"/frf", "/frf/arrays", "/settings", "/excitation", "/response"}
    frf = load_frf(out)
    assert frf.input_names == ("middle_drive", "rear_drive")
    assert frf.H.shape == (9, 2, 2001)  # every measured channel, 4 s at 1 kHz
    assert s["resolution_hz"] == pytest.approx(0.25)
    # The LVDTs respond linearly to the drives inside the band (the quick rig
    # is linear, the sensor noise small): coherence near 1 where it matters.
    for ch in ("middle_lvdt", "rear_lvdt"):
        assert s["coherence_mean_in_band"][ch] > 0.95
    # The measured actuator position follows its drive: |H| -> 1 at low frequency.
    i = int(np.argmin(abs(frf.freq_hz - 2.0)))
    assert abs(frf.response("middle_actuator", "middle_drive")[i]) == pytest.approx(1.0, abs=0.05)
    ex = read_time_history(out, "/excitation")
    assert ex.names == ("middle_drive", "rear_drive") and ex.duration == pytest.approx(40.0)
    settings = read_records(out, "/settings")[0]
    assert settings["duration_s"] == 40.0 and settings["notices"] == []
    assert png.stat().st_size > 10_000 and s["plot"] == str(png)


def test_a_level_over_the_limits_is_refused_before_motion(tmp_path, capsys):
    out = tmp_path / "frf.mcap"
    code = main(
        ["identify", "-o", str(out), "--level-rms", "0.004", "--duration", "30", "--no-monitor"]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert "peak velocity" in err and "would fit" in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--band", "40,1"], "--band: need 0 < LO < HI"),
        (["--band", "x"], "expected LO,HI"),
        (["-o", "frf.csv"], "an FRF file is MCAP"),
        (["--duration", "-1"], "--duration must be > 0"),
        (["--duration", "10", "--segment-s", "8"], "at most half the excitation"),
    ],
)
def test_bad_options_exit_2(tmp_path, capsys, monkeypatch, args, match):
    monkeypatch.chdir(tmp_path)
    code = main(["identify", "--no-monitor", *args])
    assert code == 2
    assert match in capsys.readouterr().err


def test_identify_writes_its_log_beside_the_frf(tmp_path, capsys):
    out = tmp_path / "frf.mcap"
    code = main(
        ["identify", "-o", str(out), "--duration", "20", "--segment-s", "4", "--virtual",
         "--no-monitor", "--config", str(quick_rig_file(tmp_path)), "--json"]
    )  # fmt: skip
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    log = (tmp_path / "frf.log").read_text()
    # The settings, the play and the coherence the summary reports, in the log.
    assert "identification settings:" in log and "'duration_s': 20.0" in log
    assert "rigctl.runtime.play: play: drive rigctl excitation" in log
    assert "played 20000 samples" in log
    lvdt_min = summary["coherence_min_in_band"]["middle_lvdt"]
    assert f"middle_lvdt {lvdt_min:.3f}" in log


def test_identify_to_a_directory_that_does_not_exist_moves_nothing(tmp_path, capsys):
    out = tmp_path / "missing" / "frf.mcap"
    code = main(
        ["identify", "-o", str(out), "--duration", "20", "--segment-s", "4", "--virtual",
         "--no-monitor", "--config", str(quick_rig_file(tmp_path))]
    )  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert "frf.log" in err and "cannot create the log" in err
    assert not out.parent.exists()
