"""The real-time loop in a process of its own (rigctl.runtime.rtprocess):
real child processes (spawn), the simulated rig, loopback only.

The expectations are independent of the process split: the run in process
(the same code on the same deterministic sim) gives the response, blocks and
events the separate process must reproduce bit for bit; the rest are the
safety outcomes (a ramp to home, a closed recording) and counts. No timing
is asserted.
"""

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
from test_loop import Collect, assert_no_step, sine_drive

from drivers.base import State, create_driver
from drivers.sim.variants import sample_cases
from rigctl.errors import ConfigError, DriveLimitError, InputError, RealtimeProcessError
from rigctl.io.mcap import read_records, read_time_history
from rigctl.runtime.loop import DriveLoop
from rigctl.runtime.play import play_drive
from rigctl.runtime.rtprocess import RealtimeRunner
from rigctl.runtime.safety import Supervisor, validate_drive
from rigctl.runtime.shm_ring import BLOCK, FINISH, MESSAGE, ShmRing

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[2]


def _setpoints(rig, drive):
    return validate_drive(rig, drive)


def _inline(rig, drives, clock="virtual"):
    """The reference: the same drives through one driver in this process."""
    driver = create_driver(rig)
    driver.configure()
    out = []
    try:
        for d in drives:
            col = Collect()
            res = DriveLoop(rig, driver, clock=clock, consumers=[col]).run(_setpoints(rig, d))
            out.append((res, col))
            if driver.state is State.FAULT:
                driver.reset()
    finally:
        driver.close()
    return out


def _assert_same_run(ref, got):
    (r_res, r_col), (g_res, g_col) = ref, got
    np.testing.assert_array_equal(g_res.response, r_res.response)
    np.testing.assert_array_equal(g_col.val, r_col.val)
    np.testing.assert_array_equal(g_col.sp, r_col.sp)
    assert g_col.starts == r_col.starts and g_col.phases == r_col.phases
    assert g_col.events == r_col.events
    assert g_res.trip == r_res.trip
    assert g_res.drive_samples_played == r_res.drive_samples_played
    assert g_col.summary["samples"] == r_col.summary["samples"]


def _assert_complete_in_order(col, cycles):
    """Every cycle once, blocks contiguous on the sample grid."""
    t = 0.0
    for start, n in col.starts:
        assert start == pytest.approx(t, abs=1e-9)
        t = start + n / 1000.0
    assert sum(n for _, n in col.starts) == cycles


# ----------------------------------------------------------------------- the ring


def _produce(name, n_blocks, rows, n_ch, n_act):
    """Producer process: blocks whose every value encodes (seq, row, column)."""
    from rigctl.runtime.blocks import SampleBlock

    ring = ShmRing.attach(name)
    blk = SampleBlock(rows, n_ch, n_act, 1000.0)
    pushed = []
    for seq in range(n_blocks):
        blk.seq, blk.n = seq, rows - seq % 3
        blk.start_time = seq * rows / 1000.0
        blk.phase = ("ramp_in", "drive", "ramp_out")[seq % 3]
        blk.status = seq % 7
        blk._values[:] = seq * 1000.0 + np.arange(rows * n_ch).reshape(rows, n_ch)
        blk._setpoints[:] = -seq - np.arange(rows * n_act).reshape(rows, n_act) / 1e3
        if ring.push_block(blk):
            pushed.append(seq)
    while not ring.push_finish():
        time.sleep(0.0005)
    ring.close()


def _expect_block(blk, seq, rows, n_ch, n_act):
    n = rows - seq % 3
    assert blk.n == n and blk.seq == seq and blk.status == seq % 7
    assert blk.phase == ("ramp_in", "drive", "ramp_out")[seq % 3]
    assert blk.start_time == seq * rows / 1000.0
    np.testing.assert_array_equal(
        blk.values, (seq * 1000.0 + np.arange(rows * n_ch).reshape(rows, n_ch))[:n]
    )
    np.testing.assert_array_equal(
        blk.setpoints, (-seq - np.arange(rows * n_act).reshape(rows, n_act) / 1e3)[:n]
    )


