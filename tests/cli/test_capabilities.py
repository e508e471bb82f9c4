"""The CLI asks drivers what they can do, never their names:
``--virtual`` is refused, exit 2 and nothing moved, on a driver that cannot
run in virtual time (the CAN driver with the lock-step emulator, a lab's
hardware-like driver); a lab's own simulation loaded by ``package.module:Class``
gets virtual time; a lab driver that declares nothing runs on the wall clock."""

from __future__ import annotations

import json
import time
import uuid
from pathlib import Path

import can.interfaces.virtual
import numpy as np
import pytest

from rigctl.cli import main
from rigctl.config import load_rig_config
from rigctl.io.mcap import read_time_history, write_mcap
from rigctl.signals import Channel, TimeHistory
from tests.iteration_support import make_short_target, quick_rig_file

FS = 1000.0
TESTS = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(autouse=True)
def _no_env_config(monkeypatch):
    monkeypatch.delenv("RIGCTL_CONFIG", raising=False)


@pytest.fixture(scope="module")
def short_target(tmp_path_factory):
    return make_short_target(tmp_path_factory.mktemp("target") / "short.mcap")


@pytest.fixture
def lab_rig(monkeypatch):
    """The module ``lab_rig`` (tests/lab_rig.py) importable, its record cleared."""
    monkeypatch.syspath_prepend(str(TESTS))
    import lab_rig

    lab_rig.INSTANCES.clear()
    return lab_rig


def _drive_file(tmp_path, duration_s=0.3, amp=0.005):
    t = np.arange(round(duration_s * FS)) / FS
    x = 0.5 * amp * (1.0 - np.cos(2 * np.pi * t / duration_s))  # at rest at both ends
    chans = [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")]
    p = tmp_path / "drive.mcap"
    write_mcap(p, {"/drive": TimeHistory(FS, chans, np.c_[x, -x])})
    return p


def _rig_file(tmp_path, driver_toml: str) -> Path:
    p = tmp_path / "rig.toml"
    p.write_text(
        driver_toml + "\n[monitoring]\nenabled = false\n[safety]\nramp_min_time_s = 0.05\n"
    )
    return p


# ------------------------------------------------------------------- CAN


def test_virtual_on_the_can_driver_is_refused_and_the_rig_never_moves(tmp_path, capsys):
    """Before the fix the lock-step emulator was driven 4.3x faster than real
    time; now ``--virtual`` exits 2 before the bus is even opened."""
    from drivers.can.emulator import CanRigEmulator

    channel = f"caps-{uuid.uuid4().hex[:8]}"
    cfg = _rig_file(
        tmp_path,
        f'[driver]\nname = "can"\n[driver.settings]\nchannel = "{channel}"\nrx_timeout_s = 0.5\n',
    )
    rig = load_rig_config(cfg, env={})
    emu = CanRigEmulator(
        rig, {"channel": channel, "emulator": {"noise": False, "seed": 1}}, mode="lockstep"
    ).start()
    drive = _drive_file(tmp_path)
    try:
        t0, stats0 = emu.time_s, dict(emu.stats)
        code = main(
            ["play", str(drive), "--virtual", "--config", str(cfg), "--json", "--no-monitor"]
        )
        err = capsys.readouterr().err
        assert code == 2, err
        assert "driver 'can' cannot run in virtual time" in err and "nothing moved" in err
        assert "Traceback" not in err
        # The emulator saw nothing: no setpoint frame, not one step of its plant.
        assert emu.stats == stats0 and emu.stats["setpoints"] == 0 and emu.stats["steps"] == 0
        assert emu.time_s == t0
        np.testing.assert_array_equal(emu.received_setpoints, [0.0, 0.0])
        # The same rig and drive on its default clock do move it: the check above can fail.
        code = main(["play", str(drive), "--config", str(cfg), "--json", "--no-monitor"])
        res = json.loads(capsys.readouterr().out)
        assert code == 0 and res["clock"] == "realtime" and res["samples"] == 300
        assert emu.stats["setpoints"] > 300 and emu.time_s > t0
    finally:
        emu.close()
    assert channel not in can.interfaces.virtual.channels  # no bus left open


# -------------------------------------------------------------- lab drivers


def test_a_lab_driver_declaring_nothing_plays_on_the_wall_clock(tmp_path, capsys, lab_rig):
    cfg = _rig_file(tmp_path, '[driver]\nname = "lab_rig:LabRig"\n')
    drive = _drive_file(tmp_path)
    t0 = time.perf_counter()
    code = main(["play", str(drive), "--config", str(cfg), "--json", "--no-monitor"])
    elapsed = time.perf_counter() - t0
    res = json.loads(capsys.readouterr().out)
    assert code == 0 and res["clock"] == "realtime" and res["samples"] == 300
    # paced: the command took at least the run's cycles of wall time
    assert elapsed >= 0.9 * res["cycles"] / FS
    # On the wall clock the loop runs in a real-time process of its own, which
    # makes its own driver: the copy here only told the clock and never moved.
    assert res["process"] == "separate"
    (drv,) = lab_rig.INSTANCES
    assert drv.activated == 0 and drv.exchanges == 0


@pytest.mark.parametrize("command", ["play", "iterate", "identify"])
def test_virtual_on_a_lab_driver_declaring_nothing_exits_2_untouched(
    tmp_path, capsys, lab_rig, short_target, command
):
    cfg = _rig_file(tmp_path, '[driver]\nname = "lab_rig:LabRig"\n')
    args = {
        "play": [str(_drive_file(tmp_path))],
        "iterate": [str(short_target), "--session", str(tmp_path / "s")],
        "identify": ["-o", str(tmp_path / "frf.mcap")],
    }[command]
    code = main([command, *args, "--virtual", "--config", str(cfg), "--no-monitor"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "driver 'lab-rig' cannot run in virtual time" in err and "nothing moved" in err
    assert all(d.configured == 0 and d.exchanges == 0 for d in lab_rig.INSTANCES)
    # refused before anything was written: no FRF, no session directory
    assert not (tmp_path / "frf.mcap").exists() and not (tmp_path / "s").exists()


def test_a_lab_simulation_iterates_in_virtual_time(
    tmp_path, capsys, lab_rig, short_target, monkeypatch
):
    """The issue's lab simulation ran on the wall clock with SCHED_FIFO (5
    iterations in ~500 s); declaring virtual_time, it iterates as fast as the
    machine allows (the real-time clock is never started, so nothing waits
    for a deadline), and its declared state is saved with every iteration."""
    from rigctl.runtime.clock import RealTimeClock

    def refuse(self, period_s):
        raise AssertionError("the real-time clock was started for a virtual-time driver")

    monkeypatch.setattr(RealTimeClock, "start", refuse)
    target = short_target
    cfg = quick_rig_file(tmp_path, '[driver]\nname = "lab_rig:LabSimRig"\n')
    session = tmp_path / "s"
    code = main(
        [
            "iterate",
            str(target),
            "--session",
            str(session),
            "--max-iterations",
            "2",
            "--initial-drive",
            "frf",
            "--config",
            str(cfg),
            "--json",
            "--no-monitor",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code in (0, 1) and out["clock"] == "virtual" and out["iterations"] == 2
    duration = read_time_history(target, "/target").duration
    motion_s = 40.0 + out["iterations"] * duration  # identification + the plays, ramps aside
    (drv,) = lab_rig.INSTANCES
    assert drv.configured == 1 and drv.exchanges > motion_s * FS
    assert (session / "rig-state-0.pkl").exists()
    assert all((session / f"iter-00{k}" / "rig-state.pkl").exists() for k in (1, 2))
