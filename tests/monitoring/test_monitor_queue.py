"""A subscriber slower than the stream: the client's queue stays bounded, the
oldest sample blocks are dropped and counted, the newest arrive, state and
event messages survive, and ``rigctl monitor`` says that it dropped.

Without the bound, zenoh-python's callback thread queued every block and a
slow consumer fell further and further behind, in order, silently."""

from __future__ import annotations

import json
import socket
import time
import uuid

import numpy as np
import pytest
import zenoh

from rigctl.cli import main
from rigctl.monitoring.client import MonitorClient, drain
from rigctl.monitoring.payload import SampleHeader, encode_json, encode_samples
from rigctl.monitoring.session import KeyExpressions, build_zenoh_config
from rigctl.signals import Channel

pytestmark = pytest.mark.timeout(120)
#: A prefix of its own, so that no other subscriber on the machine matches.
RIG_NAME = f"queue-test-{uuid.uuid4().hex[:8]}"
KEYS = KeyExpressions(f"rigctl/{RIG_NAME}")
CHANNELS = [Channel("middle_lvdt", "m", "lvdt"), Channel("middle_drive", "m", "setpoint")]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Rig:
    """A bare publisher of sample blocks and events (what the rig sends),
    listening on loopback; every put blocks rather than drops, so that any
    loss is the subscriber's."""

    def __init__(self, port: int) -> None:
        cfg = build_zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"], connect=[])
        self.session = zenoh.open(cfg)
        self.header = SampleHeader(RIG_NAME, 1000.0, CHANNELS, run=1, run_id="r1")
        block = zenoh.CongestionControl.BLOCK
        self.samples = self.session.declare_publisher(
            KEYS.prefix + "/samples", congestion_control=block
        )
        self.events = self.session.declare_publisher(
            KEYS.prefix + "/events", congestion_control=block
        )

    def wait_for_subscriber(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not (self.samples.matching_status and self.events.matching_status):
            assert time.monotonic() < deadline, "no subscriber matched"
            time.sleep(0.02)
        time.sleep(0.1)  # matched at the router: let the route settle

    def blocks(self, first: int, n: int, rows: int = 20) -> None:
        for seq in range(first, first + n):
            head = self.header.header_bytes(
                seq, seq * rows / 1000.0, rows, phase="drive", status=0, wall_time_s=time.time()
            )
            self.samples.put(encode_samples(head, np.full((rows, len(CHANNELS)), float(seq))))

    def event(self, reason: str) -> None:
        self.events.put(
            encode_json(
                {"format": "rigctl.event/1", "type": "state", "reason": reason, "time_s": 0.0}
            )
        )

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def rig_and_port():
    port = free_port()
    rig = Rig(port)
    yield rig, port
    rig.close()


def _client(rig: Rig, port: int, max_queued: int) -> MonitorClient:
    c = MonitorClient(
        build_zenoh_config(mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"]),
        KEYS,
        max_queued=max_queued,
    )
    rig.wait_for_subscriber()
    return c


def _wait_for_arrivals(client: MonitorClient, total: int, timeout_s: float = 20.0) -> None:
    """Until the client has seen ``total`` messages (queued or dropped)."""
    deadline = time.monotonic() + timeout_s
    while client.queued + client.dropped_blocks + client.dropped_other < total:
        assert time.monotonic() < deadline, (client.queued, client.dropped_blocks)
        time.sleep(0.02)


@pytest.mark.parametrize("max_queued", [1, 10, 64])
def test_a_consumer_that_takes_nothing_keeps_the_newest_blocks(rig_and_port, max_queued):
    rig, port = rig_and_port
    client = _client(rig, port, max_queued)
    try:
        n = 400
        rig.blocks(0, n)
        _wait_for_arrivals(client, n)
        assert client.queued == max_queued
        assert client.dropped_blocks == n - max_queued and client.dropped_other == 0
        got = []
        while (m := drain(client, 0.2)) is not None:
            got.append(int(m.body["seq"]))
        assert got == list(range(n - max_queued, n))  # the newest, in order
    finally:
        client.close()


def test_a_slow_consumer_loses_counted_blocks_but_no_event(rig_and_port):
    rig, port = rig_and_port
    client = _client(rig, port, max_queued=8)
    try:
        rig.event("ramp_in")
        rig.blocks(0, 300)
        rig.event("ramp_out")
        rig.blocks(300, 5)
        seqs, events, waited = [], [], []
        while (m := drain(client, 0.5)) is not None:
            if m.kind == "samples":
                seqs.append(int(m.body["seq"]))
                assert np.all(m.rows == m.body["seq"])
            else:
                events.append(m.body["reason"])
            waited.append(m.queued_s)
            time.sleep(0.005)  # a consumer far slower than the burst
        assert events == ["ramp_in", "ramp_out"]  # state and events are never dropped first
        assert client.dropped_other == 0
        assert len(seqs) + client.dropped_blocks == 305  # every block accounted for
        assert client.dropped_blocks > 200
        assert seqs == sorted(seqs) and seqs[-5:] == list(range(300, 305))
        assert max(waited) > 0.0
    finally:
        client.close()


def test_the_queue_bound_is_checked():
    with pytest.raises(ValueError, match="max_queued must be an integer >= 1, got 0"):
        MonitorClient(build_zenoh_config(mode="peer", listen=[], connect=[]), KEYS, max_queued=0)


def test_rigctl_monitor_says_when_it_drops(rig_and_port, monkeypatch, capsys):
    """A --json consumer slowed down (a slow pipe): the monitor reports the
    drops while it runs and in its closing line, and the blocks it shows plus
    the blocks it dropped are all the blocks sent."""
    import threading

    import rigctl.cli.monitor as monitor_cli

    rig, port = rig_and_port
    real_emit = monitor_cli.emit_json

    ready = threading.Event()

    def slow_emit(obj):
        if obj.get("kind") == "samples":
            time.sleep(0.01)
        real_emit(obj)
        if obj.get("status") == "ready":
            ready.set()

    monkeypatch.setattr(monitor_cli, "emit_json", slow_emit)
    n = 400

    def publish():
        assert ready.wait(60), "the monitor never got ready"
        rig.wait_for_subscriber()
        rig.blocks(0, n)

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    code = main(
        [
            "monitor",
            "--json",
            "--rig",
            RIG_NAME,
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--queue",
            "20",
            "--duration",
            "12",
        ]
    )
    t.join(timeout=30)
    assert code == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    dropping = [x for x in lines if x.get("status") == "dropping"]
    closing = lines[-1]
    assert closing["status"] == "closed" and closing["max_queued"] == 20
    assert dropping, ("no drop was reported while running", json.dumps(closing))
    assert all(x["max_queued"] == 20 for x in dropping)
    assert dropping[-1]["blocks_dropped"] <= closing["blocks_dropped"]
    shown = [x["seq"] for x in lines if x["kind"] == "samples"]
    assert closing["blocks_received"] == len(shown)
    assert len(shown) + closing["blocks_dropped"] == n
    assert closing["blocks_dropped"] > 0 and shown[-1] == n - 1
    # the view counts the dropped blocks among the missing ones
    assert closing["blocks_missing"] == closing["blocks_dropped"]


def test_bad_queue_option_exits_2(capsys):
    assert main(["monitor", "--queue", "0", "--duration", "0.1"]) == 2
    assert "--queue must be 1-1000000 messages, got 0" in capsys.readouterr().err