def test_ring_full_drops_and_counts_never_waits():
    import multiprocessing as mp

    from rigctl.runtime.blocks import SampleBlock

    rows, n_ch, n_act, slots, n = 20, 9, 2, 8, 50
    ring = ShmRing.create(slots, rows, n_ch, n_act)
    try:
        p = mp.get_context("spawn").Process(target=_produce, args=(ring.name, n, rows, n_ch, n_act))
        p.start()
        # Nobody reads: the producer must still finish its 50 pushes (the
        # finish mark waits for room, so free one slot once it has dropped).
        deadline = time.monotonic() + 60
        while ring.dropped < n - slots and time.monotonic() < deadline:
            time.sleep(0.01)
        assert ring.dropped == n - slots
        blk = SampleBlock(rows, n_ch, n_act, 1000.0)
        for seq in range(slots):  # the first 8 kept, in order, intact
            kind, _ = ring.pop(blk)
            assert kind == BLOCK
            _expect_block(blk, seq, rows, n_ch, n_act)
        p.join(60)
        assert p.exitcode == 0
        assert ring.pop(blk) == (FINISH, b"")
        assert ring.pop(blk) == (0, None)
    finally:
        ring.close()


def test_ring_concurrent_blocks_arrive_in_order_and_untorn():
    import multiprocessing as mp

    from rigctl.runtime.blocks import SampleBlock

    rows, n_ch, n_act, n = 20, 9, 2, 3000
    ring = ShmRing.create(4, rows, n_ch, n_act)
    try:
        p = mp.get_context("spawn").Process(target=_produce, args=(ring.name, n, rows, n_ch, n_act))
        p.start()
        blk = SampleBlock(rows, n_ch, n_act, 1000.0)
        seen = []
        while True:
            kind, _ = ring.pop(blk)
            if kind == 0:
                continue
            if kind == FINISH:
                break
            _expect_block(blk, blk.seq, rows, n_ch, n_act)  # every value of the slot
            seen.append(blk.seq)
        p.join(60)
        assert seen == sorted(set(seen))
        assert len(seen) + ring.dropped == n
    finally:
        ring.close()


def test_ring_messages_and_bad_sizes():
    ring = ShmRing.create(2, 0, 0, 0, message_bytes=64)
    try:
        from rigctl.runtime.blocks import SampleBlock

        assert ring.push_message(b"abc") and ring.push_message(b"")
        assert not ring.push_message(b"full")  # two slots: full, kept by the caller
        blk = SampleBlock(0, 0, 0, 1.0)
        assert ring.pop(blk) == (MESSAGE, b"abc")
        assert ring.pop(blk) == (MESSAGE, b"")
        with pytest.raises(ValueError, match="does not fit"):
            ring.push_message(b"x" * 65)
    finally:
        ring.close()
    with pytest.raises(ValueError, match="at least 2 slots"):
        ShmRing.create(1, 10, 1, 1)


# ------------------------------------------------------------ the same run, bit for bit


def _fault_rig(rig):
    rig = rig.model_copy(deep=True)
    rig.driver.settings = {
        "faults": [
            {"kind": "out_of_range", "channel": "rear_lvdt", "at_s": 1.8, "duration_s": 0.05}
        ]
    }
    return rig


