"""Remote aborts cannot be lost: every malformed payload aborts, the parse
cannot fail the abort, and the record says what the rig's session proved
about the sender. Loopback only (tcp/tls on 127.0.0.1, no scouting)."""

from __future__ import annotations

import json
import logging
import random
import socket
import time

import numpy as np
import pytest
import zenoh

from rigctl.config import RigConfig, TlsConfig
from rigctl.io.mcap import read_records
from rigctl.monitoring.abort import (
    MAX_PARSED_BYTES,
    AbortClaim,
    identity_text,
    parse_abort_request,
)
from rigctl.monitoring.attach import open_monitor
from rigctl.monitoring.publisher import ABORT_REASON, Monitor
from rigctl.monitoring.session import build_zenoh_config
from rigctl.runtime.loop import BlockConsumer
from rigctl.runtime.play import play_drive
from rigctl.runtime.safety import Supervisor
from rigctl.signals import Channel, TimeHistory
from tests.tls_support import make_certs

pytestmark = pytest.mark.timeout(120)
FS = 1000.0

_rng = random.Random(12)
#: Payloads that once escaped the parser or could: (name, bytes, parse_error fragment).
MALFORMED = [
    ("empty", b"", None),
    ("5000-digit number in object", b'{"sender": ' + b"9" * 5000 + b"}", "longer than 4096"),
    ("huge int in object", b'{"sender": ' + b"9" * 4000 + b"}", "number literal"),
    ("huge bare number", b"9" * 4000, None),
    ("huge exponent", b'{"sender": 1e999999}', None),
    ("deep [", b"[" * 100_000, "longer than 4096"),
    ("deep {", b'{"a":' * 100_000, "longer than 4096"),
    ("deep inside a short payload", b"[" * 2000 + b"]" * 2000, "nested deeper"),
    ("binary garbage", bytes(_rng.randrange(256) for _ in range(3000)), "not UTF-8"),
    ("10 MB", b'{"sender": "' + b"x" * 10_000_000 + b'"}', "longer than 4096"),
    ("invalid UTF-8", b'{"sender": "\xff\xfe"}', "not UTF-8"),
    ("JSON list", b'["alice", "stop"]', "expected a JSON object, got a JSON list"),
    ("JSON string", b'"alice"', "expected a JSON object, got a JSON str"),
    ("JSON null", b"null", None),
    ("sender is a list", b'{"sender": ["alice"], "reason": "x"}', "'sender' is a JSON list"),
    ("reason is an object", b'{"sender": "a", "reason": {"x": 1}}', "'reason' is a JSON dict"),
    ("truncated JSON", b'{"sender": "alice", "rea', "not JSON"),
    ("lone surrogate", b'{"sender": "\\ud800"}', None),
    ("NaN", b'{"sender": NaN}', None),
]


# ------------------------------------------------------------------------ the parser


@pytest.mark.parametrize(
    ("payload", "sender", "reason"),
    [
        (b'{"sender": "alice@lab-pc", "reason": "strap loose"}', "alice@lab-pc", "strap loose"),
        (b'{"reason": "no name"}', "unknown", "no name"),
        (b"stop it", "unknown", "stop it"),
        (b"", "unknown", ""),
        (b'{"sender": "ev\\u001bil\\nname"}', "evilname", ""),
        (b'{"sender": 42}', "42", ""),
        (b'  {"sender": "bob"}\n', "bob", ""),
    ],
)
def test_abort_requests_state_who_sent_them(payload, sender, reason):
    claim = parse_abort_request(payload)
    assert (claim.sender, claim.reason, claim.parse_error) == (sender, reason, None)
    assert claim.n_bytes == len(payload)


def test_abort_sender_and_reason_are_truncated():
    claim = parse_abort_request(json.dumps({"sender": "x" * 500, "reason": "y" * 999}).encode())
    assert claim.sender == "x" * 80 and claim.reason == "y" * 200


