"""``rigctl play`` end to end against the simulated rig (the default config)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.dsp.filtering import fade_ends
from rigctl.errors import FormatError
from rigctl.io import write_time_history
from rigctl.io.mcap import read_records, read_time_history, recover, write_mcap
from rigctl.signals import Channel, TimeHistory

FS = 1000.0
ROOT = Path(__file__).resolve().parents[2]


def _drive(duration_s=0.5, amp=0.01, f=2.0, rate=FS):
    t = np.arange(round(duration_s * rate)) / rate
    x = fade_ends(amp * np.sin(2 * np.pi * f * t)[:, None], round(0.1 * rate))[:, 0]
    chans = [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")]
    return TimeHistory(rate, chans, np.c_[x, -x], {"source": "test"})


@pytest.fixture
def drive_mcap(tmp_path):
    """A target file as `rigctl target from-road` makes it: /target and /drive."""
    p = tmp_path / "drive.mcap"
    d = _drive()
    target = TimeHistory(FS, ["middle_lvdt", "rear_lvdt"], d.samples * 0.5)
    write_mcap(p, {"/target": target, "/drive": d})
    return p


@pytest.fixture(autouse=True)
def _no_env_config(monkeypatch):
    monkeypatch.delenv("RIGCTL_CONFIG", raising=False)


def test_play_json_end_to_end(drive_mcap, tmp_path, capsys):
    out = tmp_path / "resp.mcap"
    code = main(["play", str(drive_mcap), "-o", str(out), "--json", "--no-monitor"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    lines = captured.out.strip().splitlines()
    assert len(lines) == 1  # one JSON object, no progress line when not a terminal
    res = json.loads(lines[0])
    assert {
        "samples",
        "tripped",
        "trip",
        "lateness_us",
        "overruns",
        "dropped_blocks",
        "output",
    } <= set(res)
    assert res["samples"] == 500 and res["tripped"] is False and res["trip"] is None
    assert set(res["lateness_us"]) == {"p50", "p99", "p999", "max"}
    assert res["clock"] == "virtual" and res["output"] == str(out)
    rec = read_time_history(out, "/samples")
    # the /drive topic was played (not /target): its samples are in the setpoints
    n_in = round(res["ramp_in_s"] * FS)
    np.testing.assert_array_equal(rec["middle_drive"][n_in : n_in + 500], _drive().samples[:, 0])
    (summary,) = read_records(out, "/summary")
    assert summary["samples"] == 500


def test_play_human_summary_and_csv_drive(tmp_path, capsys):
    p = tmp_path / "drive.csv"
    write_time_history(p, _drive(0.3))
    assert main(["play", str(p)]) == 0
    out = capsys.readouterr().out
    assert "played 0.300 s (300 samples)" in out and "virtual clock" in out


def test_play_trip_exits_1_with_trip_record(drive_mcap, tmp_path, capsys):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        '[driver]\nname = "sim"\n\n[[driver.settings.faults]]\n'
        'kind = "nan"\nchannel = "rear_lvdt"\nat_s = 1.2\n'
    )
    out = tmp_path / "resp.mcap"
    code = main(["play", str(drive_mcap), "--config", str(cfg), "-o", str(out), "--json"])
    res = json.loads(capsys.readouterr().out)
    assert code == 1 and res["tripped"] is True
    trip = res["trip"]
    assert trip["reason"] == "nan" and trip["channel"] == "rear_lvdt"
    assert trip["time_s"] == pytest.approx(1.15, abs=0.003)  # 1.2 s plant time - 50 ms pre-motion
    events = read_records(out, "/events")
    assert any(e["type"] == "trip" and e["channel"] == "rear_lvdt" for e in events)
    capsys.readouterr()
    assert main(["play", str(drive_mcap), "--config", str(cfg)]) == 1
    assert "TRIPPED at t = 1.150 s (nan on rear_lvdt" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("drive", "match"),
    [
        (_drive(amp=0.2, f=0.5), "'middle_drive' leaves the stroke"),
        (_drive(rate=512.0), "512 Hz but the rig runs at 1000 Hz"),
        (
            TimeHistory(FS, ["middle_drive", "front_drive"], np.zeros((100, 2))),
            "no channel 'rear_drive'",
        ),
    ],
    ids=["stroke", "rate", "channels"],
)
def test_play_bad_drive_exits_2(tmp_path, capsys, drive, match):
    p = tmp_path / "bad.mcap"
    write_mcap(p, {"/drive": drive})
    assert main(["play", str(p), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert match in captured.err and "Traceback" not in captured.err


def _moving_drive(v=0.5, amp=0.01):
    """Within every per-sample limit, but starting and ending at ~v m/s: a
    sine of 32 half periods from one zero crossing to the next."""
    w = v / amp
    t = np.arange(round(32 * np.pi / w * FS) + 1) / FS
    x = amp * np.sin(w * t)
    chans = [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")]
    return TimeHistory(FS, chans, np.c_[x, -0.5 * x], {"source": "test"})


def test_play_moving_drive_refused_exits_2_nothing_recorded(tmp_path, capsys):
    p = tmp_path / "moving.mcap"
    write_mcap(p, {"/drive": _moving_drive()})
    out = tmp_path / "rec.mcap"
    assert main(["play", str(p), "-o", str(out), "--json", "--no-monitor"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "Traceback" not in captured.err
    err = captured.err
    assert "'middle_drive' starts moving at 0.5 m/s" in err
    assert "500 m/s^2, limit +/-60 m/s^2" in err and "--join ramp" in err
    assert not out.exists()  # refused before a driver or a recorder existed


def test_play_join_ramp_plays_within_the_limits(tmp_path, capsys):
    p = tmp_path / "moving.mcap"
    d = _moving_drive()
    write_mcap(p, {"/drive": d})
    out = tmp_path / "rec.mcap"
    code = main(["play", str(p), "--join", "ramp", "-o", str(out), "--json", "--no-monitor"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    res = json.loads(captured.out)
    assert res["tripped"] is False and res["samples"] == d.n_samples
    assert res["join"] == "ramp" and 0.01 <= res["join_in_s"] <= 0.02
    assert 0.01 <= res["join_out_s"] <= 0.02
    rec = read_time_history(out, "/samples")
    sp = rec.samples[:, [rec.index("middle_drive"), rec.index("rear_drive")]]
    assert (np.abs(np.diff(sp, axis=0)) * FS).max() <= 1.0 * (1 + 1e-9)
    assert (np.abs(np.diff(sp, 2, axis=0)) * FS * FS).max() <= 60.0 * (1 + 1e-9)
    n_in = round(res["ramp_in_s"] * FS)
    np.testing.assert_array_equal(sp[n_in : n_in + d.n_samples], d.samples)
    # the human summary says so; the config can make it the default
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[safety]\njoin = "ramp"\n')
    assert main(["play", str(p), "--config", str(cfg), "--no-monitor"]) == 0
    assert "join ramps added" in capsys.readouterr().out
    assert main(["play", str(p), "--config", str(cfg), "--join", "refuse", "--no-monitor"]) == 2


def test_play_missing_file_exits_2(tmp_path, capsys):
    assert main(["play", str(tmp_path / "nope.mcap")]) == 2
    assert "no such drive file" in capsys.readouterr().err


def test_play_bad_config_exits_2(drive_mcap, tmp_path, capsys):
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[safety]\nramp_velocity_fraction = 3.0\n")
    assert main(["play", str(drive_mcap), "--config", str(cfg)]) == 2
    assert "ramp_velocity_fraction" in capsys.readouterr().err


def test_play_clock_options_exclusive(drive_mcap, capsys):
    with pytest.raises(SystemExit) as e:
        main(["play", str(drive_mcap), "--realtime", "--virtual"])
    assert e.value.code == 2


@pytest.mark.slow
def test_sigkill_loses_at_most_about_a_second(tmp_path):
    """A `rigctl play --realtime` killed with SIGKILL mid-run: after `recover`
    the recording holds everything but (at most) the last second."""
    p = tmp_path / "long.mcap"
    write_mcap(p, {"/drive": _drive(duration_s=20.0)})
    out = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("RIGCTL_CONFIG", None)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from rigctl.cli import main; sys.exit(main())",
            "play",
            str(p),
            "-o",
            str(out),
            "--realtime",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        first = tmp_path / "first.mcap"
        # The header is on disk from the start, the samples from the first
        # hand-over: what the file holds then (d_first, s of data) anchors the
        # run's data clock to the wall clock.
        while True:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "recording never started"
            if out.exists():
                t_first = time.monotonic()
                first.write_bytes(out.read_bytes())
                try:
                    recover(first, tmp_path / "first-fixed.mcap")
                    break
                except FormatError:  # no message handed over yet
                    pass
            time.sleep(0.01)
        time.sleep(3.4)  # mid-chunk: the worst case loses nearly a whole open chunk
        t_kill = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    d_first = read_time_history(tmp_path / "first-fixed.mcap", "/samples").duration
    fixed = tmp_path / "fixed.mcap"
    recover(out, fixed)
    rec = read_time_history(fixed, "/samples")
    assert rec.start_time == 0.0
    # the real-time loop had played about d_first + (t_kill - t_first) s when killed
    reached = d_first + (t_kill - t_first)
    missing = reached - rec.duration
    print(f"lost {missing:.3f} s of {reached:.3f} s")
    assert missing <= 1.1, f"{missing:.3f} s lost of {reached:.3f} s"
    assert rec.duration > 2.0
    events = read_records(fixed, "/events")
    assert events and events[0]["reason"] == "ramp_in"


def test_progress_line_only_on_a_terminal(drive_mcap, capsys, monkeypatch):
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True)
    assert main(["play", str(drive_mcap)]) == 0
    out = capsys.readouterr().out
    progress = [p for p in out.split("\r") if "played" in p and "left" in p]
    assert progress, out
    last = progress[-1].splitlines()[0]
    # the final line: the whole drive played, nothing left, live RMS of the main channels
    assert "0.5 s played" in last and "0.0 s left" in last
    assert "middle_lvdt" in last and "rear_load" in last and "front_lvdt" in last
    assert "played 0.500 s (500 samples)" in out  # then the summary


def test_progress_rms_is_the_last_second(rig_config):
    import io
    import re

    from rigctl.cli.progress import ProgressDisplay
    from rigctl.runtime.loop import BlockConsumer
    from rigctl.runtime.play import play_drive

    class Keep(BlockConsumer):
        def __init__(self, capacity):
            super().__init__(capacity=capacity)
            self.rows = []

        def handle_block(self, block):
            self.rows.append(block.values.copy())

    stream = io.StringIO()
    disp = ProgressDisplay(stream, interval_s=0.0)
    keep = Keep(capacity=10_000)
    play_drive(
        rig_config,
        _drive(duration_s=2.0, amp=0.02),
        clock="virtual",
        progress=disp,
        consumers=[keep],
        handle_signals=False,
    )
    assert disp.lines > 10
    final = stream.getvalue().split("\r")[-1]
    assert final.startswith("ramp_out") and final.endswith("\n")
    # the RMS shown is over the last second of data (here: the 1 s ramp out)
    shown = float(re.search(r"middle_lvdt ([-+0-9.e]+) m", final).group(1))
    last = np.concatenate(keep.rows)[-1000:, 1]
    assert shown == pytest.approx(np.sqrt(np.mean(last**2)), rel=5e-3)


@pytest.mark.slow
def test_ctrl_c_ramps_home_and_finishes_the_recording(tmp_path):
    """SIGINT twice to a real-time `rigctl play`: exit 1 after a ramp to home,
    the operator is told, and the recording is complete (no recover needed)."""
    p = tmp_path / "long.mcap"
    write_mcap(p, {"/drive": _drive(duration_s=20.0)})
    out = tmp_path / "aborted.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("RIGCTL_CONFIG", None)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from rigctl.cli import main; sys.exit(main())",
            "play",
            str(p),
            "-o",
            str(out),
            "--realtime",
            "--json",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 60
        while not (out.exists() and out.stat().st_size > 0):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "recording never started"
            time.sleep(0.01)
        time.sleep(1.0)  # into the drive (the ramp in is 1 s)
        proc.send_signal(signal.SIGINT)
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, stderr.decode()
    err = stderr.decode()
    assert "ramping the actuators to home" in err and "the ramp is not skipped" in err
    res = json.loads(stdout)
    assert res["tripped"] is True and res["trip"]["type"] == "abort"
    assert "SIGINT" in res["trip"]["message"]
    rec = read_time_history(out, "/samples")  # a finished file: no recover needed
    sp = np.c_[rec["middle_drive"], rec["rear_drive"]]
    assert np.abs(np.diff(sp, axis=0)).max() * FS <= 1.0
    np.testing.assert_array_equal(sp[-1], [0.0, 0.0])
    events = read_records(out, "/events")
    assert any(e["type"] == "abort" for e in events)
    assert read_records(out, "/summary")[0]["tripped"] is True
