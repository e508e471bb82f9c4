"""Streaming MCAP recording of runs (rigctl.runtime.record) through rigctl.io.mcap."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
from rig_double import LagRig
from test_loop import Collect, sine_drive

from drivers.base import State
from rigctl.errors import InputError
from rigctl.io.mcap import list_topics, read_metadata, read_records, read_time_history, recover
from rigctl.runtime.loop import RunInfo, SampleBlock
from rigctl.runtime.play import play_drive
from rigctl.runtime.record import McapRecorder

FS = 1000.0


def _play(rig, tmp_path, driver=None, drive=None, recorder=None, **kw):
    out = tmp_path / "run.mcap"
    driver = driver or LagRig(rig)
    if driver.state is State.UNCONFIGURED:
        driver.configure()
    col = Collect()
    consumers = [col] if recorder is None else [recorder, col]
    res = play_drive(
        rig,
        drive or sine_drive(1.0),
        driver=driver,
        clock="virtual",
        output=None if recorder else out,
        consumers=consumers,
        handle_signals=False,
        **kw,
    )
    return res, col, (recorder.path if recorder else out)


def test_recording_holds_every_sample_setpoint_and_event(rig_config, tmp_path):
    drv = LagRig(rig_config)
    drv.inject("nan", 1.5, "rear_lvdt")
    res, col, out = _play(rig_config, tmp_path, driver=drv, metadata={"operator": "test"})
    assert res.tripped and res.recording == out
    assert {"/samples", "/events", "/summary"} <= set(list_topics(out))
    th = read_time_history(out, "/samples")
    names = [c.name for c in rig_config.channels] + ["middle_drive", "rear_drive"]
    assert list(th.names) == names
    assert th.channel("middle_drive").kind == "setpoint" and th.channel("rear_load").unit == "N"
    assert th.n_samples == res.timing.cycles and th.start_time == 0.0
    # bit for bit what the loop handed out (NaN included)
    np.testing.assert_array_equal(th.samples[:, :9], col.val)
    np.testing.assert_array_equal(th.samples[:, 9:], col.sp)
    events = read_records(out, "/events")
    trips = [e for e in events if e["type"] == "trip"]
    assert len(trips) == 1
    assert trips[0]["reason"] == "nan" and trips[0]["channel"] == "rear_lvdt"
    assert trips[0]["time_s"] == pytest.approx(res.trip.time_s)
    assert [e["reason"] for e in events if e["type"] == "state"] == [
        "ramp_in",
        "drive",
        "trip_ramp",
    ]
    (summary,) = read_records(out, "/summary")
    assert summary["tripped"] is True and summary["samples"] == res.samples
    assert summary["recorded_samples"] == th.n_samples and summary["recorder_dropped_blocks"] == 0
    meta = read_metadata(out)
    assert meta["rig"] == "sim-rig" and meta["operator"] == "test"
    assert meta["drive_start_s"] == pytest.approx(res.ramp_in_s)


def test_response_matches_recording_drive_phase(rig_config, tmp_path):
    res, _, out = _play(rig_config, tmp_path)
    th = read_time_history(out, "/samples")
    n_in = round(res.ramp_in_s * FS)
    np.testing.assert_array_equal(res.response.samples, th.samples[n_in : n_in + res.samples, :9])


def test_dropped_blocks_leave_gaps_on_the_grid(rig_config, tmp_path):
    class SlowRecorder(McapRecorder):
        # Stalls once, early: the loop (per-cycle, with this test double) goes
        # on for far longer than the stall, so blocks are dropped inside the
        # record, not only at its end, however the threads are scheduled.
        def handle_block(self, block):
            if block.seq == 3:
                time.sleep(0.1)
            super().handle_block(block)

    rec = SlowRecorder(tmp_path / "slow.mcap", capacity=2)
    res, col, out = _play(rig_config, tmp_path, recorder=rec, drive=sine_drive(20.0))
    assert rec.dropped > 0 and res.dropped_blocks >= rec.dropped
    th = read_time_history(out, "/samples")
    # gaps inside are NaN-filled, nothing is shifted: every kept row sits at
    # its own cycle (blocks dropped at the very start or end just shorten it)
    first = round(th.start_time * FS)
    assert first + th.n_samples <= res.timing.cycles
    assert th.metadata["gaps"]
    kept = ~np.isnan(th.samples[:, 9])
    assert kept.sum() == rec.samples_written
    np.testing.assert_array_equal(th.samples[kept, 9:], col.sp[first : first + th.n_samples][kept])
    (summary,) = read_records(out, "/summary")
    assert summary["recorder_dropped_blocks"] == rec.dropped


def test_unwritable_output_refused_before_motion(rig_config, tmp_path):
    drv = LagRig(rig_config)
    drv.configure()
    with pytest.raises(InputError, match="cannot create"):
        play_drive(
            rig_config,
            sine_drive(0.5),
            driver=drv,
            output=tmp_path / "no" / "x.mcap",
            handle_signals=False,
        )
    assert drv.activations == 0


def test_idle_recorder_flushes_by_wall_time(rig_config, tmp_path):
    # One block, then silence: the worker's idle poll must still close the
    # chunk within chunk_period_s, so a kill now would lose nothing.
    out = tmp_path / "idle.mcap"
    rec = McapRecorder(out, chunk_period_s=0.2)
    info = RunInfo(
        "sim-rig",
        FS,
        tuple(rig_config.measured_channels()),
        tuple(rig_config.setpoint_channels()),
        20,
    )
    rec.start(info)
    blk = SampleBlock(20, 9, 2, FS)
    blk.n = 20
    blk._values[:] = np.arange(180).reshape(20, 9)
    assert rec.offer(blk)
    deadline = time.monotonic() + 5.0
    snap = tmp_path / "snap.mcap"
    got = None
    while time.monotonic() < deadline:
        time.sleep(0.1)
        shutil.copy(out, snap)
        try:
            recover(snap, tmp_path / "rec.mcap")
            got = read_time_history(tmp_path / "rec.mcap", "/samples")
            break
        except InputError:
            continue
    rec.finish({})
    assert got is not None and got.n_samples == 20
    np.testing.assert_array_equal(got.samples[:, :9], blk._values)
