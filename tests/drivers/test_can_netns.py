"""The CAN driver and the emulator in two processes over python-can's
``udp_multicast`` interface, inside a private network namespace.

The outer test re-executes this file under ``unshare -n``
(tests/netns_support.py): only there does the inner test run, and it first
checks that loopback is the only interface. Skipped where namespaces are not
permitted or msgpack is missing.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.base import Status
from tests.netns_support import GROUP, run_inside_netns

ROOT = Path(__file__).resolve().parents[2]
# Not RIGCTL_*: those are configuration overrides.
INNER = "CAN_NETNS_INNER_TEST"


@pytest.mark.netns
@pytest.mark.slow
def test_driver_and_emulator_in_two_processes_over_udp_multicast():
    run_inside_netns(__file__, "test_inside_the_namespace", INNER, timeout_s=180)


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
