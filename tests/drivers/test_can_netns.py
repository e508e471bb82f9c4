"""The CAN driver and the emulator in two processes over python-can's
``udp_multicast`` interface, inside a private network namespace.

The outer test re-executes this file under ``unshare -n`` with loopback up
(and a multicast route on it); only there does the inner test run, and it
first checks that loopback is the only interface, so no multicast packet
can ever leave the machine. Where namespaces are not permitted, or msgpack
(needed by python-can's udp_multicast) is missing, the test is skipped.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.base import Status

ROOT = Path(__file__).resolve().parents[2]
# Not RIGCTL_*: those are configuration overrides.
INNER = "CAN_NETNS_INNER_TEST"
GROUP = "239.74.163.2"
NS_SETUP = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"


def _why_no_netns() -> str | None:
    if importlib.util.find_spec("msgpack") is None:
        return "python-can's udp_multicast interface needs the 'msgpack' package"
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"{tool!r} not found: cannot make a private network namespace"
    try:
        r = subprocess.run(
            ["unshare", "-n", "sh", "-c", NS_SETUP],
            check=False,
            capture_output=True,
            text=True,
            timeout=20,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"unshare -n failed: {exc}"
    if r.returncode != 0:
        return f"private network namespaces not permitted here: {r.stderr.strip()}"
    return None


@pytest.mark.netns
@pytest.mark.slow
def test_driver_and_emulator_in_two_processes_over_udp_multicast():
    if os.environ.get(INNER):
        pytest.skip("already inside the namespace")
    reason = _why_no_netns()
    if reason:
        pytest.skip(reason)
    inner = f"{Path(__file__).resolve()}::test_inside_the_namespace"
    cmd = [
        "unshare",
        "-n",
        "sh",
        "-c",
        f"{NS_SETUP} && exec {sys.executable} -m pytest {inner} -q -x -p no:cacheprovider",
    ]
    r = subprocess.run(
        cmd,
        check=False,
        env={**os.environ, INNER: "1"},
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "1 passed" in r.stdout


def test_inside_the_namespace():
    if not os.environ.get(INNER):
        pytest.skip("runs only inside the private network namespace the outer test makes")
    # Never multicast outside the namespace: loopback must be the only interface.
    assert [name for _i, name in socket.if_nameindex()] == ["lo"]
    from drivers.can import CanDriver
    from rigctl.config import load_rig_config

    port = 43000 + os.getpid() % 1000
    emu = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "drivers.can.emulator",
            "--interface",
            "udp_multicast",
            "--channel",
            GROUP,
            "--port",
            str(port),
            "--duration",
            "60",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = emu.stdout.readline()
        assert line.startswith("emulator: lockstep on udp_multicast"), line + emu.stderr.read()
        rig = load_rig_config(env={}, overrides={"driver.name": "can"})
        drv = CanDriver(
            rig,
            {
                "interface": "udp_multicast",
                "channel": GROUP,
                "bitrate": None,
                "bus_options": {"port": port},
                "connect_timeout_s": 10.0,
                "rx_timeout_s": 0.05,
            },
        )
        with drv:
            drv.configure()
            drv.activate()
            n = 400
            target = np.array([0.01, -0.01])
            statuses = []
            for k in range(n):
                frame = drv.exchange(target * min(1.0, (k + 1) / 300))
                statuses.append(frame.status)
            drv.deactivate()
            assert sum(s == Status.OK for s in statuses) >= n - 5, drv.link_stats
            assert drv.link_stats["lost_frames"] == 0
            # The posts of the other process's plant followed the ramp.
            np.testing.assert_allclose(frame.values[[5, 6]], target, atol=1e-3)
            assert frame.timestamp >= n * drv.period_s * 0.9
        time.sleep(0.05)
    finally:
        emu.terminate()
        emu.wait(timeout=10)
