"""The service's parts without a service: the lease on a fake clock, the
bounded request reader (seeded fuzzing), the access rules, the rig lock
across processes, and the jog and home drives through the real pre-flight."""

from __future__ import annotations

import json
import random
import subprocess
import sys

import numpy as np
import pytest

from rigctl.config import RigConfig
from rigctl.errors import ConfigError, InputError, SafetyError
from rigctl.runtime.play import preflight
from rigctl.runtime.riglock import RigBusyError, RigLock, read_holder
from rigctl.service.access import check_endpoints, is_loopback_endpoint
from rigctl.service.jobs import home_drive, jog_drive
from rigctl.service.lease import LeaseManager
from rigctl.service.protocol import MAX_REQUEST_BYTES, Request, parse_request


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_one_lease_at_a_time_and_expiry():
    clock = FakeClock()
    m = LeaseManager(2.0, clock)
    a, why = m.acquire("alice", "loopback")
    assert a is not None and why == ""
    b, why = m.acquire("bob", "loopback")
    assert b is None and "held by 'alice'" in why
    assert m.check(a.token) == (True, "")
    assert not m.check("0" * 32)[0] and not m.check("")[0]
    clock.t += 1.9
    assert m.renew(a.token)[0]  # renewed: the timeout counts from here
    clock.t += 1.9
    assert m.expire() is None and m.check(a.token)[0]
    clock.t += 0.2  # 2.1 s since the renewal
    ok, why = m.check(a.token)
    assert not ok and "expired" in why
    lost = m.expire()
    assert lost is not None and lost.holder == "alice" and m.describe() is None
    b, _ = m.acquire("bob", "loopback")
    assert b is not None and not m.check(a.token)[0]  # the old token is dead
    assert m.release(b.token)[0] and m.describe() is None


def test_an_expired_lease_can_be_taken_before_the_watchdog_runs():
    clock = FakeClock()
    m = LeaseManager(1.0, clock)
    a, _ = m.acquire("alice", "loopback")
    clock.t += 1.5
    b, why = m.acquire("bob", "loopback")
    assert b is not None and why == "" and not m.renew(a.token)[0]


def test_request_reader_on_good_and_bad_input():
    r = parse_request(
        "play", json.dumps({"client": "lab", "token": "ab", "drive": "x.mcap"}).encode()
    )
    assert isinstance(r, Request) and r.client == "lab" and r.token == "ab"
    assert parse_request("status", b"").body == {}
    cases = {
        b"{bad": "not JSON",
        b"\xff": "not UTF-8",
        b"[1]": "JSON object",
        b"[" * 50 + b"]" * 50: "nested deeper",
        b'{"a": ' + b"9" * 100 + b"}": "number literal",
        b'{"client": 3}': "'client' must be a string",
        b'{"token": "' + b"x" * 100 + b'"}': "at most 64",
        b" " * (MAX_REQUEST_BYTES + 1): "longer than",
    }
    for raw, text in cases.items():
        out = parse_request("play", raw)
        assert isinstance(out, str) and text in out, (raw[:20], out)


def test_request_reader_never_raises_on_random_bytes():
    rng = random.Random(15)
    good = json.dumps({"client": "x", "drive": "a.mcap", "positions_m": {"m": 0.1}}).encode()
    for _ in range(3000):
        raw = bytearray(good)
        for _ in range(rng.randint(1, 8)):
            op = rng.random()
            i = rng.randrange(len(raw) + 1)
            if op < 0.4 and raw:
                raw[min(i, len(raw) - 1)] = rng.randrange(256)
            elif op < 0.7:
                raw[i:i] = bytes([rng.choice(b'{}[]",:0123456789e-')]) * rng.randint(1, 80)
            elif raw:
                del raw[min(i, len(raw) - 1)]
        out = parse_request("play", bytes(raw))
        assert isinstance(out, Request | str)


def test_loopback_rules():
    assert is_loopback_endpoint("tcp/127.0.0.1:7447")
    assert is_loopback_endpoint("tcp/[::1]:7447") and is_loopback_endpoint("tcp/localhost:1")
    assert not is_loopback_endpoint("tcp/0.0.0.0:7447")
    assert not is_loopback_endpoint("tcp/192.168.1.5:7447")
    check_endpoints(RigConfig())  # the default: loopback only
    rig = RigConfig.model_validate({"monitoring": {"listen": ["tcp/0.0.0.0:7447"]}})
    with pytest.raises(ConfigError, match="accepts loopback clients only"):
        check_endpoints(rig)
    ok = RigConfig.model_validate(
        {"monitoring": {"listen": ["tcp/0.0.0.0:7447"], "auth_dictionary_file": "users.txt"}}
    )
    check_endpoints(ok)  # authentication on: any interface


