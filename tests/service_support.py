"""Helpers of the service tests (tests/service): a `rigctl serve` subprocess on loopback with a
free port, its own state and lock directories, and drives to play."""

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

from rigctl.client import RigClient, ServiceUnavailable
from rigctl.dsp.filtering import fade_ends
from rigctl.io.mcap import write_mcap
from rigctl.signals import Channel, TimeHistory

ROOT = Path(__file__).resolve().parents[2]
RIGCTL = [sys.executable, "-c", "import sys; from rigctl.cli import main; sys.exit(main())"]
FS = 1000.0
PREFIX = "rigctl/sim-rig"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_drive(path: Path, duration_s: float, amp: float = 0.01, f: float = 2.0) -> Path:
    t = np.arange(round(duration_s * FS)) / FS
    x = fade_ends(amp * np.sin(2 * np.pi * f * t)[:, None], round(0.1 * FS))[:, 0]
    chans = [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")]
    write_mcap(path, {"/drive": TimeHistory(FS, chans, np.c_[x, -x])})
    return path


def write_rig(
    path: Path,
    folder: Path,
    port: int,
    *,
    lease_s: float = 1.0,
    extra: str = "",
    service_extra: str = "",
) -> Path:
    path.write_text(
        "[monitoring]\n"
        f'listen = ["tcp/127.0.0.1:{port}"]\n'
        f"{extra}"
        "[service]\n"
        f'state_dir = "{folder / "state"}"\n'
        f'lock_dir = "{folder / "lock"}"\n'
        f"lease_timeout_s = {lease_s}\n"
        "zero_frames = 50\n"
        f"{service_extra}"
    )
    return path


class Service:
    """One `rigctl serve` process; output in files (a pipe could fill and block it)."""

    def __init__(self, folder: Path, config: Path, port: int, *args: str) -> None:
        self.folder, self.config, self.port = folder, config, port
        self.endpoint = f"tcp/127.0.0.1:{port}"
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        env.pop("RIGCTL_CONFIG", None)
        self.env = env
        self.out = folder / "serve.out"
        self.err = folder / "serve.err"
        with open(self.out, "wb") as out, open(self.err, "wb") as err:
            self.proc = subprocess.Popen(
                [*RIGCTL, "serve", "--config", str(config), *args],
                stdout=out,
                stderr=err,
                env=env,
                cwd=folder,
            )

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while "held at rest" not in self.out.read_text():
            assert self.proc.poll() is None, f"serve exited {self.proc.returncode}: {self.stderr()}"
            assert time.monotonic() < deadline, f"serve never became ready: {self.stderr()}"
            time.sleep(0.05)

    def stderr(self) -> str:
        return self.err.read_text()[-4000:]

    def client(self, name: str = "test", **kw) -> RigClient:
        return RigClient([self.endpoint], PREFIX, client=name, **kw)

    def log(self) -> list[dict]:
        path = self.folder / "state" / "service-log.jsonl"
        return [json.loads(line) for line in path.read_text().splitlines()]

    def stop(self, timeout_s: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=timeout_s)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


def wait_status(client: RigClient, pred, timeout_s: float = 30.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            st = client.status()
        except ServiceUnavailable:
            st = None
        if st is not None and pred(st):
            return st
        assert time.monotonic() < deadline, f"status never matched: {st}"
        time.sleep(0.05)


def wait_running(
    client: RigClient, job: str, after_s: float = 0.0, timeout_s: float = 30.0
) -> dict:
    """Until ``job`` runs and its drive has begun (the ramp in is over, plus ``after_s``)."""
    deadline = time.monotonic() + timeout_s
    while True:
        rec = client.status(job)["job"]
        if rec["status"] == "running":
            break
        assert rec["status"] == "queued", rec
        assert time.monotonic() < deadline
        time.sleep(0.02)
    time.sleep(1.2 + after_s)  # the ramp in of a drive from rest at home takes ramp_min_time_s
    return client.status(job)["job"]
