"""The subscriber side without a network: the live view's statistics and
sequence bookkeeping, the text view, and the live-stream recorder."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.io.mcap import list_topics, read_records, read_time_history
from rigctl.monitoring.client import LiveView, StreamRecorder
from rigctl.signals import Channel

FS = 1000.0
CHANNELS = [
    Channel("middle_lvdt", "m", "lvdt").to_dict(),
    Channel("rear_load", "N", "load").to_dict(),
    Channel("middle_drive", "m", "setpoint").to_dict(),
]


def header(seq, start, n, run_id="r1", wall=None):
    h = {
        "format": "rigctl.samples/1",
        "seq": seq,
        "start_time_s": start,
        "n_samples": n,
        "sample_rate_hz": FS,
        "channels": CHANNELS,
        "phase": "drive",
        "status": 0,
        "run": 1,
        "run_id": run_id,
        "rig": "sim-rig",
    }
    if wall is not None:
        h["wall_time_s"] = wall
    return h


def blocks(x, rows=20, run_id="r1"):
    for k in range(0, len(x), rows):
        yield header(k // rows, k / FS, len(x[k : k + rows]), run_id), x[k : k + rows]


def test_statistics_cover_the_last_second():
    t = np.arange(3000) / FS
    x = np.c_[0.01 * np.sin(2 * np.pi * 5 * t), 1e4 + 100 * t, np.where(t < 2.5, 0.0, 1.0)]
    view = LiveView(window_s=1.0)
    for h, rows in blocks(x):
        view.on_samples(h, rows, received_s=0.0)
    last = x[-1000:]
    stats = {s["name"]: s for s in view.statistics()}
    assert stats["middle_lvdt"]["rms"] == pytest.approx(np.sqrt(np.mean(last[:, 0] ** 2)))
    assert stats["middle_lvdt"]["rms"] == pytest.approx(0.01 / np.sqrt(2), rel=1e-6)
    assert stats["rear_load"]["min"] == pytest.approx(last[:, 1].min())
    assert stats["rear_load"]["max"] == pytest.approx(1e4 + 100 * 2.999)
    assert stats["rear_load"]["value"] == x[-1, 1] and stats["rear_load"]["unit"] == "N"
    assert stats["middle_drive"]["rms"] == pytest.approx(np.sqrt(0.5))  # half the window at 1
    assert view.blocks == 150 and view.missing == 0 and view.out_of_order == 0


def test_missing_and_out_of_order_blocks_are_counted_per_run():
    view = LiveView()
    rows = np.zeros((20, 3))
    for seq in (0, 1, 4, 3, 5):
        line = view.on_samples(header(seq, seq * 0.02, 20), rows, received_s=0.0)
    assert view.missing == 2 and view.out_of_order == 1 and line["missing_before"] == 0
    # a new run restarts the numbering without counting a gap
    line = view.on_samples(header(0, 0.0, 20, run_id="r2"), rows, received_s=0.0)
    assert view.missing == 2 and line["seq"] == 0 and view.runs == ["r1", "r2"]


def test_block_summary_and_latency():
    view = LiveView()
    rows = np.array([[0.001, 5.0, 0.002], [0.003, 6.0, 0.004]])
    line = view.on_samples(header(0, 0.5, 2, wall=100.0), rows, received_s=100.004)
    assert line["kind"] == "samples" and line["seq"] == 0 and line["n_samples"] == 2
    assert line["last"] == {"middle_lvdt": 0.003, "rear_load": 6.0, "middle_drive": 0.004}
    assert line["latency_s"] == pytest.approx(0.004)


def test_state_changes_are_told_apart_from_heartbeats():
    view = LiveView()
    base = {
        "state": "running",
        "lifecycle": "ACTIVE",
        "phase": "drive",
        "run_id": "a",
        "activity": "play",
        "time_s": 1.0,
    }
    assert view.on_state(base)
    assert not view.on_state({**base, "time_s": 2.0, "reason": "heartbeat"})
    assert view.on_state({**base, "phase": "ramp_out"})
    assert view.on_state({**base, "phase": "ramp_out", "summary": {"samples": 3}})


def test_text_view_shows_state_channels_iteration_and_events():
    view = LiveView()
    assert "waiting for the rig" in view.render("rigctl/sim-rig")
    view.on_state(
        {
            "state": "running",
            "lifecycle": "ACTIVE",
            "phase": "drive",
            "activity": "iterate",
            "run": 3,
            "time_s": 2.5,
        }
    )
    for h, rows in blocks(np.ones((100, 3)) * [0.001, 2e4, 0.0]):
        view.on_samples(h, rows, received_s=0.0)
    view.on_iteration(
        {
            "iteration": 2,
            "iterations": 6,
            "rms_error": 0.0312,
            "rms_error_pct": {"middle_lvdt": 3.25, "rear_lvdt": 4.5},
        }
    )
    view.on_event(
        {
            "type": "abort",
            "time_s": 1.234,
            "reason": "abort",
            "source": "zenoh:alice",
            "message": "remote operator abort by alice",
        }
    )
    text = view.render("rigctl/sim-rig")
    assert "state running" in text and "phase drive" in text and "run 3" in text
    assert (
        "iteration 2/6: rms_error 0.0312, rms_error_pct (middle_lvdt 3.25, rear_lvdt 4.5)" in text
    )
    assert "rear_load" in text and "rms (1 s)" in text and "20000" in text
    assert "abort" in text and "t = 1.234 s" in text and "zenoh:alice" in text
    assert "\x1b" not in text  # plain text: no terminal escapes in the view itself


def test_stream_recorder_writes_the_recording_layout_one_file_per_run(tmp_path):
    out = tmp_path / "live.mcap"
    rec = StreamRecorder(out, {"command": "test"})
    x = np.arange(300.0).reshape(100, 3)
    rec.on_event(
        {
            "type": "state",
            "time_s": 0.0,
            "reason": "drive",
            "run_id": "r1",
            "format": "rigctl.event/1",
            "rig": "sim-rig",
            "run": 1,
            "wall_time_s": 5.0,
        }
    )
    for h, rows in blocks(x):
        rec.on_samples(h, rows)
    rec.on_state({"state": "finished", "run_id": "r1", "summary": {"samples": 100}})
    for h, rows in blocks(2 * x, run_id="r2"):
        rec.on_samples(h, rows)
    rec.close()
    assert rec.files == [out, tmp_path / "live-2.mcap"]
    th = read_time_history(out, "/samples")
    np.testing.assert_array_equal(th.samples, x)
    assert [c.to_dict() for c in th.channels] == CHANNELS and th.sample_rate == FS
    assert list_topics(out) == ["/samples", "/events", "/summary"]
    assert read_records(out, "/events") == [{"type": "state", "time_s": 0.0, "reason": "drive"}]
    assert read_records(out, "/summary")[0]["samples"] == 100
    np.testing.assert_array_equal(read_time_history(tmp_path / "live-2.mcap").samples, 2 * x)