def test_rig_lock_is_exclusive_across_processes_and_released_by_death(tmp_path):
    rig = RigConfig.model_validate({"service": {"lock_dir": str(tmp_path)}})
    code = (
        "import sys, time\n"
        "from rigctl.config import RigConfig\n"
        "from rigctl.runtime.riglock import RigLock\n"
        f"rig = RigConfig.model_validate({{'service': {{'lock_dir': {str(tmp_path)!r}}}}})\n"
        "RigLock(rig, 'holder test', {'service': True}).acquire()\n"
        "print('locked', flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(RigBusyError, match=r"open in holder test \(pid \d+\)") as err:
            RigLock(rig, "me").acquire()
        assert err.value.holder["pid"] == proc.pid and err.value.holder["service"] is True
        proc.kill()  # SIGKILL: the kernel releases the flock
        proc.wait(timeout=10)
        with RigLock(rig, "me") as lock:
            assert lock.held and read_holder(lock.path)["what"] == "me"
        assert read_holder(lock.path) is None  # released: no stale description
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize(
    "offsets", [{"middle": 0.05}, {"rear": -0.08, "middle": 0.02}, {"rear_drive": 0.1}]
)
def test_jog_and_home_drives_pass_the_real_pre_flight(offsets):
    rig = RigConfig()
    drive = jog_drive(rig, offsets, 0.3)
    setpoints, _ = preflight(rig, drive)
    names = {a.name: j for j, a in enumerate(rig.actuators)}
    names.update({a.drive_channel: j for j, a in enumerate(rig.actuators)})
    for key, off in offsets.items():
        col = setpoints[:, names[key]]
        assert col[0] == 0.0 and col[-1] == 0.0  # from home, back home
        assert np.isclose(np.abs(col).max(), abs(off), rtol=0, atol=1e-15)
    # velocity-limited: the minimum-jerk peak stays within the ramp fraction of the limit
    v = np.abs(np.diff(setpoints, axis=0)).max() * rig.sample_rate_hz
    assert v <= rig.safety.ramp_velocity_fraction * 1.0 + 1e-9
    preflight(rig, home_drive(rig))


@pytest.mark.parametrize(
    ("offsets", "text"),
    [
        ({}, "jog needs"),
        ({"front": 0.01}, "no actuator 'front'"),
        ({"middle": 0.2}, "beyond its stroke"),
        ({"middle": "x"}, "finite number"),
        ({"middle": float("nan")}, "finite number"),
        ({"middle": True}, "finite number"),
    ],
)
def test_bad_jogs_are_refused_with_the_reason(offsets, text):
    with pytest.raises(InputError, match=text):
        jog_drive(RigConfig(), offsets, 0.5)


class _Rows:
    """A runner whose hold at rest reads the given rows (or trips)."""

    def __init__(self, rows=None, trip=None):
        self.rows, self.trip = rows, trip

    def rest_rows(self, frames):
        if self.trip:
            raise SafetyError(self.trip)
        return self.rows[:frames]


def test_service_zero_has_the_statistics_of_the_zeroing_module():
    from rigctl.config import load_rig_config
    from rigctl.service.zero import measure_rest

    rig = load_rig_config(env={})
    names = [c.name for c in rig.channels]
    n, fs = 90, 1.0 / rig.service.hold_period_s
    t = np.arange(n) / fs
    rows = np.zeros((n, len(names)))
    rows[:, names.index("middle_lvdt")] = 0.002 + 0.001 * t  # a pure drift, 1 mm/s
    rng = np.random.default_rng(3)
    load = 69000.0 + 40.0 * rng.standard_normal(n)
    rows[:, names.index("middle_load")] = load
    rows[::3, names.index("rear_load")] = np.nan  # a third of the frames unread
    rows[:, names.index("front_lvdt")] = np.nan  # a dead sensor
    out = measure_rest(rig, _Rows(rows), n)["channels"]
    assert set(out) == {c.name for c in rig.channels if c.kind in ("lvdt", "load")}
    lv = out["middle_lvdt"]
    assert lv["mean"] == pytest.approx(0.002 + 0.001 * t.mean())
    assert lv["noise_std"] == pytest.approx(0.0, abs=1e-12)  # a line is no noise
    assert lv["drift"] == pytest.approx(0.001 * (t[-30:].mean() - t[:30].mean()))
    assert lv["drift_ratio"] > 1e6
    ld = out["middle_load"]
    assert ld["std"] == pytest.approx(load.std(ddof=1))
    assert ld["noise_std"] == pytest.approx(load.std(), rel=0.05)  # about a line: a bit less
    assert (ld["min"], ld["max"]) == (load.min(), load.max())
    assert out["rear_load"]["valid_frames"] == n - 30 and out["rear_load"]["mean"] == 0.0
    dead = out["front_lvdt"]
    assert dead["valid_frames"] == 0 and dead["mean"] is None and dead["noise_std"] is None


def test_service_zero_stops_when_the_hold_trips():
    from rigctl.config import load_rig_config
    from rigctl.service.zero import measure_rest

    rig = load_rig_config(env={})
    with pytest.raises(SafetyError, match="zero stopped: the rig tripped at rest"):
        measure_rest(rig, _Rows(trip="the rig tripped at rest (stroke)"), 50)


def test_the_service_picks_its_runner(tmp_path):
    """A driver handed in runs in process; a configured one on the wall clock
    in the real-time process; asking for the impossible is refused."""
    from drivers.base import create_driver
    from rigctl.config import load_rig_config
    from rigctl.service.service import RigService
    from tests.service_support import free_port

    def rig():
        return load_rig_config(
            env={},
            overrides={
                "monitoring.listen": [f"tcp/127.0.0.1:{free_port()}"],
                "service.state_dir": str(tmp_path / "state"),
                "service.lock_dir": str(tmp_path / "lock"),
                "service.zero_frames": 20,
            },
        )

    r = rig()
    drv = create_driver(r)
    svc = RigService(r, driver=drv)
    try:
        svc.start()
        assert svc.runner is not None and svc.runner.process == "inline"
        assert svc.runner.clock_kind == "virtual" and svc.zero["frames"] == 20
    finally:
        svc.close()
    svc = RigService(rig(), clock="realtime")
    try:
        svc.start()
        assert svc.runner is not None and svc.runner.process == "separate"
        pid = svc.runner.pid  # type: ignore[attr-defined]
        assert pid is not None and pid != __import__("os").getpid()
        assert svc.runner.hold_info()["armed"] is True
    finally:
        svc.close()
    with pytest.raises(InputError, match="'separate' or 'inline'"):
        RigService(rig(), process="elsewhere")
    svc = RigService(rig(), driver=create_driver(r), process="separate")
    with pytest.raises(InputError, match="handed in as an object"):
        svc.start()
