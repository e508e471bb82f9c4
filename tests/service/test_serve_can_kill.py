"""The service SIGKILLed mid-drive on a CAN rig: the rig comes to rest at home
and stays there, and the service's recording is recoverable.

The service runs its CAN driver in a real-time process of its own, which
also holds the rig at rest between drives: uploads and commands in the
service's process no longer cost the rig its heartbeat (the rig stays
``holding``). Killed, the service leaves that process to notice (its parent
gone), ramp the rig home (source ``"parent"``, in its journal) and exit; the
emulator's own heartbeat watch then holds its rig.

Three processes (the CAN emulator, `RigService` on the CAN driver, this test
with `RigClient`) over python-can's ``udp_multicast`` inside a private
network namespace (tests/netns_support.py): the outer test re-executes this
file under ``unshare -n`` with loopback up; the inner test first checks that
loopback is the only interface. Skipped where namespaces
are not permitted or msgpack is missing."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.netns_support import GROUP, run_inside_netns

ROOT = Path(__file__).resolve().parents[2]
INNER = "SERVE_CAN_NETNS_INNER_TEST"  # not RIGCTL_*: those are configuration overrides

SERVE = """
import json, sys
from rigctl.config import RigConfig
from rigctl.service.service import RigService
rig = RigConfig.model_validate(json.loads(sys.argv[1]))
svc = RigService(rig)
svc.install_signal_handlers()
svc.start()
print("held at rest", flush=True)
try:
    svc.serve_forever()
finally:
    svc.close()
"""


@pytest.mark.netns
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_service_killed_mid_drive_on_a_can_rig():
    run_inside_netns(__file__, "test_inside_the_namespace", INNER, timeout_s=280)


def _recorded_s(tmp_path, job, *, deadline_s, want_s):
    """Seconds of samples recoverable from the job's recording while it is written."""
    import shutil

    from rigctl.io.mcap import read_time_history, recover

    rec = tmp_path / "state" / "recordings" / f"{job}.mcap"
    end, seen = time.monotonic() + deadline_s, 0.0
    while seen <= want_s and time.monotonic() < end:
        time.sleep(0.25)
        try:
            shutil.copyfile(rec, tmp_path / "copy.mcap")
            recover(tmp_path / "copy.mcap", tmp_path / "copy-fixed.mcap")
            seen = read_time_history(tmp_path / "copy-fixed.mcap", "/samples").duration
        except Exception:  # not written yet, or no complete chunk yet
            continue
    return seen