@pytest.mark.parametrize(("name", "payload", "error"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_payloads_never_raise_and_say_what_was_wrong(name, payload, error):
    t0 = time.perf_counter()
    claim = parse_abort_request(payload)
    elapsed = time.perf_counter() - t0
    assert isinstance(claim, AbortClaim)
    assert claim.n_bytes == len(payload)
    if error is None:
        assert claim.parse_error is None
    else:
        assert error in claim.parse_error
    assert claim.sender == "unknown" or claim.sender.isprintable()
    assert len(claim.sender) <= 80 and len(claim.reason) <= 200
    # bounded work: the 10 MB payload is not scanned (a generous bound, not a benchmark)
    assert elapsed < 1.0


def test_the_parser_looks_at_no_more_than_its_bound():
    ok = json.dumps({"sender": "a", "reason": "r" * (MAX_PARSED_BYTES - 40)}).encode()
    assert len(ok) <= MAX_PARSED_BYTES and parse_abort_request(ok).parse_error is None
    big = json.dumps({"sender": "a", "reason": "r" * MAX_PARSED_BYTES}).encode()
    assert "not parsed" in parse_abort_request(big).parse_error


@pytest.mark.parametrize(
    ("conns", "usrpwd", "expected"),
    [
        ([], False, "unauthenticated"),
        ([{"zid": "1", "whatami": "client", "cert_cn": None}], False, "unauthenticated"),
        ([{"zid": "1", "whatami": "client", "cert_cn": "bob"}], False, "cert:bob"),
        ([{"zid": "1", "whatami": "router", "cert_cn": "lab"}], False, "router cert:lab"),
        (
            [
                {"zid": "1", "whatami": "client", "cert_cn": "bob"},
                {"zid": "2", "whatami": "client", "cert_cn": "carol"},
            ],
            False,
            "one of cert:bob, cert:carol",
        ),
        (
            [
                {"zid": "1", "whatami": "client", "cert_cn": "bob"},
                {"zid": "2", "whatami": "peer", "cert_cn": None},
            ],
            False,
            "one of cert:bob or 1 connection(s) without a certificate",
        ),
        (
            [{"zid": "1", "whatami": "client", "cert_cn": None}],
            True,
            "usrpwd user (Zenoh does not expose the name)",
        ),
    ],
)
def test_identity_text_claims_no_more_than_the_connections_prove(conns, usrpwd, expected):
    assert identity_text(conns, usrpwd=usrpwd) == expected


# ------------------------------------------------------------------------ over Zenoh


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond, timeout_s: float = 10.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


@pytest.fixture
def rig():
    return RigConfig.model_validate({"monitoring": {"listen": [f"tcp/127.0.0.1:{free_port()}"]}})


@pytest.fixture
def monitor(rig):
    mon = open_monitor(rig, activity="test", required=True)
    assert isinstance(mon, Monitor)
    yield mon
    mon.close()


@pytest.fixture
def sender(rig, monitor):
    s = zenoh.open(build_zenoh_config(mode="client", listen=[], connect=rig.monitoring.listen))
    time.sleep(0.2)  # let the rig's subscription reach the sender
    yield s
    s.close()


def test_every_malformed_payload_aborts_and_is_recorded(monitor, sender):
    for i, (name, payload, error) in enumerate(MALFORMED):
        sup = Supervisor(monitor.rig)
        monitor.attach(sup)
        sender.put(monitor.keys.abort, payload)
        wait_for(lambda n=i: len(monitor.abort_requests) > n, what=f"the record of {name}")
        assert sup.abort_requested, name
        reason, source, details = sup._abort
        assert (reason, source) == (ABORT_REASON, "zenoh")
        rec = monitor.abort_requests[i]
        assert details["status"] == "complete" and details["payload_bytes"] == len(payload)
        assert rec["payload_bytes"] == len(payload) and rec["abort_error"] is None
        assert rec["authenticated_identity"] == "unauthenticated"
        if error is not None:
            assert error in rec["parse_error"], name
            assert details["parse_error"] == rec["parse_error"]
        else:
            assert rec["parse_error"] is None, name


def drive(duration_s: float, amp: float = 0.02, f: float = 1.0) -> TimeHistory:
    # sin^2 starts and ends at rest: the pre-flight refuses a drive that starts moving
    t = np.arange(round(duration_s * FS)) / FS
    x = amp * np.sin(np.pi * f * t) ** 2
    chans = [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")]
    return TimeHistory(FS, chans, np.c_[x, -x], {"source": "test"})


class PutAt(BlockConsumer):
    """Puts ``payload`` on the abort key when block ``seq`` of the drive is handled."""

    name = "put-at"

    def __init__(self, session, key: str, payload: bytes, seq: int) -> None:
        super().__init__()
        self.session, self.key, self.payload, self.seq = session, key, payload, seq
        self.sent = False

    def handle_block(self, block) -> None:
        if block.seq == self.seq and block.phase == "drive" and not self.sent:
            self.session.put(self.key, self.payload)
            self.sent = True


class WaitsForTheAbort(Supervisor):
    """A supervisor whose checks wait, once ``trigger`` has sent, for the abort to arrive.

    In virtual time the loop can finish a 20 s drive before a loaded machine
    delivers a Zenoh message; the wait makes the test about what the abort
    does, not about how fast the network is.
    """

    def __init__(self, rig: RigConfig) -> None:
        super().__init__(rig)
        self.trigger: PutAt | None = None

    def _await_abort(self, time_s: float) -> None:
        trigger = self.trigger
        if trigger is None or self.abort_requested:
            return
        if time_s > 12.0:  # block 80 is long queued: its consumer must send it
            wait_for(lambda: trigger.sent, what="the consumer to send the abort")
        if trigger.sent:
            wait_for(lambda: self.abort_requested, what="the abort to reach the supervisor")

    def check(self, values, timestamp, *args, **kwargs):
        self._await_abort(float(timestamp))
        return super().check(values, timestamp, *args, **kwargs)

    def check_block(self, values, timestamps, *args, **kwargs):
        self._await_abort(float(timestamps[-1]))
        return super().check_block(values, timestamps, *args, **kwargs)


@pytest.mark.parametrize("which", ["deep [", "huge int in object", "binary garbage"])
def test_a_malformed_abort_stops_a_running_play_and_the_recording_says_why(
    monitor, sender, tmp_path, which
):
    payload = next(p for n, p, _ in MALFORMED if n == which)
    rec = tmp_path / "abort.mcap"
    sup = WaitsForTheAbort(monitor.rig)
    monitor.attach(sup)
    trigger = sup.trigger = PutAt(sender, monitor.keys.abort, payload, seq=80)
    result = play_drive(
        monitor.rig,
        drive(20.0),
        clock="virtual",
        output=rec,
        supervisor=sup,
        consumers=(*monitor.consumers, trigger),
        handle_signals=False,
    )
    assert trigger.sent
    assert result.tripped and result.trip.kind == "abort" and result.trip.source == "zenoh"
    assert result.samples < 20_000  # it did not drive on
    details = result.to_dict()["trip"]["details"]
    assert details["status"] == "complete" and details["parse_error"]
    assert details["authenticated_identity"] == "unauthenticated"
    events = [e for e in read_records(rec, "/events") if e["type"] == "abort"]
    assert len(events) == 1 and events[0]["source"] == "zenoh"
    assert ABORT_REASON in events[0]["message"]
    # the record of the trip event is the details as they stood when the loop
    # saw the abort: complete, or still pending, never half written
    assert events[0]["details"]["status"] in ("pending", "complete")
    if events[0]["details"]["status"] == "complete":
        assert events[0]["details"] == details


class Exploding(Supervisor):
    def request_abort(self, *args, **kwargs):
        raise RuntimeError("supervisor gone")


def test_a_failing_abort_is_logged_not_swallowed(monitor, sender, caplog):
    sup = Exploding(monitor.rig)
    monitor.attach(sup)
    seen: list[tuple[str, str]] = []
    monitor.add_abort_handler(lambda s, r: seen.append((s, r)))
    monitor.add_abort_handler(lambda s, r: 1 / 0)  # a failing handler is logged too
    with caplog.at_level(logging.WARNING, logger="rigctl.monitoring.publisher"):
        sender.put(monitor.keys.abort, json.dumps({"sender": "eve", "reason": "x"}))
        wait_for(lambda: monitor.abort_requests, what="the abort record")
        wait_for(lambda: len(caplog.records) >= 2, what="the log records")
    rec = monitor.abort_requests[0]
    assert rec["abort_error"] == "RuntimeError: supervisor gone"
    assert seen == [("eve", "x")]
    crit = [r for r in caplog.records if r.levelno == logging.CRITICAL]
    assert crit and "could NOT be passed to the supervisor" in crit[0].getMessage()
    assert any("handler" in r.getMessage() and r.levelno == logging.ERROR for r in caplog.records)


def test_an_abort_is_requested_before_the_payload_is_read(monitor, sender, monkeypatch):
    """The parse is made to blow up: the abort has already been requested."""
    from rigctl.monitoring import publisher

    def boom(*args, **kwargs):
        raise MemoryError("parser blew up")

    monkeypatch.setattr(publisher, "describe_abort_request", boom)
    sup = Supervisor(monitor.rig)
    monitor.attach(sup)
    sender.put(monitor.keys.abort, b"{}")
    wait_for(lambda: sup.abort_requested, what="the abort")
    assert sup._abort[:2] == (ABORT_REASON, "zenoh")
    assert sup._abort[2]["status"] == "pending"  # never described: still an abort


# ------------------------------------------------------------------------ identity


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    """A lab CA; the rig's certificate for 127.0.0.1; client certificates of bob and carol."""
    return make_certs(tmp_path_factory.mktemp("tls"), ("bob", "carol"))


def _tls_rig(certs, *, mtls: bool) -> RigConfig:
    port = free_port()
    return RigConfig.model_validate(
        {
            "monitoring": {
                "listen": [f"tls/127.0.0.1:{port}"],
                "tls": {
                    "root_ca_certificate": str(certs / "ca.pem"),
                    "listen_certificate": str(certs / "rig.pem"),
                    "listen_private_key": str(certs / "rig.key"),
                    "enable_mtls": mtls,
                },
            }
        }
    )


def _tls_client(certs, rig: RigConfig, who: str | None):
    extra = (
        {}
        if who is None
        else {
            "connect_certificate": str(certs / f"{who}.pem"),
            "connect_private_key": str(certs / f"{who}.key"),
        }
    )
    tls = TlsConfig(root_ca_certificate=str(certs / "ca.pem"), **extra)
    return zenoh.open(
        build_zenoh_config(mode="client", listen=[], connect=rig.monitoring.listen, tls=tls)
    )


def _abort_and_record(monitor, session, body: dict) -> dict:
    n = len(monitor.abort_requests)
    session.put(monitor.keys.abort, json.dumps(body))
    wait_for(lambda: len(monitor.abort_requests) > n, what="the abort record")
    return monitor.abort_requests[n]


def test_mutual_tls_records_the_certificate_beside_the_claim(certs):
    rig = _tls_rig(certs, mtls=True)
    with open_monitor(rig, required=True) as monitor:
        sup = Supervisor(rig)
        monitor.attach(sup)
        bob = _tls_client(certs, rig, "bob")
        try:
            time.sleep(0.3)
            rec = _abort_and_record(monitor, bob, {"sender": "alice@lab-pc", "reason": "r"})
            assert rec["sender_claim"] == "alice@lab-pc"  # the claim, kept as a claim
            assert rec["authenticated_identity"] == "cert:bob"
            assert [c["cert_cn"] for c in rec["connections"]] == ["bob"]
            assert sup._abort[2]["authenticated_identity"] == "cert:bob"
            carol = _tls_client(certs, rig, "carol")
            try:
                time.sleep(0.3)
                rec = _abort_and_record(monitor, carol, {"sender": "carol"})
                # two authenticated connections: which one sent it is not provable
                assert rec["authenticated_identity"] == "one of cert:bob, cert:carol"
            finally:
                carol.close()
        finally:
            bob.close()


def test_server_only_tls_authenticates_nobody(certs):
    rig = _tls_rig(certs, mtls=False)
    with open_monitor(rig, required=True) as monitor:
        monitor.attach(Supervisor(rig))
        anyone = _tls_client(certs, rig, None)
        try:
            time.sleep(0.3)
            rec = _abort_and_record(monitor, anyone, {"sender": "alice@lab-pc"})
        finally:
            anyone.close()
    assert rec["sender_claim"] == "alice@lab-pc"
    assert rec["authenticated_identity"] == "unauthenticated"


def test_user_password_login_is_recorded_without_a_name(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("bob:secret\n")
    port = free_port()
    rig = RigConfig.model_validate(
        {"monitoring": {"listen": [f"tcp/127.0.0.1:{port}"], "auth_dictionary_file": str(users)}}
    )
    with open_monitor(rig, required=True) as monitor:
        monitor.attach(Supervisor(rig))
        bob = zenoh.open(
            build_zenoh_config(
                mode="client",
                listen=[],
                connect=rig.monitoring.listen,
                user="bob",
                password="secret",
            )
        )
        try:
            time.sleep(0.3)
            rec = _abort_and_record(monitor, bob, {"sender": "alice@lab-pc"})
        finally:
            bob.close()
    assert rec["sender_claim"] == "alice@lab-pc"
    assert rec["authenticated_identity"] == "usrpwd user (Zenoh does not expose the name)"
