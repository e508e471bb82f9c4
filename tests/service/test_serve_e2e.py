"""`rigctl serve` and `RigClient` across processes, on loopback only: upload,
play, stop, abort, the lease (a second client, a killed one), malformed
requests, the pre-flight of an uploaded drive, the rig lock, SIGTERM, and
user/password authentication. Every subprocess is ended by its pid."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from rigctl.client import CommandRefused, RigClient, ServiceUnavailable
from rigctl.io.mcap import read_records, read_time_history
from tests.service_support import (
    PREFIX,
    RIGCTL,
    Service,
    wait_running,
    wait_status,
    write_drive,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def _at_home(status: dict, tol_m: float = 2e-3) -> bool:
    pos = status["positions_m"]
    return all(v is not None and abs(v) < tol_m for v in pos.values())


def test_upload_play_record_and_log(service_factory, tmp_path):
    svc = service_factory()  # virtual time: the sim plays faster than real time
    drive = write_drive(tmp_path / "sine.mcap", 3.0)
    with svc.client("lab") as c:
        st = c.status()
        assert st["state"] == "holding" and st["lifecycle"] == "INACTIVE"
        # zeroed at start: the static axle loads of the trailer, with their noise
        zero = st["zero"]["channels"]
        assert zero["middle_load"]["mean"] > 1e4 and zero["middle_load"]["std"] >= 0
        assert set(zero) == {"front_lvdt", "middle_lvdt", "rear_lvdt", "middle_load", "rear_load"}
        with pytest.raises(CommandRefused, match="needs the lease"):
            c.play("sine.mcap")
        c.acquire()
        put = c.upload(drive)
        assert put["preflight"] == {"ok": True, "error": None}
        assert put["samples"] == 3000 and put["channels"] == ["middle_drive", "rear_drive"]
        assert [d["name"] for d in c.drives()] == ["sine.mcap"]
        job = c.play("sine.mcap")
        done = c.wait(job, timeout_s=120)
        assert done["status"] == "done", done
        res = c.results(job)
        assert res["samples"] == 3000 and not res["tripped"]
        # a second job after the first: the hold was re-armed in between
        job2 = c.play("sine.mcap")
        assert c.wait(job2, timeout_s=120)["status"] == "done"
        assert _at_home(c.status())
    rec = read_time_history(res["output"], "/samples")
    commanded = rec["middle_drive"]
    np.testing.assert_allclose(commanded.max(), 0.01, rtol=1e-3)  # the drive as uploaded
    events = read_records(res["output"], "/events")
    first = events[0]
    assert first["type"] == "command" and first["command"] == "play"
    assert first["client"] == "lab" and first["request"]["drive"] == "sine.mcap"
    # commands during the job (status polls) go into the recording's events too,
    # but in virtual time the job may end before a poll lands: what counts here is
    # that every command recorded during it is a command record of this service
    assert all(e.get("client") is not None for e in events if e.get("type") == "command")
    log = svc.log()
    cmds = [(r["command"], r["accepted"]) for r in log]
    assert ("play", False) in cmds and ("lease/acquire", True) in cmds
    assert ("drives/put", True) in cmds and ("job/done", True) in cmds
    assert all("wall_time_s" in r and "client" in r for r in log)
    assert svc.stop() == 0
    assert "stopped" in svc.out.read_text()


def test_malformed_requests_are_refused_never_crash(service_factory, tmp_path):
    svc = service_factory()
    bad_payloads = [
        b"{bad",
        b"\xff\xfe",
        b"[1, 2]",
        b'"text"',
        b"null",
        b"1" * 100,
        b"[" * 100 + b"]" * 100,
        b'{"client": 5}',
        b'{"token": ["x"]}',
        b'{"drive": {"a": 1}}',
        b"{" + b'"x": 1,' * 4000 + b'"y": 2}',
        json.dumps({"drive": "../../etc/passwd"}).encode(),
    ]
    with svc.client("fuzz") as c:
        c.acquire()
        for command in (
            "play",
            "status",
            "lease/renew",
            "jog",
            "drives/put",
            "zero",
            "iterate",
            "identify",
            "nonsense",
        ):
            for p in bad_payloads:
                try:
                    reply = c.request(command, payload=p, timeout_s=2.0)
                except ServiceUnavailable:
                    assert command == "nonsense"  # no queryable: no reply, not a crash
                    continue
                assert reply["accepted"] is False or command == "status", (command, p, reply)
                assert reply["reason"]
        # fields of the wrong type or out of range, each named in the refusal
        cases = {
            "play": ({"drive": "../x.mcap"}, "drive name"),
            "jog": ({"positions_m": {"middle": 0.5}}, "beyond its stroke"),
            "zero": ({"frames": 1e9}, "'frames'"),
            "identify": ({"duration_s": True}, "'duration_s' must be a number"),
        }
        for command, (body, text) in cases.items():
            reply = c.request(command, body)
            assert not reply["accepted"] and text in reply["reason"], (command, reply)
        reply = c.request("drives/put", {"name": "x.mcap"}, attachment=b"not an mcap file")
        assert not reply["accepted"] and "x.mcap" in reply["reason"]
        assert c.drives() == []  # nothing stored from a bad upload
        # the abort is accepted whatever its payload
        for p in bad_payloads:
            assert c.request("abort", payload=p)["accepted"] is True
        assert c.status()["state"] == "holding"
    assert svc.proc.poll() is None
    assert svc.stop() == 0


def test_an_uploaded_drive_gets_the_pre_flight_of_one_on_disk(service_factory, tmp_path):
    svc = service_factory()
    fast = write_drive(tmp_path / "fast.mcap", 2.0, amp=0.05, f=8.0)  # 2.5 m/s > 1 m/s limit
    ok = write_drive(tmp_path / "ok.mcap", 2.0)

    def play_on_disk(path):
        return subprocess.run(
            [*RIGCTL, "play", str(path), "--no-monitor", "--config", str(svc.config)],
            env=svc.env,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )

    # a good drive on disk: the service holds the rig, so the play goes through
    # it (the rig is never opened by two processes)
    disk = play_on_disk(ok)
    assert disk.returncode == 0, disk.stderr
    assert "the rig is held by rigctl serve (pid" in disk.stderr and "through it" in disk.stderr
    assert "on the service: done" in disk.stdout
    # a bad one: refused by pre-flight first (exit 2), before the lock is even asked
    disk = play_on_disk(fast)
    assert disk.returncode == 2
    message = disk.stderr.split("error: ", 1)[1].strip()
    with svc.client() as c:
        c.acquire()
        last = c.status()["job"]  # the good drive's, played through the service
        assert last["args"]["drive"] == "ok.mcap" and last["status"] == "done"
        put = c.upload(fast)
        assert put["preflight"]["ok"] is False
        # the same refusal, word for word, as rigctl play of the file on disk
        assert put["preflight"]["error"] == message
        with pytest.raises(CommandRefused) as err:
            c.play("fast.mcap")
        assert err.value.reply["reason"] == f"pre-flight refused fast.mcap: {message}"
        assert c.status()["job"]["id"] == last["id"]  # nothing queued, nothing moved
    svc.stop()


def test_stop_abort_and_a_second_client(service_factory, tmp_path):
    svc = service_factory("--realtime")
    write_drive(tmp_path / "long.mcap", 20.0)
    with svc.client("owner") as a, svc.client("visitor") as b:
        a.acquire()
        a.upload(tmp_path / "long.mcap")
        # stop: the holder ramps a running drive home
        job = a.play("long.mcap")
        wait_running(a, job, after_s=0.5)
        assert "ramping to home" in a.stop()
        rec = a.wait(job, timeout_s=30)
        assert rec["status"] == "aborted"
        res = rec["result"]
        assert 0 < res["samples"] < 20000 and res["trip"]["source"] == "service"
        assert _at_home(wait_status(a, lambda s: s["state"] == "holding"))
        # a second client is refused the lease and every moving command ...
        with pytest.raises(CommandRefused, match="held by 'owner'"):
            b.acquire()
        with pytest.raises(CommandRefused, match="needs the lease"):
            b.play("long.mcap")
        assert b.status()["lease"]["holder"] == "owner"  # ... but may watch
        job = a.play("long.mcap")
        wait_running(b, job)
        assert b.request("stop")["accepted"] is False
        reply = b.abort("visitor saw something")  # ... and may always abort
        assert reply["accepted"] and "ramping to home" in reply["reason"]
        rec = a.wait(job, timeout_s=30)
        assert rec["status"] == "aborted" and rec["result"]["samples"] < 20000
        assert _at_home(wait_status(b, lambda s: s["state"] == "holding"))
    log = svc.log()
    assert any(r["command"] == "abort" and r["client"] == "visitor" for r in log)
    assert svc.stop() == 0


def test_a_killed_client_s_lease_expires_and_the_rig_comes_to_rest(service_factory, tmp_path):
    svc = service_factory("--realtime", lease_s=1.0)
    write_drive(tmp_path / "long.mcap", 30.0)
    script = (
        "import sys, time\n"
        "from rigctl.client import RigClient\n"
        f"c = RigClient([{svc.endpoint!r}], {PREFIX!r}, client='doomed').open()\n"
        "c.acquire()\n"
        f"c.upload({str(tmp_path / 'long.mcap')!r})\n"
        "print(c.play('long.mcap'), flush=True)\n"
        "time.sleep(600)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        env=svc.env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        job = proc.stdout.readline().strip()
        assert job, proc.stderr.read()
        with svc.client("watcher") as w:
            wait_running(w, job, after_s=1.0)
            assert w.status()["lease"]["holder"] == "doomed"
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=10)
            t_kill = time.monotonic()
            rec = w.wait(job, timeout_s=30)
            assert rec["status"] == "aborted"
            assert "lease of 'doomed' expired" in rec["result"]["trip"]["message"]
            st = wait_status(w, lambda s: s["state"] == "holding")
            assert time.monotonic() - t_kill < 15
            assert st["lease"] is None and _at_home(st)
            assert rec["result"]["samples"] < 30000
            w.acquire()  # the rig is free for the next controller
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert any(r["command"] == "lease/expired" for r in svc.log())
    assert svc.stop() == 0


def test_sigterm_mid_drive_ramps_home_then_exits(service_factory, tmp_path):
    svc = service_factory("--realtime")
    write_drive(tmp_path / "long.mcap", 20.0)
    with svc.client() as c:
        c.acquire()
        c.upload(tmp_path / "long.mcap")
        job = c.play("long.mcap")
        wait_running(c, job, after_s=0.5)
        svc.proc.send_signal(signal.SIGINT)
        time.sleep(0.05)
        svc.proc.send_signal(signal.SIGINT)  # a second Ctrl-C does not skip the ramp
    assert svc.proc.wait(timeout=60) == 0
    assert "the ramp is not skipped" in svc.stderr()
    log = svc.log()
    ended = [r for r in log if r["command"].startswith("job/")]
    assert ended and ended[-1]["command"] == "job/aborted"
    rec = next(svc.folder.glob("state/recordings/*.mcap"))
    th = read_time_history(rec, "/samples")
    # the recording ends at home, at rest, after the ramp
    end = th["middle_actuator"][-50:]
    assert abs(end).max() < 2e-3 and np.ptp(end) < 1e-3
    summary = read_records(rec, "/summary")
    assert summary[-1]["trip"]["type"] == "abort"


def test_user_password_authentication_and_the_access_list(service_factory, tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("alice:secret\nbob:hunter2\nrig:rigpw\n")
    extra = f'auth_dictionary_file = "{users}"\nuser = "rig"\npassword = "rigpw"\nmode = "router"\n'
    svc = service_factory(extra=extra)
    cfg = svc.config.read_text().replace("[service]\n", '[service]\naccess = ["alice"]\n')
    # the access list is read at start: restart with it
    svc.stop()
    svc.config.write_text(cfg)

    svc = Service(svc.folder, svc.config, svc.port)
    try:
        svc.wait_ready()
        # no login: the session cannot even connect, so nothing can be moved
        with pytest.raises(ServiceUnavailable):
            RigClient([svc.endpoint], PREFIX, client="alice", timeout_s=2.0).open()
        with pytest.raises(ServiceUnavailable):
            RigClient(
                [svc.endpoint],
                PREFIX,
                client="alice",
                user="alice",
                password="wrong",
                timeout_s=2.0,
            ).open()
        # a login, but not on the access list
        with RigClient([svc.endpoint], PREFIX, client="bob", user="bob", password="hunter2") as b:
            with pytest.raises(CommandRefused, match=r"not in service\.access"):
                b.acquire()
            assert b.status()["authentication"] == "usrpwd"
            assert b.abort()["accepted"]  # anyone connected may abort
        with RigClient(
            [svc.endpoint], PREFIX, client="alice", user="alice", password="secret"
        ) as a:
            lease = a.acquire()
            assert lease["identity"] == "usrpwd:alice"
        assert svc.stop() == 0
    finally:
        svc.kill()


def test_a_stopped_service_has_its_drive_ramped_home_by_the_real_time_process(
    service_factory, tmp_path
):
    svc = service_factory("--realtime")
    write_drive(tmp_path / "long.mcap", 30.0)
    with svc.client("owner", timeout_s=10.0) as c:
        c.acquire()
        c.upload(tmp_path / "long.mcap")
        job = c.play("long.mcap")
        wait_running(c, job, after_s=0.5)
        c.release()  # no lease to expire while the service is stopped
    journal = svc.folder / "state" / "rt-journal.json"
    assert not journal.exists()
    svc.proc.send_signal(signal.SIGSTOP)  # alive, but it neither reads nor beats
    try:
        deadline = time.monotonic() + 30
        while not journal.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert journal.exists(), "the real-time process wrote no journal"
    finally:
        svc.proc.send_signal(signal.SIGCONT)
    rec = json.loads(journal.read_text())
    trip = rec["summary"]["trip"]
    assert trip["type"] == "abort" and trip["source"] == "parent", trip
    assert rec["parent_alive"] is True and rec["driver_state"] == "INACTIVE"
    assert rec["summary"]["samples"] < 30_000
    with svc.client("owner") as c:
        rec = c.wait(job, timeout_s=30)
        assert rec["status"] == "aborted" and rec["result"]["trip"]["source"] == "parent"
        st = wait_status(c, lambda s: s["state"] == "holding")
        assert _at_home(st) and st["lifecycle"] == "INACTIVE"
    assert svc.stop() == 0