@pytest.mark.parametrize("case", ["default", "variant", "trip"])
def test_separate_process_run_equals_inline_bit_for_bit(rig_config, case):
    rig = {
        "default": lambda: rig_config,
        "variant": lambda: sample_cases(9, seed=3)[4].rig(rig_config),
        "trip": lambda: _fault_rig(rig_config),
    }[case]()
    drives = [sine_drive(2.0), sine_drive(1.0, amp=0.02, f=3.0)]
    ref = _inline(rig, drives)
    with RealtimeRunner(rig, clock="virtual") as runner:
        for (r_res, r_col), d in zip(ref, drives, strict=True):
            col = Collect()
            res = runner.run(_setpoints(rig, d), [col])
            _assert_same_run((r_res, r_col), (res, col))
            _assert_complete_in_order(col, res.timing.cycles)
            if res.trip is not None:
                assert res.trip.kind == "trip" and case == "trip"
                assert runner.reset() == "INACTIVE"
        assert runner.status()["driver_state"] == "INACTIVE"
    if case == "trip":
        assert ref[0][0].trip is not None


def test_realtime_clock_in_its_own_process_plays_the_same_run(rig_config, tmp_path):
    drive = sine_drive(0.5)
    (ref,) = _inline(rig_config, [drive])
    col = Collect()
    res = play_drive(
        rig_config,
        drive,
        clock="realtime",
        output=tmp_path / "rt.mcap",
        consumers=[col],
        handle_signals=False,
    )
    assert res.process == "separate" and res.clock == "realtime"
    # the sim's physics do not depend on the wall clock: the same bits
    np.testing.assert_array_equal(res.response.samples, ref[0].response)
    _assert_complete_in_order(col, res.timing.cycles)
    np.testing.assert_array_equal(col.val, ref[1].val)
    th = read_time_history(tmp_path / "rt.mcap", "/samples")
    np.testing.assert_array_equal(th.samples[:, :9], ref[1].val)
    np.testing.assert_array_equal(th.samples[:, 9:], ref[1].sp)
    assert read_records(tmp_path / "rt.mcap", "/summary")[0]["dropped_blocks"] == 0


def test_virtual_time_stays_in_process_by_default(rig_config):
    res = play_drive(rig_config, sine_drive(0.3), handle_signals=False)
    assert res.process == "inline" and res.clock == "virtual"


def test_child_has_one_thread_frozen_gc_and_the_driver(rig_config):
    with RealtimeRunner(rig_config, clock="virtual") as runner:
        st = runner.status()
        assert st["threads"] == 1 and st["gc_frozen"] > 0 and st["pid"] == runner.pid
        assert st["driver_state"] == "INACTIVE" and not st["running"]
        assert runner.pid != os.getpid()


# ------------------------------------------------------------------------ aborts


def test_abort_through_the_command_queue_ramps_to_rest(rig_config):
    rig = rig_config
    with RealtimeRunner(rig, clock="realtime") as runner:
        asked = []

        def on_block(block):
            if block.phase == "drive" and not asked:
                asked.append(runner.status())
                runner.abort("test abort", "test", {"who": "pytest"})

        col = Collect(on_block=on_block)
        res = runner.run(_setpoints(rig, sine_drive(4.0)), [col])
        assert asked[0]["running"] and asked[0]["threads"] == 1
        assert res.trip.kind == "abort" and res.trip.source == "test"
        assert res.trip.details == {"who": "pytest"}
        assert 0 < res.drive_samples_played < 4000
        home = [a.home_m for a in rig.actuators]
        np.testing.assert_allclose(col.sp[-1], home, atol=1e-12)
        assert_no_step(rig, col.sp)
        assert [e["reason"] for e in col.events if e["type"] == "state"][-1] == "trip_ramp"
        # the abort was that run's: the next run plays in full
        res2 = runner.run(_setpoints(rig, sine_drive(0.2)), [])
        assert res2.trip is None and res2.drive_samples_played == 200


def test_abort_pending_before_the_run_moves_nothing(rig_config):
    sup = Supervisor(rig_config)
    sup.request_abort("remote abort between jobs", "zenoh")
    col = Collect()
    res = play_drive(
        rig_config,
        sine_drive(0.5),
        clock="realtime",
        supervisor=sup,
        consumers=[col],
        handle_signals=False,
    )
    assert res.process == "separate"
    assert res.trip.kind == "abort" and res.trip.source == "zenoh" and res.samples == 0


