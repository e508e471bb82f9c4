"""Monitoring across processes on loopback: `rigctl play --realtime` on the
simulated rig, two `rigctl monitor --json` subscribers (one recording) and
the zenoh-only example subscriber; once peer to peer, once through a Zenoh
router (a Python session in router mode: zenohd is not installable here)
with a remote abort. Every subprocess is ended by its pid in a finally."""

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
import zenoh

from rigctl.dsp.filtering import fade_ends
from rigctl.io.mcap import read_records, read_time_history, write_mcap
from rigctl.monitoring.client import MonitorClient, drain
from rigctl.monitoring.session import KeyExpressions, build_zenoh_config
from rigctl.signals import Channel, TimeHistory

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]
ROOT = Path(__file__).resolve().parents[2]
RIGCTL = [sys.executable, "-c", "import sys; from rigctl.cli import main; sys.exit(main())"]
EXAMPLE = [sys.executable, str(ROOT / "tools" / "example_subscriber.py")]
FS = 1000.0
KEYS = KeyExpressions("rigctl/sim-rig")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def write_drive(path: Path, duration_s: float, amp: float = 0.01, f: float = 2.0) -> Path:
    t = np.arange(round(duration_s * FS)) / FS
    x = fade_ends(amp * np.sin(2 * np.pi * f * t)[:, None], round(0.1 * FS))[:, 0]
    chans = [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")]
    write_mcap(path, {"/drive": TimeHistory(FS, chans, np.c_[x, -x])})
    return path


def write_rig(path: Path, *, mode: str, listen: list[str], connect: list[str]) -> Path:
    path.write_text(
        "[monitoring]\n"
        f'mode = "{mode}"\n'
        f"listen = {json.dumps(listen)}\n"
        f"connect = {json.dumps(connect)}\n"
    )
    return path


class Procs:
    """Subprocesses with their output in files (a pipe could fill and block them)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.procs: dict[str, subprocess.Popen] = {}
        self.env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.env.pop("RIGCTL_CONFIG", None)

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        out = open(self.folder / f"{name}.out", "wb")  # noqa: SIM115 (closed by the child's exit)
        err = open(self.folder / f"{name}.err", "wb")  # noqa: SIM115
        p = subprocess.Popen(argv, stdout=out, stderr=err, env=self.env, cwd=self.folder)
        out.close()
        err.close()
        self.procs[name] = p
        return p

    def lines(self, name: str) -> list[str]:
        return (self.folder / f"{name}.out").read_text().splitlines()

    def stderr(self, name: str) -> str:
        return (self.folder / f"{name}.err").read_text()

    def wait_for(self, name: str, text: str, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not any(text in line for line in self.lines(name)):
            p = self.procs[name]
            assert p.poll() is None, f"{name} exited {p.returncode}: {self.stderr(name)}"
            assert time.monotonic() < deadline, f"{name} never printed {text!r}"
            time.sleep(0.05)

    def stop(self, name: str, timeout_s: float = 15.0) -> int:
        p = self.procs[name]
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
        return p.wait(timeout=timeout_s)

    def kill_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)


def monitor_lines(procs: Procs, name: str) -> list[dict]:
    return [json.loads(line) for line in procs.lines(name)]


def check_monitor_saw_every_block(objs: list[dict]) -> int:
    """Sequence numbers 0..N-1 in order, N the count the rig published."""
    seqs = [o["seq"] for o in objs if o["kind"] == "samples"]
    finals = [o for o in objs if o["kind"] == "state" and "summary" in o]
    assert finals, "the monitor never saw the end of the run"
    published = finals[-1]["summary"]["monitor_published_blocks"]
    assert finals[-1]["summary"]["monitor_dropped_blocks"] == 0
    assert seqs == list(range(published))
    closing = objs[-1]
    assert closing["kind"] == "monitor" and closing["status"] == "closed"
    assert closing["blocks_missing"] == 0 and closing["blocks_out_of_order"] == 0
    assert closing["decode_errors"] == 0 and closing["blocks_dropped"] == 0
    return published


def check_example_saw(procs: Procs, n_blocks: int) -> None:
    lines = procs.lines("example")
    assert lines[-1] == f"summary blocks={n_blocks} missing=0 out_of_order=0 dropped=0", lines[-3:]
    seqs = [int(line.split()[1].split("=")[1]) for line in lines if line.startswith("samples")]
    assert seqs == list(range(n_blocks))
    assert any(
        line.startswith("state finished") or line.startswith("state aborted") for line in lines
    )


def test_peer_to_peer_every_block_reaches_every_subscriber(tmp_path):
    pa, pb, pc, pp = (free_port() for _ in range(4))
    drive = write_drive(tmp_path / "drive.mcap", 3.0)
    rig = write_rig(
        tmp_path / "rig.toml", mode="peer", listen=[ep(pp)], connect=[ep(pa), ep(pb), ep(pc)]
    )
    procs = Procs(tmp_path)
    probe = None
    try:
        # The subscribers listen and the rig connects to them: they are there
        # before the rig's session opens, so they see the run from block 0.
        procs.start(
            "mon_a",
            [
                *RIGCTL,
                "monitor",
                "--json",
                "--listen",
                ep(pa),
                "--connect",
                ep(pp),
                "--duration",
                "90",
            ],
        )
        procs.start(
            "mon_b",
            [
                *RIGCTL,
                "monitor",
                "--json",
                "--listen",
                ep(pb),
                "--connect",
                ep(pp),
                "--duration",
                "90",
                "--record",
                str(tmp_path / "live.mcap"),
            ],
        )
        procs.start("example", [*EXAMPLE, "--listen", ep(pc), "--duration", "90"])
        for name in ("mon_a", "mon_b"):
            procs.wait_for(name, '"status": "ready"')
        procs.wait_for("example", "ready")
        play = procs.start(
            "play",
            [
                *RIGCTL,
                "play",
                str(drive),
                "--realtime",
                "--config",
                str(rig),
                "-o",
                str(tmp_path / "rec.mcap"),
                "--json",
            ],
        )
        # The info queryable, asked from yet another process-independent session.
        probe = MonitorClient(build_zenoh_config(mode="peer", listen=[], connect=[ep(pp)]), KEYS)
        info = None
        while info is None and play.poll() is None:
            info = probe.query_info(0.5)
        assert info is not None, f"info never answered: {procs.stderr('play')}"
        assert info["rig"] == "sim-rig" and len(info["channels"]) == 9
        assert play.wait(timeout=60) == 0, procs.stderr("play")
        time.sleep(0.5)  # the last messages are in flight
        for name in ("mon_a", "mon_b", "example"):
            assert procs.stop(name) == 0, procs.stderr(name)
    finally:
        if probe is not None:
            probe.close()
        procs.kill_all()
    result = json.loads(procs.lines("play")[-1])
    assert not result["tripped"] and result["dropped_blocks"] == 0
    assert "WARNING" not in procs.stderr("play")
    n_a = check_monitor_saw_every_block(monitor_lines(procs, "mon_a"))
    n_b = check_monitor_saw_every_block(monitor_lines(procs, "mon_b"))
    assert n_a == n_b
    check_example_saw(procs, n_a)
    # The live recording is the rig's own recording, sample for sample.
    rec = read_time_history(tmp_path / "rec.mcap", "/samples")
    live = read_time_history(tmp_path / "live.mcap", "/samples")
    assert live.channels == rec.channels
    np.testing.assert_array_equal(live.samples, rec.samples)
    assert [e["reason"] for e in read_records(tmp_path / "live.mcap", "/events")] == [
        e["reason"] for e in read_records(tmp_path / "rec.mcap", "/events")
    ]
    assert read_records(tmp_path / "live.mcap", "/summary")[0]["samples"] == 3000


def test_through_a_router_with_a_remote_abort(tmp_path):
    pr = free_port()
    drive = write_drive(tmp_path / "drive.mcap", 6.0, amp=0.02, f=1.0)
    # The rig is a client of the lab's router (a peer would work too).
    rig = write_rig(tmp_path / "rig.toml", mode="client", listen=[], connect=[ep(pr)])
    router = zenoh.open(build_zenoh_config(mode="router", listen=[ep(pr)], connect=[]))
    procs = Procs(tmp_path)
    operator = None
    try:
        for name in ("mon_a", "mon_b"):
            procs.start(
                name, [*RIGCTL, "monitor", "--json", "--connect", ep(pr), "--duration", "90"]
            )
        procs.start("example", [*EXAMPLE, "--connect", ep(pr), "--duration", "90"])
        operator = MonitorClient(
            build_zenoh_config(mode="client", listen=[], connect=[ep(pr)]), KEYS
        )
        for name in ("mon_a", "mon_b"):
            procs.wait_for(name, '"status": "ready"')
        procs.wait_for("example", "ready")
        time.sleep(0.3)  # the subscriptions reach the router
        play = procs.start(
            "play",
            [
                *RIGCTL,
                "play",
                str(drive),
                "--realtime",
                "--config",
                str(rig),
                "-o",
                str(tmp_path / "rec.mcap"),
                "--json",
            ],
        )
        deadline = time.monotonic() + 60
        in_drive = False
        while not in_drive:
            assert play.poll() is None, procs.stderr("play")
            assert time.monotonic() < deadline, "the drive phase never started"
            m = drain(operator, 0.1)
            in_drive = m is not None and m.kind == "state" and m.body.get("phase") == "drive"
        info = operator.query_info(2.0)
        assert info is not None and info["state"]["phase"] == "drive"
        time.sleep(0.5)
        # The abort from another process: `rigctl monitor --abort` through the router.
        procs.start(
            "abort",
            [
                *RIGCTL,
                "monitor",
                "--abort",
                "strap loose",
                "--sender",
                "operator-e2e@control-room",
                "--connect",
                ep(pr),
                "--json",
            ],
        )
        assert procs.procs["abort"].wait(timeout=30) == 0, procs.stderr("abort")
        ack = json.loads(procs.lines("abort")[-1])
        assert ack["acknowledged"] is True and ack["run_active"] is True
        assert play.wait(timeout=60) == 1, procs.stderr("play")
        time.sleep(0.5)
        for name in ("mon_a", "mon_b", "example"):
            assert procs.stop(name) == 0, procs.stderr(name)
    finally:
        if operator is not None:
            operator.close()
        procs.kill_all()
        router.close()
    result = json.loads(procs.lines("play")[-1])
    assert result["tripped"] and result["trip"]["type"] == "abort"
    assert result["trip"]["source"] == "zenoh"
    details = result["trip"]["details"]
    assert details["sender_claim"] == "operator-e2e@control-room"
    assert details["reason_claim"] == "strap loose"
    # the rig's one connection is the router: nobody is authenticated to the rig
    assert details["authenticated_identity"] == "unauthenticated"
    assert [c["whatami"] for c in details["connections"]] == ["router"]
    assert 500 < result["samples"] < 6000  # stopped part-way through the drive
    rec = tmp_path / "rec.mcap"
    aborts = [e for e in read_records(rec, "/events") if e["type"] == "abort"]
    assert len(aborts) == 1
    assert aborts[0]["source"] == "zenoh" and "cmd/abort" in aborts[0]["message"]
    sp = read_time_history(rec, "/samples").select(["middle_drive", "rear_drive"]).samples
    played = read_time_history(drive, "/drive").samples
    assert np.abs(np.diff(sp, axis=0)).max() <= np.abs(np.diff(played, axis=0)).max() * 1.01
    np.testing.assert_allclose(sp[-1], [0.0, 0.0], atol=1e-12)  # home
    for name in ("mon_a", "mon_b"):
        objs = monitor_lines(procs, name)
        n = check_monitor_saw_every_block(objs)
        assert [o for o in objs if o["kind"] == "state" and "summary" in o][-1][
            "state"
        ] == "aborted"
        ev = [o for o in objs if o["kind"] == "event" and o["type"] == "abort"]
        assert ev and ev[0]["source"] == "zenoh"
    check_example_saw(procs, n)
