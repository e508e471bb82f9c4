"""``rigctl monitor`` in process: options, errors, --json lines, --count,
the text view, and `rigctl play` publishing (or not, with --no-monitor)."""

from __future__ import annotations

import json
import socket
import threading
import time

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.config import RigConfig
from rigctl.dsp.filtering import fade_ends
from rigctl.io.mcap import write_mcap
from rigctl.monitoring.attach import open_monitor
from rigctl.monitoring.client import MonitorClient, drain
from rigctl.monitoring.session import KeyExpressions, build_zenoh_config
from rigctl.runtime.play import play_drive
from rigctl.runtime.safety import Supervisor
from rigctl.signals import Channel, TimeHistory

pytestmark = pytest.mark.timeout(60)
FS = 1000.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def drive(duration_s: float) -> TimeHistory:
    t = np.arange(round(duration_s * FS)) / FS
    x = fade_ends(0.01 * np.sin(2 * np.pi * 2 * t)[:, None], round(0.1 * FS))[:, 0]
    chans = [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")]
    return TimeHistory(FS, chans, np.c_[x, -x])


@pytest.fixture(autouse=True)
def _no_env_config(monkeypatch):
    monkeypatch.delenv("RIGCTL_CONFIG", raising=False)


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["--count", "0"], "--count must be >= 1 block, got 0"),
        (["--duration", "-1"], "--duration must be > 0 s, got -1"),
        (["--connect", "127.0.0.1:7447", "--duration", "1"], "endpoint '127.0.0.1:7447'"),
    ],
)
def test_bad_options_exit_2_with_the_reason(argv, match, capsys):
    assert main(["monitor", *argv]) == 2
    assert match in capsys.readouterr().err


def test_bad_key_prefix_in_the_config_exits_2(tmp_path, capsys):
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[monitoring]\nkey_prefix = "lab/*/{rig}"\n')
    assert main(["monitor", "--config", str(cfg), "--duration", "0.1"]) == 2
    assert "wildcard" in capsys.readouterr().err


def test_nothing_to_connect_to_waits_and_ends_cleanly(capsys):
    code = main(
        ["monitor", "--json", "--connect", f"tcp/127.0.0.1:{free_port()}", "--duration", "0.5"]
    )
    out = capsys.readouterr()
    assert code == 0
    lines = [json.loads(x) for x in out.out.splitlines()]
    assert lines[-1]["kind"] == "monitor" and lines[-1]["status"] == "closed"
    assert lines[-1]["blocks_received"] == 0
    assert "waiting for" in out.err


def _play_later(rig, monitor, delay_s=0.5, duration_s=1.0):
    def go():
        time.sleep(delay_s)
        play_drive(
            rig,
            drive(duration_s),
            clock="virtual",
            consumers=monitor.consumers,
            handle_signals=False,
        )

    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t


def test_json_lines_and_count(capsys):
    port = free_port()
    rig = RigConfig.model_validate({"monitoring": {"listen": [f"tcp/127.0.0.1:{port}"]}})
    with open_monitor(rig, activity="cli-test", required=True) as monitor:
        worker = _play_later(rig, monitor)
        code = main(
            [
                "monitor",
                "--json",
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--count",
                "10",
                "--duration",
                "30",
            ]
        )
        worker.join(timeout=30)
    assert code == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    kinds = [x["kind"] for x in lines]
    assert kinds[0] == "monitor" and lines[0]["status"] == "ready" and lines[0]["mode"] == "client"
    info = [x for x in lines if x["kind"] == "info"]
    assert info and info[0]["rig"] == "sim-rig" and info[0]["state"]["activity"] == "cli-test"
    samples = [x for x in lines if x["kind"] == "samples"]
    assert [x["seq"] for x in samples] == list(range(10))
    assert set(samples[0]["last"]) == {c.name for c in rig.measured_channels()} | {
        "middle_drive",
        "rear_drive",
    }
    assert samples[0]["latency_s"] >= 0
    assert any(x["kind"] == "state" and x["state"] == "running" for x in lines)
    assert any(x["kind"] == "event" and x["type"] == "state" for x in lines)
    assert lines[-1]["status"] == "closed" and lines[-1]["blocks_received"] == 10


