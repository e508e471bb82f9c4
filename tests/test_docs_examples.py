"""The example scripts of docs/api.md run as written, in a fresh process and
an empty folder, on the simulated rig; what the first one prints is what the
page says it prints (the simulated rig is seeded: the run is reproducible)."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from rigctl.io import read_time_history

ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api.md"
BLOCK = re.compile(r"```(python|text)\n(.*?)```", re.S)


def _blocks() -> list[tuple[str, str]]:
    return BLOCK.findall(API.read_text(encoding="utf-8"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(code: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RIGCTL_")}
    # Loopback on a port of its own, so that parallel runs do not meet.
    env["RIGCTL_MONITORING__LISTEN"] = json.dumps([f"tcp/127.0.0.1:{_free_port()}"])
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    script = cwd / "example.py"
    script.write_text(code, encoding="utf-8")
    return subprocess.run(
        [sys.executable, str(script)],
        cwd=cwd,
        env=env,
        check=False,
        capture_output=True,
        text=True,
        timeout=240,
    )


def test_the_page_has_the_two_examples_and_the_printed_output():
    kinds = [k for k, _ in _blocks()]
    assert kinds.count("python") == 2
    assert kinds[kinds.index("python") + 1] == "text"


@pytest.mark.slow
def test_the_session_script_runs_and_prints_what_the_page_says(tmp_path):
    blocks = _blocks()
    i = next(n for n, (k, _) in enumerate(blocks) if k == "python")
    code, expected = blocks[i][1], blocks[i + 1][1]
    done = _run(code, tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout == expected
    work = tmp_path / "lab-session"
    for name in ("target.mcap", "frf.mcap", "check.mcap", "check.csv", "session/session.json"):
        assert (work / name).is_file(), name
    # the CSV is the MCAP recording (run time, ramps included), channel for channel
    mcap, csv = read_time_history(work / "check.mcap"), read_time_history(work / "check.csv")
    assert csv.names == mcap.names and csv.n_samples == mcap.n_samples
    drive = read_time_history(work / "session" / "iter-002" / "drive.mcap")
    assert mcap.n_samples > drive.n_samples  # the ramps in and out around the drive


def test_the_monitoring_script_accounts_for_every_block(tmp_path):
    code = [c for k, c in _blocks() if k == "python"][1]
    done = _run(code, tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    m = re.fullmatch(
        r"tripped=False; published (\d+) blocks \((\d+) dropped by the rig\), "
        r"received (\d+), dropped here (\d+)\n",
        done.stdout,
    )
    assert m, done.stdout
    published, _, received, dropped_here = map(int, m.groups())
    assert published > 100 and received + dropped_here == published
