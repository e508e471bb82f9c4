"""The rig-side publisher in one process: a real Zenoh session on loopback,
the simulated rig in virtual time, a subscriber session beside it."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from rigctl.config import RigConfig
from rigctl.dsp.filtering import fade_ends
from rigctl.io.mcap import read_records, read_time_history
from rigctl.monitoring import publisher as publisher_mod
from rigctl.monitoring.attach import open_monitor
from rigctl.monitoring.client import MonitorClient, drain
from rigctl.monitoring.publisher import Monitor
from rigctl.monitoring.session import build_zenoh_config
from rigctl.runtime.loop import BlockConsumer
from rigctl.runtime.play import play_drive
from rigctl.runtime.safety import Supervisor
from rigctl.signals import Channel, TimeHistory

pytestmark = pytest.mark.timeout(60)
FS = 1000.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def drive(duration_s: float, amp: float = 0.01, f: float = 2.0) -> TimeHistory:
    t = np.arange(round(duration_s * FS)) / FS
    x = fade_ends(amp * np.sin(2 * np.pi * f * t)[:, None], round(0.1 * FS))[:, 0]
    chans = [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")]
    return TimeHistory(FS, chans, np.c_[x, -x], {"source": "test"})


@pytest.fixture
def rig():
    port = free_port()
    return RigConfig.model_validate({"monitoring": {"listen": [f"tcp/127.0.0.1:{port}"]}})


@pytest.fixture
def monitor(rig):
    mon = open_monitor(rig, activity="test", required=True)
    assert isinstance(mon, Monitor)
    yield mon
    mon.close()


@pytest.fixture
def client(rig, monitor):
    c = MonitorClient(
        build_zenoh_config(mode="client", listen=[], connect=rig.monitoring.listen),
        monitor.keys,
    )
    time.sleep(0.2)  # let the subscription reach the rig's session
    yield c
    c.close()


def collect_until_run_end(client, timeout_s=15.0):
    """Every message until the state that carries the run summary."""
    out = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = drain(client, 0.1)
        if m is None:
            continue
        out.append(m)
        if m.kind == "state" and "summary" in m.body:
            return out
    raise AssertionError(f"no run summary within {timeout_s} s; got {len(out)} messages")


def test_every_block_arrives_in_order_and_equals_the_recording(rig, monitor, client, tmp_path):
    rec = tmp_path / "rec.mcap"
    sup = Supervisor(rig)
    monitor.attach(sup)
    result = play_drive(
        rig,
        drive(1.0),
        clock="virtual",
        output=rec,
        supervisor=sup,
        consumers=monitor.consumers,
        handle_signals=False,
    )
    msgs = collect_until_run_end(client)
    blocks = [m for m in msgs if m.kind == "samples"]
    assert [m.body["seq"] for m in blocks] == list(range(len(blocks)))
    summary = msgs[-1].body["summary"]
    assert summary["monitor_published_blocks"] == len(blocks)
    assert summary["monitor_dropped_blocks"] == 0 and result.dropped_blocks == 0
    recorded = read_time_history(rec, "/samples")
    assert blocks[0].body["channels"] == [c.to_dict() for c in recorded.channels]
    np.testing.assert_array_equal(np.vstack([m.rows for m in blocks]), recorded.samples)
    # each block starts where the previous one ended, on the sample grid
    starts = np.array([m.body["start_time_s"] for m in blocks])
    counts = np.array([m.body["n_samples"] for m in blocks])
    np.testing.assert_allclose(starts, np.r_[0, np.cumsum(counts)[:-1]] / FS, atol=1e-9)
    assert {m.body["phase"] for m in blocks} == {"ramp_in", "drive", "ramp_out"}
    states = [m.body["state"] for m in msgs if m.kind == "state"]
    run = states[states.index("running") :]  # an idle heartbeat may come first
    assert set(run) == {"running", "finished"} and run[-1] == "finished"
    phases = [m.body["reason"] for m in msgs if m.kind == "events" and m.body["type"] == "state"]
    assert phases == ["ramp_in", "drive", "ramp_out"]


def test_info_query_describes_the_rig(rig, monitor, client):
    info = client.query_info(2.0)
    assert info is not None, "the info queryable did not answer"
    assert info["rig"] == "sim-rig" and info["software"]["name"] == "rigctl"
    assert [c["name"] for c in info["channels"]] == [c.name for c in rig.channels]
    assert info["channels"][3]["unit"] == "N" and info["channels"][3]["kind"] == "load"
    assert info["state"]["state"] == "idle" and info["state"]["activity"] == "test"


class AbortAt(BlockConsumer):
    """Sends a remote abort through Zenoh when block ``seq`` is handled."""

    name = "abort-at"

    def __init__(self, client: MonitorClient, seq: int) -> None:
        super().__init__()
        self.client, self.seq, self.sent_at_s = client, seq, None

    def handle_block(self, block) -> None:
        if block.seq == self.seq and block.phase == "drive":
            self.client.send_abort("bob@control-room", "test abort")
            self.sent_at_s = block.start_time


def test_remote_abort_ramps_home_and_is_recorded_with_the_sender(rig, monitor, client, tmp_path):
    rec = tmp_path / "abort.mcap"
    sup = Supervisor(rig)
    monitor.attach(sup)
    trigger = AbortAt(client, seq=80)
    # 20 s of drive in virtual time: the abort arrives long before its end.
    played = drive(20.0, amp=0.02, f=1.0)
    result = play_drive(
        rig,
        played,
        clock="virtual",
        output=rec,
        supervisor=sup,
        consumers=(*monitor.consumers, trigger),
        handle_signals=False,
    )
    assert trigger.sent_at_s is not None
    assert result.tripped and result.trip.kind == "abort"
    assert result.trip.source == "zenoh"
    details = result.to_dict()["trip"]["details"]
    assert (details["sender_claim"], details["reason_claim"]) == ("bob@control-room", "test abort")
    assert details["authenticated_identity"] == "unauthenticated"
    assert result.samples < 20_000
    events = read_records(rec, "/events")
    aborts = [e for e in events if e["type"] == "abort"]
    assert len(aborts) == 1 and aborts[0]["source"] == "zenoh"
    sp = read_time_history(rec, "/samples").select(["middle_drive", "rear_drive"]).samples
    # the ramp to home: no step larger than the drive's own, ending at home
    max_drive_step = np.abs(np.diff(played.samples, axis=0)).max()
    assert np.abs(np.diff(sp, axis=0)).max() <= max_drive_step * 1.01
    np.testing.assert_allclose(sp[-1], [0.0, 0.0], atol=1e-12)
    msgs = collect_until_run_end(client)
    ack = [m.body for m in msgs if m.kind == "events" and m.body["type"] == "warning"]
    assert ack and ack[0]["sender"] == "bob@control-room" and ack[0]["run_active"] is True
    assert msgs[-1].body["state"] == "aborted"


def test_abort_while_idle_stops_the_next_run_before_motion(rig, monitor, client):
    sup = Supervisor(rig)
    monitor.attach(sup)
    client.send_abort("carol")
    deadline = time.monotonic() + 5
    # The abort is requested first, the record written after it: wait for both.
    while not (sup.abort_requested and monitor.abort_requests):
        assert time.monotonic() < deadline, "abort never reached the supervisor"
        time.sleep(0.01)
    assert monitor.abort_requests[0]["run_active"] is False
    result = play_drive(
        rig,
        drive(1.0),
        clock="virtual",
        supervisor=sup,
        consumers=monitor.consumers,
        handle_signals=False,
    )
    assert result.tripped and result.trip.kind == "abort" and result.samples == 0
    assert result.trip.cycle == 0


def test_no_remote_command_starts_motion(rig, monitor, client):
    session = client._session
    for cmd in ("start", "play", "iterate", "resume"):
        session.put(f"{monitor.keys.prefix}/cmd/{cmd}", b'{"sender": "mallory"}')
    time.sleep(0.3)
    assert monitor._run == 0 and not monitor.abort_requests
    assert monitor._state["state"] == "idle"


def test_a_slow_network_loses_counted_blocks_and_never_stalls_the_loop(
    rig, monitor, client, monkeypatch
):
    monitor.consumer.capacity = 4  # a short queue, so the slow network shows at once
    real_put = monitor._put_samples

    def slow_put(payload):
        time.sleep(0.02)
        real_put(payload)

    monkeypatch.setattr(monitor, "_put_samples", slow_put)
    result = play_drive(
        rig, drive(2.0), clock="virtual", consumers=monitor.consumers, handle_signals=False
    )
    assert result.samples == 2000  # the run completed in full
    assert result.dropped_blocks > 0 and result.dropped_blocks == monitor.consumer.dropped
    msgs = collect_until_run_end(client)
    seqs = [m.body["seq"] for m in msgs if m.kind == "samples"]
    summary = msgs[-1].body["summary"]
    assert len(seqs) == summary["monitor_published_blocks"]
    # the loop's own count of blocks: samples of the whole run / block size, phases
    # flushed separately, so at least the drive's 100 blocks of 20 ms
    total = summary["monitor_published_blocks"] + summary["monitor_dropped_blocks"]
    assert total >= 100
    # what arrived is in order and the gaps are exactly the drops
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert seqs[-1] + 1 - len(seqs) <= summary["monitor_dropped_blocks"]


def test_state_is_published_once_a_second_while_idle(rig, monitor, client, monkeypatch):
    monkeypatch.setattr(publisher_mod, "HEARTBEAT_S", 0.1)
    # the heartbeat thread already sleeps on the old period: restart it
    monitor._stop.set()
    monitor._heartbeat.join()
    monitor._stop.clear()
    monitor._heartbeat = type(monitor._heartbeat)(target=monitor._beat, daemon=True)
    monitor._heartbeat.start()
    t_end = time.monotonic() + 0.8
    beats = []
    while time.monotonic() < t_end:
        m = drain(client, 0.05)
        if m is not None and m.kind == "state" and m.body["reason"] == "heartbeat":
            beats.append(m.body["wall_time_s"])
    assert len(beats) >= 4
    assert np.all(np.diff(beats) > 0.05)


def test_iteration_and_event_api(monitor, client):
    monitor.set_activity("iterate 2/5")
    monitor.publish_iteration({"iteration": 2, "iterations": 5, "rms_error": 0.125})
    monitor.publish_event({"type": "warning", "reason": "coherence low", "time_s": None})
    got = {}
    wanted = {("iteration", None), ("events", "coherence low"), ("state", "activity")}
    deadline = time.monotonic() + 5
    # the once-a-second state message may come in between: wait for these three
    while not wanted <= got.keys() and time.monotonic() < deadline:
        m = drain(client, 0.1)
        if m is not None:
            got.setdefault((m.kind, m.body.get("reason")), m.body)
    assert got[("iteration", None)]["rms_error"] == 0.125
    assert got[("events", "coherence low")]["type"] == "warning"
    assert got[("state", "activity")]["activity"] == "iterate 2/5"
    monitor.close()
    monitor.close()  # twice is fine
    monitor.publish_iteration({"iteration": 3})  # after close: nothing, no error


def test_idle_worker_wakes_once_per_block_just_after_it_is_due(monitor, monkeypatch):
    pub = monitor.consumer
    pub._period_s = 0.02
    pub._last_stamp = 1000.0
    pub._last_state = time.monotonic()  # no heartbeat due
    for now, expected in (
        (1000.002, 0.019),
        (1000.006, 0.015),
        (1000.0205, 0.0005),
        (1000.0399, 0.0011),
        (1000.5, 0.001),
    ):
        monkeypatch.setattr(publisher_mod.time, "time", lambda now=now: now)
        pub.on_idle()
        # the next wake-up lands at stamp + k * period + 1 ms (never sooner than 0.5 ms)
        assert pub.poll_s == pytest.approx(expected, abs=1e-9), now
