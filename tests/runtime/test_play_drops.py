"""Blocks a slow consumer drops are named in the log, and only gaps in the
recording are a warning (rigctl/runtime/play.py)."""

from __future__ import annotations

import logging
import time

from test_loop import sine_drive

from rigctl.config import load_rig_config
from rigctl.io.mcap import read_time_history
from rigctl.runtime.blocks import BlockConsumer
from rigctl.runtime.play import play_drive


class SlowView(BlockConsumer):
    """A live view that cannot keep up with virtual time."""

    name = "slow-view"

    def __init__(self) -> None:
        super().__init__(capacity=1)

    def handle_block(self, block) -> None:
        time.sleep(0.02)


def _drop_records(caplog):
    return [r for r in caplog.records if "dropped by slow consumers" in r.getMessage()]


def test_a_live_view_s_drops_are_named_and_not_a_warning(tmp_path, caplog):
    rig = load_rig_config(env={})
    out = tmp_path / "run.mcap"
    with caplog.at_level(logging.INFO, logger="rigctl.runtime.play"):
        res = play_drive(
            rig,
            sine_drive(5.0),
            clock="virtual",
            output=out,
            consumers=[SlowView()],
            handle_signals=False,
        )
    assert res.dropped_blocks > 0
    (rec,) = _drop_records(caplog)
    msg = rec.getMessage()
    assert rec.levelno == logging.INFO, msg
    assert f"{res.dropped_blocks} blocks dropped by slow consumers (slow-view " in msg
    assert msg.endswith("; the recording is complete")
    # and it is: every cycle of the run is in the file
    assert read_time_history(out, "/samples").n_samples == res.timing.cycles


def test_without_a_recording_the_drops_are_still_named(caplog):
    rig = load_rig_config(env={})
    with caplog.at_level(logging.INFO, logger="rigctl.runtime.play"):
        res = play_drive(
            rig, sine_drive(5.0), clock="virtual", consumers=[SlowView()], handle_signals=False
        )
    (rec,) = _drop_records(caplog)
    assert res.dropped_blocks > 0 and rec.levelno == logging.INFO
    assert rec.getMessage() == (
        f"{res.dropped_blocks} blocks dropped by slow consumers (slow-view {res.dropped_blocks})"
    )