def test_inside_the_namespace(tmp_path):
    if not os.environ.get(INNER):
        pytest.skip("runs only inside the private network namespace the outer test makes")
    assert [name for _i, name in socket.if_nameindex()] == ["lo"]
    from drivers.can import CanDriver
    from rigctl.client import RigClient
    from rigctl.config import RigConfig
    from rigctl.io.mcap import read_time_history, recover
    from tests.service_support import free_port, wait_running, write_drive

    can_port = 44000 + os.getpid() % 1000
    zport = free_port()
    settings = {
        "interface": "udp_multicast",
        "channel": GROUP,
        "bitrate": None,
        "bus_options": {"port": can_port},
        "connect_timeout_s": 10.0,
        "rx_timeout_s": 0.05,
    }
    # 0.25 s of heartbeat on both sides: three Python processes on two shared
    # cores saw a 52 ms gap in the feedback with the default 50 ms.
    safety = {"heartbeat_timeout_s": 0.25}
    rig = {
        "driver": {"name": "can", "settings": settings},
        "safety": safety,
        "monitoring": {"listen": [f"tcp/127.0.0.1:{zport}"]},
        "service": {
            "state_dir": str(tmp_path / "state"),
            "lock_dir": str(tmp_path / "lock"),
            "zero_frames": 50,
            "lease_timeout_s": 2.0,
        },
    }
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    emu_cfg = tmp_path / "emulator.toml"
    emu_cfg.write_text("[safety]\nheartbeat_timeout_s = 0.25\n")
    emu = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "drivers.can.emulator",
            "--config",
            str(emu_cfg),
            "--interface",
            "udp_multicast",
            "--channel",
            GROUP,
            "--port",
            str(can_port),
            "--mode",
            "paced",
            "--duration",
            "200",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,  # never read: it must not fill a pipe
        text=True,
        env=env,
    )
    serve = None
    try:
        line = emu.stdout.readline()
        assert line.startswith("emulator: paced on udp_multicast"), line
        # Output to files: a pipe nobody reads fills up and blocks the writer
        # (the real-time process inherits it and would stop mid-ramp).
        out, err = tmp_path / "serve.out", tmp_path / "serve.err"
        with open(out, "wb") as fo, open(err, "wb") as fe:
            serve = subprocess.Popen(
                [sys.executable, "-c", SERVE, json.dumps(rig)],
                cwd=tmp_path,
                stdout=fo,
                stderr=fe,
                env=env,
            )
        deadline = time.monotonic() + 60
        while "held at rest" not in out.read_text() and time.monotonic() < deadline:
            assert serve.poll() is None, err.read_text()[-3000:]
            time.sleep(0.05)
        assert "held at rest" in out.read_text(), err.read_text()[-3000:]
        write_drive(tmp_path / "long.mcap", 30.0, amp=0.01, f=1.0)
        with RigClient(
            [f"tcp/127.0.0.1:{zport}"], "rigctl/sim-rig", client="lab", timeout_s=10.0
        ) as c:
            c.acquire()
            c.upload(tmp_path / "long.mcap")
            st = c.status()
            # the hold at rest in the real-time process kept the heartbeat through the upload
            assert (st["state"], st["process"], st["lifecycle"]) == (
                "holding",
                "separate",
                "INACTIVE",
            ), st
            assert st["hold_cycles"] > 50, st
            job = c.play("long.mcap")
            # the ramp in (1 s) and 3 s of the drive, so the recording holds > 1.5 s of it
            # even on a loaded machine (consumers slow to start, a chunk still open)
            running = wait_running(c, job, after_s=1.0)
            assert running["status"] == "running", json.dumps(running)[:3000]
            # On a loaded machine the service's recorder may run seconds behind the
            # loop: kill once > 1.5 s of the drive is on disk, read as a copy would be
            seen = _recorded_s(tmp_path, job, deadline_s=60.0, want_s=1.5)
            assert seen > 1.5, f"the recording never held 1.5 s (last {seen} s)"
            serve.send_signal(signal.SIGKILL)
            serve.wait(timeout=10)
        time.sleep(2.5)  # the real-time process's ramp home, or the emulator's own
        cfg = RigConfig.model_validate(
            {"driver": {"name": "can", "settings": settings}, "safety": safety}
        )
        with CanDriver(cfg) as drv:
            drv.configure()
            frames = []
            for _ in range(50):
                f = drv.exchange(np.zeros(2))
                frames.append((f.values.copy(), int(f.status)))
        pos = np.array([v[[5, 6]] for v, _s in frames])
        # the emulator's rig came to rest at home by itself, the controller gone
        assert np.abs(pos).max() < 1e-3, pos[-1]
        assert np.ptp(pos, axis=0).max() < 2e-4
        rec = next((tmp_path / "state" / "recordings").glob("*.mcap"))
        fixed = tmp_path / "fixed.mcap"
        recover(rec, fixed)
        th = read_time_history(fixed, "/samples")
        # at least what was on disk before the kill
        assert th.duration >= seen
        assert np.abs(th["middle_drive"]).max() > 0.005  # it was moving
        # the real-time process saw its parent go and ramped the rig home itself
        jpath = tmp_path / "state" / "rt-journal.json"
        assert jpath.exists(), "no journal of the real-time process: " + err.read_text()[-3000:]
        journal = json.loads(jpath.read_text())
        assert journal["parent_alive"] is False, journal
        assert journal["summary"]["trip"]["source"] == "parent", journal["summary"]
        assert journal["summary"]["trip"]["type"] == "abort", journal["summary"]
    finally:
        for p in (serve, emu):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
