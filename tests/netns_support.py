"""Running a test inside a private network namespace (``unshare -n``), for the
tests that use python-can's ``udp_multicast`` interface between processes.

The outer test calls :func:`run_inside_netns`, which re-executes one inner
test of the same file under ``unshare -n`` with loopback up (and a multicast
route on it) and an environment flag set; the inner test runs only when the
flag is set, and first checks that loopback is the only interface, so no
multicast packet can ever leave the machine. Where namespaces are not
permitted, or msgpack (needed by udp_multicast) is missing, the outer test
is skipped.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GROUP = "239.74.163.2"
NS_SETUP = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"


def why_no_netns() -> str | None:
    """Why a private network namespace cannot be used here, or None."""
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


def run_inside_netns(test_file: str | Path, inner: str, flag: str, timeout_s: float) -> None:
    """Run ``test_file::inner`` under ``unshare -n`` with ``flag`` set in its
    environment; assert that it passed (skip where namespaces cannot be made;
    skip when already inside, where ``flag`` is set)."""
    if os.environ.get(flag):
        pytest.skip("already inside the namespace")
    reason = why_no_netns()
    if reason:
        pytest.skip(reason)
    target = f"{Path(test_file).resolve()}::{inner}"
    cmd = [
        "unshare",
        "-n",
        "sh",
        "-c",
        f"{NS_SETUP} && exec {sys.executable} -m pytest {target} -q -x -p no:cacheprovider",
    ]
    r = subprocess.run(
        cmd,
        check=False,
        env={**os.environ, flag: "1"},
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-3000:]
    assert "1 passed" in r.stdout
