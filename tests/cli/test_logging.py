"""Logging: --log-level and --log-file, the log of a play beside its
recording, the session log, and no prints in library code."""

from __future__ import annotations

import ast
import json
import logging
import re
from pathlib import Path

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.dsp.filtering import fade_ends
from rigctl.io.mcap import write_mcap
from rigctl.runtime.runlog import run_log
from rigctl.signals import Channel, TimeHistory
from tests.iteration_support import make_short_target, quick_rig_file

ROOT = Path(__file__).resolve().parents[2]
FS = 1000.0
STAMP = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z (INFO|WARNING|ERROR) ", re.M)
NAN_FAULT = '[[driver.settings.faults]]\nkind = "nan"\nchannel = "rear_lvdt"\nat_s = {at}\n'


@pytest.fixture(autouse=True)
def _no_env_config(monkeypatch):
    monkeypatch.delenv("RIGCTL_CONFIG", raising=False)


@pytest.fixture
def drive_mcap(tmp_path):
    t = np.arange(round(0.5 * FS)) / FS
    x = fade_ends(0.01 * np.sin(2 * np.pi * 2.0 * t)[:, None], 100)[:, 0]
    chans = [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")]
    p = tmp_path / "drive.mcap"
    write_mcap(p, {"/drive": TimeHistory(FS, chans, np.c_[x, -x], {"source": "test"})})
    return p


def _tripping_rig(tmp_path: Path, at_s: float) -> Path:
    p = tmp_path / "trip-rig.toml"
    p.write_text(
        '[driver]\nname = "sim"\n[monitoring]\nenabled = false\n\n' + NAN_FAULT.format(at=at_s)
    )
    return p


def test_play_writes_its_log_beside_the_recording_and_names_the_trip(drive_mcap, tmp_path, capsys):
    out = tmp_path / "resp.mcap"
    code = main(
        [
            "play",
            str(drive_mcap),
            "--config",
            str(_tripping_rig(tmp_path, 1.2)),
            "-o",
            str(out),
            "--json",
        ]
    )
    captured = capsys.readouterr()
    assert code == 1
    trip = json.loads(captured.out)["trip"]
    log = (tmp_path / "resp.log").read_text()
    lines = log.splitlines()
    assert lines and all(STAMP.match(line) for line in lines), log
    # the settings
    assert "clock virtual" in log and "join refuse" in log and str(drive_mcap) in log
    assert "safety settings:" in log and "actuator limits:" in log
    # the trip: reason, channel, value, limit, as a warning
    (tripline,) = [x for x in lines if " WARNING " in x and "tripped at" in x]
    assert f"t = {trip['time_s']:.3f} s" in tripline
    assert "reason nan" in tripline and "channel rear_lvdt" in tripline
    assert "value" in tripline and "limit" in tripline
    # the same warning reached the terminal (stderr, default level warning), once
    assert captured.err.count("tripped at") == 1 and "rigctl: WARNING:" in captured.err
    # and the info lines did not
    assert "safety settings" not in captured.err


def test_a_play_without_output_writes_no_log(drive_mcap, tmp_path, capsys):
    assert main(["play", str(drive_mcap), "--no-monitor", "--json"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["drive.mcap"]


def test_log_level_and_log_file_before_or_after_the_command(drive_mcap, tmp_path, capsys):
    f1 = tmp_path / "one.log"
    assert (
        main(
            [
                "--log-level",
                "info",
                "--log-file",
                str(f1),
                "play",
                str(drive_mcap),
                "--no-monitor",
                "--json",
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "rigctl: INFO: play: drive" in err
    text = f1.read_text()
    assert "rigctl.runtime.play: play: drive" in text and "played 500 samples" in text
    f2 = tmp_path / "two.log"
    assert (
        main(
            [
                "play",
                str(drive_mcap),
                "--no-monitor",
                "--json",
                "--log-file",
                str(f2),
                "--log-level",
                "DEBUG",
            ]
        )
        == 0
    )
    assert "played 500 samples" in f2.read_text()
    # the default: warnings only; the file still gets info
    capsys.readouterr()
    f3 = tmp_path / "three.log"
    assert main(["play", str(drive_mcap), "--no-monitor", "--json", "--log-file", str(f3)]) == 0
    assert "INFO" not in capsys.readouterr().err
    assert "played 500 samples" in f3.read_text()


def test_an_unwritable_log_file_exits_2_before_anything_moves(drive_mcap, tmp_path, capsys):
    out = tmp_path / "resp.mcap"
    code = main(
        [
            "--log-file",
            str(tmp_path / "no" / "dir.log"),
            "play",
            str(drive_mcap),
            "-o",
            str(out),
            "--no-monitor",
        ]
    )
    assert code == 2
    assert "--log-file" in capsys.readouterr().err and not out.exists()
    code = main(["play", str(drive_mcap), "-o", str(tmp_path / "no" / "r.mcap"), "--no-monitor"])
    assert code == 2 and "r.log: cannot create the log" in capsys.readouterr().err


def test_main_leaves_the_loggers_as_it_found_them(drive_mcap, capsys):
    loggers = [logging.getLogger(n) for n in ("rigctl", "drivers")]
    before = [(lg.level, list(lg.handlers)) for lg in loggers]
    assert main(["--log-level", "debug", "play", str(drive_mcap), "--no-monitor", "--json"]) == 0
    assert main(["info", "nothing.csv"]) == 2
    assert [(lg.level, list(lg.handlers)) for lg in loggers] == before


def test_run_log_records_an_error_that_ends_the_run(tmp_path):
    path = tmp_path / "x.log"
    with pytest.raises(RuntimeError), run_log(path):
        logging.getLogger("rigctl.some.module").info("started")
        raise RuntimeError("disk on fire")
    text = path.read_text()
    assert "rigctl.some.module: started" in text
    assert "ERROR" in text and "stopped by RuntimeError: disk on fire" in text
    assert not any(isinstance(h, logging.FileHandler) for h in logging.getLogger("rigctl").handlers)


@pytest.fixture(scope="module")
def short_target(tmp_path_factory):
    return make_short_target(tmp_path_factory.mktemp("target") / "short.mcap")


def test_the_session_log_holds_the_settings_notices_and_the_trip(tmp_path, capsys, short_target):
    # identification plays ~42 s of plant time; the NaN at 60 s trips iteration 1
    rig = quick_rig_file(tmp_path, NAN_FAULT.format(at=60.0))
    session = tmp_path / "s"
    code = main(
        [
            "iterate",
            str(short_target),
            "--session",
            str(session),
            "--config",
            str(rig),
            "--initial-drive",
            "frf",
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == 1 and out["tripped"] and out["stopped"] == "tripped"
    log = (session / "session.log").read_text()
    lines = log.splitlines()
    assert all(STAMP.match(line) for line in lines), log
    assert f"new session {session}" in log
    assert "iteration settings: " in log and '"initial_drive": "frf"' in log
    assert "identification settings: " in log and "identifying the rig:" in log
    assert "playing iteration 1" in log
    (trip_file,) = session.glob("*/trip.json")
    trip = json.loads(trip_file.read_text())
    (tripline,) = [x for x in lines if " WARNING " in x and "tripped at" in x]
    assert "reason nan" in tripline and "channel rear_lvdt" in tripline
    assert f"t = {trip['time_s']:.3f} s" in tripline
    assert "notice: iteration 1: the rig tripped (nan on rear_lvdt); stopping" in log
    assert "not converged after 0 iterations (stopped: tripped)" in log
    # resuming appends to the same log
    capsys.readouterr()
    main(["iterate", "--resume", str(session), "--json", "--no-monitor"])
    assert (session / "session.log").read_text().startswith(log)
    assert f"resuming session {session}" in (session / "session.log").read_text()


# -------------------------------------------------------------------- no prints


def _prints(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Call):
            f = node.func
            if isinstance(f, ast.Name) and f.id == "print":
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: print()")
            # sys.stdout.write / sys.stderr.write: printing by another name
            if (
                isinstance(f, ast.Attribute)
                and isinstance(f.value, ast.Attribute)
                and isinstance(f.value.value, ast.Name)
                and f.value.value.id == "sys"
                and f.value.attr in ("stdout", "stderr")
            ):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}: sys.{f.value.attr}")
    return found


def test_library_code_does_not_print():
    cli = ROOT / "rigctl" / "cli"
    files = [f for f in (ROOT / "rigctl").rglob("*.py") if cli not in f.parents]
    assert len(files) > 50
    found = [p for f in files for p in _prints(f)]
    assert not found, "library code prints (log it, or return it to the CLI):\n" + "\n".join(found)


def test_the_print_check_sees_a_print(tmp_path, monkeypatch):
    f = ROOT / "rigctl" / "_probe_for_test.py"
    monkeypatch.setattr(
        Path, "read_text", lambda self, *a, **k: "import sys\nprint('x')\nsys.stderr.write('y')\n"
    )
    assert len(_prints(f)) == 2