def test_sigint_to_the_parent_reaches_the_child_as_abort(rig_config):
    sent = []

    def on_block(block):
        if block.phase == "drive" and not sent:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGINT)  # the parent only, as a terminal would too

    col = Collect(on_block=on_block)
    res = play_drive(
        rig_config, sine_drive(4.0), clock="realtime", consumers=[col], handle_signals=True
    )
    assert res.tripped and res.trip.kind == "abort" and res.trip.source == "signal"
    np.testing.assert_allclose(col.sp[-1], [a.home_m for a in rig_config.actuators], atol=1e-12)


# ------------------------------------------------------------------------- crashes


def test_sigkilled_child_gives_a_clear_error_and_a_readable_recording(rig_config, tmp_path):
    out = tmp_path / "killed.mcap"
    runner_pid = []

    class Killer(Collect):
        def handle_block(self, block):
            super().handle_block(block)
            if len(self.values) == 30:
                os.kill(runner_pid[0], signal.SIGKILL)

    # play_drive makes its runner inside: find the child as our only rigctl-rt child
    col = Killer()
    orig_start = RealtimeRunner.start

    def start(self):
        orig_start(self)
        runner_pid.append(self.pid)

    RealtimeRunner.start = start
    try:
        with pytest.raises(RealtimeProcessError, match=r"died.*signal 9"):
            play_drive(
                rig_config,
                sine_drive(3.0),
                clock="realtime",
                output=out,
                consumers=[col],
                handle_signals=False,
            )
    finally:
        RealtimeRunner.start = orig_start
    th = read_time_history(out, "/samples")
    assert th.n_samples >= 30 * rig_config.monitoring.block_period_s * 1000 - 1
    np.testing.assert_array_equal(th.samples[:, :9], col.val[: th.n_samples])
    events = read_records(out, "/events")
    assert events[-1]["type"] == "error" and events[-1]["reason"] == "rt_process_died"
    (summary,) = read_records(out, "/summary")
    assert "died" in summary["error"] and summary["tripped"] is True


def test_parent_that_dies_makes_the_child_ramp_home(rig_config, tmp_path):
    journal = tmp_path / "journal.json"
    ready = tmp_path / "child.pid"
    script = textwrap.dedent(f"""
        import sys, time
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
            rig = load_rig_config(env={{}})
            runner = RealtimeRunner(rig, clock="realtime", journal={str(journal)!r})
            runner.start()
            runner.run(validate_drive(rig, sine_drive(20.0)), [Tell()])
    """)
    path = tmp_path / "parent.py"
    path.write_text(script)
    parent = subprocess.Popen([sys.executable, str(path)], cwd=tmp_path)
    try:
        deadline = time.monotonic() + 90
        while not ready.exists() and time.monotonic() < deadline and parent.poll() is None:
            time.sleep(0.05)
        assert ready.exists(), "the parent never reached the drive phase"
        child = int(ready.read_text())
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        while not journal.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert journal.exists(), "the orphaned child wrote no journal"
        while time.monotonic() < deadline and _running(child):
            time.sleep(0.05)
        assert not _running(child), "the orphaned child did not exit"
    finally:
        if parent.poll() is None:
            parent.kill()
    rec = json.loads(journal.read_text())
    trip = rec["summary"]["trip"]
    assert trip["type"] == "abort" and trip["source"] == "parent"
    assert rec["parent_alive"] is False and rec["driver_state"] == "INACTIVE"
    assert rec["summary"]["samples"] < 20_000
    np.testing.assert_allclose(
        rec["last_setpoint_m"], [a.home_m for a in rig_config.actuators], atol=1e-12
    )


