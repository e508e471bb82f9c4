"""`rigctl play DRIVE --service` (or a plain `rigctl play` while a service
holds the rig) against a running `rigctl serve`, across
processes on loopback: the same result object and exit codes as a standalone
`rigctl play` (0 clean, 1 aborted, 2 a bad drive), the drive uploaded and the
recording made on the service's side. Every subprocess is ended by its pid."""

from __future__ import annotations

import json
import os
import subprocess
import time

import pytest

from rigctl.io.mcap import read_time_history
from tests.service_support import RIGCTL, free_port, wait_running, write_drive

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def _play(svc, *args, **kw):
    return subprocess.run(
        [*RIGCTL, "play", *args, "--config", str(svc.config)],
        check=False,
        capture_output=True,
        text=True,
        env=svc.env,
        cwd=svc.folder,
        timeout=120,
        **kw,
    )


def test_play_through_the_service_gives_play_s_result(service_factory, tmp_path):
    svc = service_factory()  # virtual time: the sim plays faster than real time
    drive = write_drive(tmp_path / "short.mcap", 1.5)
    r = _play(svc, str(drive), "--service", "--connect", svc.endpoint, "--json")
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout)
    assert res["samples"] == 1500 and res["tripped"] is False and res["trip"] is None
    assert res["clock"] == "virtual" and res["process"] == "inline"
    # the recording is the service's, and holds the drive as commanded
    rec = read_time_history(res["output"], "/samples")
    th = read_time_history(drive, "/drive")
    played = rec["middle_drive"]  # ramps (from and to rest at home) and the drive
    assert rec.duration >= 1.5 + res["ramp_in_s"] + res["ramp_out_s"] - 0.01
    assert played.max() == pytest.approx(th["middle_drive"].max(), abs=1e-9)
    assert played.min() == pytest.approx(th["middle_drive"].min(), abs=1e-9)
    assert str(svc.folder / "state" / "recordings") in res["output"]
    # the service uploaded it and logged who played it
    log = svc.log()
    assert any(x["command"] == "drives/put" and x["client"] == "rigctl play" for x in log)
    assert any(x["command"] == "play" and x["accepted"] for x in log)
    # the text summary of play, from the service's result
    r = _play(svc, str(drive), "--service")  # endpoints from the rig file
    assert r.returncode == 0, r.stderr[-3000:]
    assert "played 1.500 s (1500 samples)" in r.stdout and "on the service: done" in r.stdout
    # a plain play while the service holds the rig goes through it, and says so
    r = _play(svc, str(drive))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "on the service: done" in r.stdout
    assert "the rig is held by rigctl serve (pid " in r.stderr and "through it" in r.stderr
    r = _play(svc, str(drive), "-o", str(tmp_path / "mine.mcap"))
    assert r.returncode == 2 and "--output is the service's business when rigctl serve" in r.stderr
    assert not (tmp_path / "mine.mcap").exists()


def test_an_abort_from_another_client_exits_1(service_factory, tmp_path):
    svc = service_factory("--realtime")
    drive = write_drive(tmp_path / "long.mcap", 20.0)
    proc = subprocess.Popen(
        [*RIGCTL, "play", str(drive), "--service", "--json", "--config", str(svc.config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=svc.env,
        cwd=svc.folder,
    )
    try:
        with svc.client("watcher") as c:
            deadline = time.monotonic() + 60
            job = None
            while job is None and time.monotonic() < deadline:
                cur = c.status()["job"]
                job = cur["id"] if cur and cur["status"] == "running" else None
                time.sleep(0.05)
            assert job is not None, "the play never started on the service"
            wait_running(c, job, after_s=0.5)
            assert c.abort("watcher stops it")["accepted"]
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, err[-3000:]
    res = json.loads(out)
    assert res["tripped"] is True and res["trip"]["type"] == "abort"
    assert 0 < res["samples"] < 20000 and res["process"] == "separate"


def test_refusals_exit_2_and_no_service_exits_1(service_factory, tmp_path):
    svc = service_factory()
    bad = write_drive(tmp_path / "bad.mcap", 1.0, amp=5.0)  # far beyond the stroke
    r = _play(svc, str(bad), "--service")
    assert r.returncode == 2 and "stroke" in r.stderr.lower(), r.stderr[-2000:]
    assert not any(x["command"] == "drives/put" for x in svc.log())  # refused before sending
    good = write_drive(tmp_path / "good.mcap", 1.0)
    r = _play(svc, str(good), "--connect", svc.endpoint)
    assert r.returncode == 2 and "add --service" in r.stderr
    r = _play(svc, str(good), "--service", "-o", str(tmp_path / "x.mcap"))
    assert r.returncode == 2 and "--output" in r.stderr
    nobody = f"tcp/127.0.0.1:{free_port()}"
    r = _play(svc, str(good), "--service", "--connect", nobody)
    assert r.returncode == 1 and "cannot connect" in r.stderr, r.stderr[-2000:]
    assert os.path.exists(svc.folder / "state")
