"""The parent's heartbeat (rigctl.runtime.rtbeat) and the hold at rest in the
real-time process: a parent that is alive but stopped makes the child ramp
the rig home (source "parent") and hold it; a live parent's child holds the
rig supervised between runs. Real child processes (spawn), the simulated
rig; no timing is asserted beyond "before the drive's end"."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from rigctl.runtime.rtbeat import ParentBeat
from rigctl.runtime.rtprocess import RealtimeRunner

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[2]


def test_beat_counts_and_ages_across_an_attached_view():
    beat = ParentBeat.create()
    try:
        seen = ParentBeat.attach(beat.name)
        try:
            n0 = seen.count
            time.sleep(0.2)
            assert seen.age() >= 0.2  # nobody beat: the age grows
            beat.beat()
            assert seen.count == n0 + 1
            assert seen.age() < 0.2
        finally:
            seen.close()
    finally:
        beat.close()


def test_the_child_holds_the_rig_supervised_between_runs(rig_config):
    with RealtimeRunner(rig_config, clock="realtime", hold_period_s=0.01) as runner:
        first = runner.status()["hold"]
        time.sleep(0.5)
        st = runner.status()
        assert st["hold"]["armed"] is True and st["driver_state"] == "INACTIVE"
        # ~50 cycles in 0.5 s at 10 ms; at least some ran in between
        assert st["hold"]["cycles"] > first["cycles"]
        assert st["hold"]["trips"] == 0 and st["parent_hung"] is False
        rows = runner.rest_rows(20)
        assert rows.shape == (20, len(rig_config.channels))
        names = [c.name for c in rig_config.channels]
        pos = [names.index(a.position_channel) for a in rig_config.actuators]
        assert np.isfinite(rows).all()
        home = np.array([a.home_m for a in rig_config.actuators])
        assert np.abs(rows[:, pos] - home).max() < 1e-3  # held at home


def test_a_stopped_parent_makes_the_child_ramp_home_and_hold(rig_config, tmp_path):
    journal = tmp_path / "journal.json"
    ready = tmp_path / "child.pid"
    result = tmp_path / "result.json"
    script = textwrap.dedent(f"""
        import json, sys
        sys.path[:0] = [{str(ROOT / "tests" / "runtime")!r}, {str(ROOT / "tests")!r}]
        from pathlib import Path
        from rigctl.config import load_rig_config
        from rigctl.runtime.blocks import BlockConsumer
        from rigctl.runtime.rtprocess import RealtimeRunner
        from rigctl.runtime.safety import validate_drive
        from test_loop import sine_drive

        class Tell(BlockConsumer):
            def handle_block(self, block):
                if block.phase == "drive":
                    Path({str(ready)!r}).write_text(str(runner.pid))

        if __name__ == "__main__":
            # the watchdog's timeout from the rig config (the default is 2 s)
            rig = load_rig_config(env={{}}, overrides={{"service.parent_timeout_s": 0.5}})
            runner = RealtimeRunner(
                rig, clock="realtime", journal={str(journal)!r}, hold_period_s=0.01
            )
            runner.start()
            before = runner.status()["hold"]["cycles"]
            res = runner.run(validate_drive(rig, sine_drive(20.0)), [Tell()])
            st = runner.status()
            Path({str(result)!r}).write_text(json.dumps({{
                "trip": res.trip.to_event(), "samples": res.drive_samples_played,
                "hold": st["hold"], "parent_hung": st["parent_hung"],
                "cycles_since_run": st["hold"]["cycles"] - before,
                "driver_state": st["driver_state"],
            }}))
            runner.close()
    """)
    path = tmp_path / "parent.py"
    path.write_text(script)
    parent = subprocess.Popen([sys.executable, str(path)], cwd=tmp_path)
    try:
        deadline = time.monotonic() + 90
        while not ready.exists() and time.monotonic() < deadline and parent.poll() is None:
            time.sleep(0.05)
        assert ready.exists(), "the parent never reached the drive phase"
        os.kill(parent.pid, signal.SIGSTOP)  # alive, but it neither reads nor beats
        stopped = time.monotonic()
        while not journal.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert journal.exists(), "the child wrote no journal while its parent was stopped"
        waited = time.monotonic() - stopped
        time.sleep(1.0)  # the child holds the rig meanwhile (its result waits)
        os.kill(parent.pid, signal.SIGCONT)
        assert parent.wait(timeout=60) == 0
    finally:
        if parent.poll() is None:
            os.kill(parent.pid, signal.SIGCONT)
            parent.kill()
    rec = json.loads(journal.read_text())
    trip = rec["summary"]["trip"]
    assert trip["type"] == "abort" and trip["source"] == "parent", trip
    assert "not beaten" in trip["message"]
    assert rec["parent_alive"] is True  # hung, not dead
    assert rec["driver_state"] == "INACTIVE"
    # the ramp home: the last setpoint is home, long before the 20 s drive's end
    np.testing.assert_allclose(
        rec["last_setpoint_m"], [a.home_m for a in rig_config.actuators], atol=1e-12
    )
    assert rec["summary"]["samples"] < 20_000 and waited < 15.0
    # resumed, the parent gets the same result, and the child holds the rig again
    out = json.loads(result.read_text())
    assert out["trip"]["source"] == "parent" and out["samples"] < 20_000
    assert out["hold"]["armed"] is True and out["driver_state"] == "INACTIVE"
    # held while the parent was stopped: some 100 cycles in that second at 10 ms,
    # not blocked in sending a result the stopped parent would not read
    assert out["cycles_since_run"] >= 20, out
    assert out["parent_hung"] is False
