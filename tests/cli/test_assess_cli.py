"""``rigctl assess`` on a recording of ``rigctl play`` and on bad input."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.io import write_time_history
from rigctl.io.mcap import read_records, read_time_history
from tests.iteration_support import make_short_target

pytestmark = pytest.mark.timeout(300)

RIG = """
[monitoring]
enabled = false
"""


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("assess")
    target = make_short_target(tmp / "road.mcap", length_m=250.0)
    rig = tmp / "rig.toml"
    rig.write_text(RIG)
    drive = tmp / "drive.mcap"
    write_time_history(drive, read_time_history(target, "/drive"))
    rec = tmp / "run.mcap"
    assert main(["play", str(drive), "--config", str(rig), "-o", str(rec), "--json"]) == 0
    return rig, rec


def test_assess_a_recording(recording, capsys, tmp_path):
    rig, rec = recording
    out = tmp_path / "a.html"
    assert main(["assess", str(rec), "--config", str(rig), "--json", "-o", str(out)]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["static_load_source"] == "rest"
    summary = read_records(rec, "/summary")[-1]
    assert [res["axles"][a]["static_n"] for a in ("middle", "rear")] == summary["static_load_n"]
    # the drive part of the recording only, and the built-in rig's 100 kg platens
    assert res["duration_s"] == pytest.approx(summary["samples"] / 1000.0)
    assert res["platen_mass_kg"] == {"middle": 100.0, "rear": 100.0}
    # independent: the DLC from the recorded samples with the same correction
    from rigctl.assess import post_acceleration

    h = read_time_history(rec, "/samples")
    start = round(summary["drive_start_s"] * 1000)
    cut = slice(start, start + summary["samples"])
    f = h["rear_load"][cut] - 100.0 * post_acceleration(h["rear_actuator"][cut], 1000.0)
    st = summary["static_load_n"][1]
    assert res["axles"]["rear"]["dlc"] == pytest.approx(np.std(f - st) / st, rel=1e-3)
    assert res["axles"]["rear"]["fourth_power"] == pytest.approx(
        np.mean(np.clip(f, 0, None) ** 4) ** 0.25 / st, rel=1e-3
    )
    text = out.read_text()
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) == 2 and all(base64.b64decode(i)[:4] == b"\x89PNG" for i in images)
    assert "http" not in text.replace("http-equiv", "")
    assert main(["assess", str(rec), "--config", str(rig)]) == 0
    assert "DLC" in capsys.readouterr().out


def test_a_recording_without_load_cells_exits_2(recording, tmp_path, capsys):
    rig, rec = recording
    lvdts = read_time_history(rec, "/samples").select(["middle_lvdt", "rear_lvdt"])
    csv = tmp_path / "lvdts.csv"
    write_time_history(csv, lvdts)
    assert main(["assess", str(csv), "--config", str(rig)]) == 2
    err = capsys.readouterr().err
    assert "no load cell channel 'middle_load'" in err and "middle_lvdt" in err


def test_bad_paths_and_options_exit_2(recording, tmp_path, capsys):
    rig, rec = recording
    assert main(["assess", str(tmp_path / "none.mcap")]) == 2
    assert "no such session or recording" in capsys.readouterr().err
    assert main(["assess", str(tmp_path)]) == 2
    assert "not an iteration session" in capsys.readouterr().err
    assert main(["assess", str(rec), "--config", str(rig), "-o", str(tmp_path / "a.pdf")]) == 2
    assert "ending in .html" in capsys.readouterr().err
    assert main(["assess", str(rec), "--config", str(rig), "--iteration", "2"]) == 2
    assert "session directory only" in capsys.readouterr().err


def test_a_recording_without_a_rig_configuration_is_refused_by_name(tmp_path):
    from rigctl.cli._assess_input import load_assess_input
    from rigctl.errors import InputError

    rec = tmp_path / "run.csv"
    rec.write_text("t,x\n0,0\n")
    with pytest.raises(InputError, match=r"run\.csv: a recording needs the rig configuration"):
        load_assess_input(rec, None)