def test_text_view_is_plain_readable_text(capsys):
    port = free_port()
    rig = RigConfig.model_validate({"monitoring": {"listen": [f"tcp/127.0.0.1:{port}"]}})
    with open_monitor(rig, required=True) as monitor:
        worker = _play_later(rig, monitor, delay_s=0.3)
        code = main(["monitor", "--connect", f"tcp/127.0.0.1:{port}", "--duration", "2.5"])
        worker.join(timeout=30)
    out = capsys.readouterr().out
    assert code == 0
    assert "\x1b" not in out  # not a terminal: no screen clearing
    assert "rigctl monitor: rigctl/sim-rig" in out
    assert "state finished" in out and "middle_lvdt" in out and "rms (1 s)" in out
    assert out.rstrip().splitlines()[-1].endswith("0 missing, 0 out of order, 3 events")


def test_play_publishes_unless_no_monitor(tmp_path, capsys):
    port = free_port()
    cfg = tmp_path / "rig.toml"
    p = tmp_path / "d.mcap"
    write_mcap(p, {"/drive": drive(0.3)})
    # a listening subscriber the rig connects to, so it sees the run from block 0
    sub_port = free_port()
    cfg.write_text(
        f'[monitoring]\nlisten = ["tcp/127.0.0.1:{port}"]\nconnect = ["tcp/127.0.0.1:{sub_port}"]\n'
    )
    client = MonitorClient(
        build_zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{sub_port}"], connect=[]),
        KeyExpressions("rigctl/sim-rig"),
    )
    try:
        assert main(["play", str(p), "--config", str(cfg), "--json"]) == 0
        got = []
        while (m := drain(client, 0.5)) is not None:
            got.append(m)
        n_first = sum(m.kind == "samples" for m in got)
        assert n_first > 0
        assert main(["play", str(p), "--config", str(cfg), "--json", "--no-monitor"]) == 0
        assert drain(client, 0.5) is None  # nothing published with --no-monitor
    finally:
        client.close()
    assert json.loads(capsys.readouterr().out.splitlines()[0])["dropped_blocks"] == 0


def test_play_warns_and_still_runs_when_the_endpoint_is_taken(tmp_path, capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        cfg = tmp_path / "rig.toml"
        cfg.write_text(f'[monitoring]\nlisten = ["tcp/127.0.0.1:{busy.getsockname()[1]}"]\n')
        p = tmp_path / "d.mcap"
        write_mcap(p, {"/drive": drive(0.2)})
        assert main(["play", str(p), "--config", str(cfg), "--json"]) == 0
    err = capsys.readouterr().err
    assert "WARNING: monitoring is off" in err and "Address already in use" in err


def test_rig_option_sets_the_prefix(capsys):
    assert (
        main(
            [
                "monitor",
                "--json",
                "--rig",
                "bay-2",
                "--connect",
                f"tcp/127.0.0.1:{free_port()}",
                "--duration",
                "0.2",
            ]
        )
        == 0
    )
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert lines[-1]["prefix"] == "rigctl/bay-2"


def test_abort_option_reaches_the_supervisor_and_is_acknowledged(capsys):
    port = free_port()
    rig = RigConfig.model_validate({"monitoring": {"listen": [f"tcp/127.0.0.1:{port}"]}})
    sup = Supervisor(rig)
    with open_monitor(rig, required=True, supervisor=sup) as monitor:
        code = main(
            [
                "monitor",
                "--abort",
                "rear strap loose",
                "--sender",
                "dave@bay",
                "--connect",
                f"tcp/127.0.0.1:{port}",
                "--json",
            ]
        )
        requests = list(monitor.abort_requests)
    assert code == 0
    out = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert out == {
        "kind": "abort",
        "acknowledged": True,
        "sender": "dave@bay",
        "run_active": False,
        "rig": "sim-rig",
    }
    assert sup.abort_requested
    assert requests[0]["source"] == "zenoh" and requests[0]["sender_claim"] == "dave@bay"
    assert requests[0]["reason_claim"] == "rear strap loose"


def test_abort_without_a_rig_fails(capsys):
    code = main(
        [
            "monitor",
            "--abort",
            "x",
            "--connect",
            f"tcp/127.0.0.1:{free_port()}",
            "--duration",
            "0.3",
        ]
    )
    assert code == 1
    assert "abort NOT sent" in capsys.readouterr().err