def _running(pid):
    """Alive and not a zombie (an orphan's new parent may reap it late)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


# ---------------------------------------------------------------- errors, overflow


def test_errors_in_the_child_come_back_with_their_class(rig_config):
    with RealtimeRunner(rig_config, clock="virtual") as runner:
        with pytest.raises(DriveLimitError, match="shape"):
            runner.run(np.zeros((100, 3)), [])
        # still usable afterwards
        assert runner.run(_setpoints(rig_config, sine_drive(0.2)), []).drive_samples_played == 200
    bad = rig_config.model_copy(deep=True)
    bad.driver.settings = {"no_such_setting": 1}
    with pytest.raises(ConfigError, match="no_such_setting"):
        RealtimeRunner(bad, clock="virtual").start()


def test_consumer_that_fails_to_start_refuses_the_run(rig_config):
    class Broken(Collect):
        def on_start(self, info):
            raise OSError("disk full")

    with RealtimeRunner(rig_config, clock="virtual") as runner:
        with pytest.raises(OSError, match="disk full"):
            runner.run(_setpoints(rig_config, sine_drive(0.2)), [Broken()])
        assert runner.status()["driver_state"] == "INACTIVE"
        assert runner.run(_setpoints(rig_config, sine_drive(0.2)), []).trip is None


def test_bad_process_options_are_refused(rig_config):
    with pytest.raises(InputError, match="process must be"):
        play_drive(rig_config, sine_drive(0.2), process="thread")
    driver = create_driver(rig_config)
    with pytest.raises(InputError, match="one process only"):
        play_drive(rig_config, sine_drive(0.2), driver=driver, process="separate")
    with pytest.raises(InputError, match="fork"):
        RealtimeRunner(rig_config, start_method="fork")


def test_ring_overflow_in_a_run_is_counted_and_never_blocks(rig_config):
    drive = sine_drive(3.0)
    (ref,) = _inline(rig_config, [drive])
    total = len(ref[1].starts)
    col = Collect()
    # a 2-block ring and a relay that looks every 0.2 s: the child (virtual
    # time, hundreds of blocks a second) must drop, count and go on
    with RealtimeRunner(rig_config, clock="virtual", ring_slots=2, poll_s=0.2) as runner:
        res = runner.run(_setpoints(rig_config, drive), [col])
    np.testing.assert_array_equal(res.response, ref[0].response)  # the run itself is whole
    assert res.dropped_blocks > 0
    assert len(col.starts) + res.dropped_blocks == total
    assert col.summary["dropped_blocks"] == res.dropped_blocks
    # what arrived is in order; the events all arrived
    assert [s for s, _ in col.starts] == sorted(s for s, _ in col.starts)
    assert col.events == ref[1].events


def test_a_process_bound_driver_stays_in_process(rig_config):
    """python-can's virtual bus exists only in the process that opened it: the
    CAN driver on it declares process_bound, and neither play_drive nor the
    runner moves its loop to another process (nothing is configured)."""
    from rigctl.errors import CapabilityError

    rig = rig_config.model_copy(deep=True)
    rig.driver.name = "can"
    rig.driver.settings = {"channel": "rtprocess-bound", "interface": "virtual"}
    assert create_driver(rig).check_capabilities().process_bound
    with pytest.raises(CapabilityError, match="process_bound"):
        play_drive(rig, sine_drive(0.2), clock="realtime", process="separate", handle_signals=False)
    with pytest.raises(CapabilityError, match="process_bound"):
        RealtimeRunner(rig, clock="realtime").start()
    other = rig.model_copy(deep=True)
    other.driver.settings = {"channel": "can0", "interface": "socketcan"}
    assert not create_driver(other).check_capabilities().process_bound


def test_a_child_killed_between_runs_is_replaced(rig_config):
    with RealtimeRunner(rig_config, clock="virtual") as runner:
        first = runner.pid
        os.kill(first, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while runner.alive() and time.monotonic() < deadline:
            time.sleep(0.01)
        res = runner.run(_setpoints(rig_config, sine_drive(0.2)), [])
        assert res.drive_samples_played == 200 and runner.pid != first
