"""Speculative blocks of the virtual-time loop: a run on the simulated rig in
blocks (exchange ahead, let the supervisor judge the block, rewind and replay
cycle by cycle when it would trip) must be the same run, bit for bit, as one
exchange per cycle: the same readings, setpoints, blocks, events and trips.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from drivers.sim import SimDriver
from rigctl.dsp.filtering import fade_ends
from rigctl.runtime.clock import RealTimeClock, VirtualClock
from rigctl.runtime.loop import PRE_MOTION_S, SPECULATIVE_ROWS, BlockConsumer, DriveLoop
from rigctl.runtime.safety import Supervisor

FS = 1000.0


class Collect(BlockConsumer):
    name = "collect"

    def __init__(self):
        super().__init__(capacity=100_000, poll_s=0.001)
        self.blocks, self.events = [], []

    def handle_block(self, block):
        self.blocks.append(
            (
                block.seq,
                block.start_time,
                block.phase,
                int(block.status),
                block.values.copy(),
                block.setpoints.copy(),
            )
        )

    def handle_event(self, event):
        self.events.append(event)


def _drive(seconds=2.0, amp=0.02):
    t = np.arange(round(seconds * FS)) / FS
    x = fade_ends(amp * np.sin(2 * np.pi * 2.0 * t)[:, None], round(0.1 * FS))[:, 0]
    return np.c_[x, 0.5 * x]


def _run(rig, rows, drive, faults=(), driver_cls=SimDriver):
    drv = driver_cls(rig)
    drv.configure()
    for f in faults:
        drv.inject_fault(**f)
    col = Collect()
    loop = DriveLoop(rig, drv, clock=VirtualClock(), consumers=[col], speculative_rows=rows)
    try:
        res = loop.run(drive)
    finally:
        drv.close()
    return res, col, loop


def _assert_same_run(a, b):
    (ra, ca, _), (rb, cb, _) = a, b
    np.testing.assert_array_equal(ra.response, rb.response)
    assert ra.trip == rb.trip
    assert ra.timing.cycles == rb.timing.cycles
    assert (ra.drive_samples_played, ra.ramp_in_samples, ra.ramp_out_samples) == (
        rb.drive_samples_played,
        rb.ramp_in_samples,
        rb.ramp_out_samples,
    )
    assert len(ca.blocks) == len(cb.blocks)
    for x, y in zip(ca.blocks, cb.blocks, strict=True):
        assert x[:4] == y[:4]
        np.testing.assert_array_equal(x[4], y[4])
        np.testing.assert_array_equal(x[5], y[5])
    assert ca.events == cb.events


def test_speculation_is_on_only_for_virtual_time_and_a_rewindable_driver(rig_config):
    drv = SimDriver(rig_config)
    assert DriveLoop(rig_config, drv, clock=VirtualClock()).speculative_rows == SPECULATIVE_ROWS
    assert DriveLoop(rig_config, drv, clock=RealTimeClock()).speculative_rows == 0
    assert (
        DriveLoop(rig_config, drv, clock=VirtualClock(), speculative_rows=1).speculative_rows == 0
    )

    class Plain(SimDriver):  # the same sim, declaring it cannot rewind
        capabilities = dataclasses.replace(SimDriver.capabilities, rewind=False)

    assert DriveLoop(rig_config, Plain(rig_config), clock=VirtualClock()).speculative_rows == 0
    drv.close()


def test_a_subclass_with_its_own_exchange_is_not_bypassed(rig_config):
    """A sim subclass that changes the per-cycle exchange gets no speculative
    blocks (they would skip its override): its run is the per-cycle one."""

    class Offset(SimDriver):
        def _exchange(self, setpoints, frame, active):
            status = super()._exchange(setpoints, frame, active)
            frame.values[0] += 1e-3  # a front LVDT offset only this path adds
            return status

    drive = _drive(1.0)
    res, _, _ = _run(rig_config, SPECULATIVE_ROWS, drive, driver_cls=Offset)
    ref, _, _ = _run(rig_config, 0, drive, driver_cls=Offset)
    plain, _, _ = _run(rig_config, 0, drive)
    np.testing.assert_array_equal(res.response, ref.response)
    np.testing.assert_allclose(res.response[:, 0] - plain.response[:, 0], 1e-3, atol=1e-6)


def test_clean_run_identical_to_per_cycle(rig_config):
    drive = _drive(2.0)
    per_cycle = _run(rig_config, 0, drive)
    assert per_cycle[0].trip is None
    # block lengths that do and do not divide the consumer block and the phases
    for rows in (SPECULATIVE_ROWS, 37, 2):
        _assert_same_run(per_cycle, _run(rig_config, rows, drive))


# faults 0.2 s into the drive (pre-motion 0.05 s, ramp in about 1.1 s)
FAULTS = [
    {"kind": "nan", "channel": "rear_lvdt", "at_s": 1.35},
    {"kind": "dropout", "channel": "middle_accel", "at_s": 1.351},
    {"kind": "comm_loss", "at_s": 1.4},
    {"kind": "pressure_drop", "channel": "middle", "at_s": 1.3},
    {"kind": "stall", "channel": "rear", "at_s": 1.3},
    {"kind": "stuck", "channel": "front_lvdt", "at_s": 1.2},
    {"kind": "nan", "channel": "middle_load", "at_s": 0.5},  # during the ramp in
    {"kind": "runaway", "channel": "middle", "at_s": 1.3},  # the motion estimates
    {"kind": "runaway", "channel": "rear", "at_s": 1.6, "velocity_m_s": -1.1},
    {"kind": "stale", "at_s": 1.3},  # the heartbeat
    {"kind": "out_of_range", "channel": "rear_actuator", "at_s": 1.33},
]


@pytest.mark.parametrize("fault", FAULTS, ids=[f"{f['kind']}@{f['at_s']}" for f in FAULTS])
def test_trip_identical_to_per_cycle(rig_config, fault):
    drive = _drive(2.0)
    per_cycle = _run(rig_config, 0, drive, [fault])
    assert per_cycle[0].trip is not None and per_cycle[0].trip.kind == "trip"
    _assert_same_run(per_cycle, _run(rig_config, SPECULATIVE_ROWS, drive, [fault]))
    _assert_same_run(per_cycle, _run(rig_config, 23, drive, [fault]))


def test_velocity_trip_identical_to_per_cycle(rig_config):
    """A run-away while the post already moves fast: found by the velocity
    estimate inside a block, at the same cycle in the replay."""
    t = np.arange(1200) / FS
    fade = np.sin(np.pi / 2 * np.clip(np.minimum(t, t[-1] - t) / 0.2, 0.0, 1.0)) ** 2
    x = 0.85 / 60.0 * np.sin(60.0 * t) * fade  # 0.85 m/s, 51 m/s^2 at the peaks
    drive = np.c_[x, -x]
    rise = int(np.argmax(np.diff(-x)))  # the rear post's fastest rise
    fault = {
        "kind": "runaway",
        "channel": "rear",
        "at_s": PRE_MOTION_S + (1000 + rise + 18) / FS,
    }  # ramp in: 1000 cycles
    per_cycle = _run(rig_config, 0, drive, [fault])
    assert per_cycle[0].trip.reason == "velocity"
    _assert_same_run(per_cycle, _run(rig_config, SPECULATIVE_ROWS, drive, [fault]))
    _assert_same_run(per_cycle, _run(rig_config, 61, drive, [fault]))


def test_fault_that_ends_within_a_block_and_noise_chunks(rig_config):
    """A short comm loss (no trip: under the heartbeat timeout) replays its
    block and goes on in blocks; 6 s cross the sim's 4096-row noise chunks."""
    fault = {"kind": "stuck", "channel": "rear_accel", "at_s": 2.0, "duration_s": 0.03}
    drive = _drive(5.0, amp=0.01)
    per_cycle = _run(rig_config, 0, drive, [fault])
    assert per_cycle[0].trip is None
    _assert_same_run(per_cycle, _run(rig_config, SPECULATIVE_ROWS, drive, [fault]))


def test_abort_during_a_block_stops_at_its_first_cycle(rig_config):
    """An abort seen when a block is judged is applied at the block's first
    cycle (as if it came just before it): replayed cycle by cycle, ramped home."""
    holder = {}

    class AbortingSim(SimDriver):
        def exchange_block_speculative(self, setpoints, values, timestamps, statuses):
            snap = super().exchange_block_speculative(setpoints, values, timestamps, statuses)
            if snap is not None and self.plant.time_s > 1.6 and "at" not in holder:
                holder["at"] = round(self.plant.time_s * FS) - len(setpoints)
                holder["loop"].request_abort("remote stop", "zenoh")
            return snap

    drv = AbortingSim(rig_config)
    drv.configure()
    col = Collect()
    loop = DriveLoop(rig_config, drv, clock=VirtualClock(), consumers=[col])
    holder["loop"] = loop
    first = round(PRE_MOTION_S * FS)  # plant steps before cycle 0
    res = loop.run(_drive(2.0))
    drv.close()
    assert res.trip.kind == "abort" and res.trip.source == "zenoh"
    assert res.trip.cycle == holder["at"] - first
    sp = np.concatenate([b[5] for b in col.blocks])
    assert len(sp) == res.timing.cycles
    assert (np.abs(np.diff(sp, axis=0)) * FS <= 1.0 + 1e-9).all()
    np.testing.assert_array_equal(sp[-1], [0.0, 0.0])


# ------------------------------------------------ check_block against check()


def _frames(rig, n, seed):
    drv = SimDriver(rig)
    drv.configure()
    drv.activate()
    t = np.arange(n) / FS
    sp = np.c_[0.01 * np.sin(2 * np.pi * 1.5 * t), 0.008 * np.sin(2 * np.pi * 2.5 * t)]
    values, stamps = np.zeros((n, len(drv.channels))), np.zeros(n)
    for i in range(n):
        f = drv.exchange(sp[i])
        values[i], stamps[i] = f.values, f.timestamp
    drv.close()
    return sp, values, stamps


def _per_cycle(sup, sp, values, stamps, statuses, c0):
    for i in range(len(sp)):
        t = (c0 + i) / FS
        trip = sup.check(values[i], stamps[i], int(statuses[i]), sp[i], t, cycle=c0 + i, now_s=t)
        if trip is not None:
            return trip
    return None


def _state(sup):
    return (
        np.array(sup._sp_cols).tolist(),
        sup._sp_head,
        list(sup._sp_prev),
        list(sup._prev_values),
        list(sup._repeats),
        list(sup._est_x),
        list(sup._est_v),
        list(sup._est_a),
        sup._last_timestamp,
        sup._last_fresh_s,
    )


def _speed_up(sp, v, i):
    """From cycle i the middle post and its setpoint speed up at 50 m/s^2 to
    1.5 m/s: only the velocity estimate trips (no acceleration, no tracking)."""
    n = len(sp) - i
    x = np.cumsum(np.minimum(50.0 * np.arange(n) / FS, 1.5)) / FS
    sp[i:, 0] += x
    v[i:, 5] += x


SPOILERS = {
    "clean": lambda sp, v, ts, st, i: None,
    "nan": lambda sp, v, ts, st, i: v.__setitem__((i, 2), np.nan),
    "range": lambda sp, v, ts, st, i: v.__setitem__((i, 7), 600.0),
    "stroke": lambda sp, v, ts, st, i: v.__setitem__((i, 5), 0.12),
    "force": lambda sp, v, ts, st, i: v.__setitem__((i, 4), 260e3),
    "status": lambda sp, v, ts, st, i: st.__setitem__(i, 1 << 3),
    "stale": lambda sp, v, ts, st, i: ts.__setitem__(i, ts[i - 1]),
    "stuck": lambda sp, v, ts, st, i: v.__setitem__((slice(i, None), 0), v[i, 0]),
    # a 4 mm step of the rear position: an acceleration trip
    "jump": lambda sp, v, ts, st, i: v.__setitem__((slice(i, None), 6), v[i:, 6] + 0.004),
    "velocity": lambda sp, v, ts, st, i: _speed_up(sp, v, i),
}
REASONS = {
    "nan": "nan",
    "range": "out_of_range",
    "stroke": "stroke",
    "force": "force",
    "status": "driver_status",
    "stuck": "stuck",
    "jump": "acceleration",
    "velocity": "velocity",
}


@pytest.mark.parametrize("spoiler", list(SPOILERS))
def test_check_block_agrees_with_check(rig_config, spoiler):
    rig = rig_config.model_copy(deep=True)
    rig.safety.stuck_samples = 30  # so that a stuck channel trips inside a block
    n, block = 600, 100
    sp, values, stamps = _frames(rig, n, 0)
    statuses = np.zeros(n, dtype=np.int64)
    SPOILERS[spoiler](sp, values, stamps, statuses, 333)
    sup = Supervisor(rig)
    sup.arm(values[0], sp[0], 0.0, -1.0)
    tripped = False
    for c0 in range(0, n, block):
        s = slice(c0, c0 + block)
        ref = copy.deepcopy(sup)
        trip = _per_cycle(ref, sp[s], values[s], stamps[s], statuses[s], c0)
        before = _state(sup)
        clear = sup.check_block(values[s], stamps[s], statuses[s], sp[s], (c0 + block - 1) / FS)
        if trip is not None:
            assert not clear and _state(sup) == before  # nothing changed: replay
            assert trip.reason == REASONS[spoiler]
            tripped = True
            break
        if clear:
            assert _state(sup) == _state(ref)
        else:  # "not certainly clear" is allowed only for a stale timestamp
            assert spoiler == "stale"
            sup = ref
    assert tripped == (spoiler not in ("clean", "stale"))


def test_check_block_refuses_while_an_abort_is_pending(rig_config):
    sp, values, stamps = _frames(rig_config, 50, 0)
    sup = Supervisor(rig_config)
    sup.arm(values[0], sp[0], 0.0, -1.0)
    sup.request_abort("stop", "test")
    assert not sup.check_block(values, stamps, np.zeros(50, dtype=np.int64), sp, 0.049)


def test_virtual_clock_advance_equals_waits():
    a, b = VirtualClock(), VirtualClock()
    a.start(1e-3)
    b.start(1e-3)
    for _ in range(57):
        a.wait()
    assert b.now_after(57) == a.now()
    b.advance(57)
    assert b.now() == a.now()


@pytest.mark.parametrize("width", [2, 3, 21, 250, 251])
@pytest.mark.parametrize("rows", [1, 7, 250])
def test_running_min_max_is_the_brute_force_one(width, rows):
    from rigctl.runtime.blockcheck import running_extreme as _running

    x = np.random.default_rng(width * 1000 + rows).normal(size=(width - 1 + rows, 2))
    windows = np.lib.stride_tricks.sliding_window_view(x, width, axis=0)
    np.testing.assert_array_equal(_running(x, width, np.minimum), windows.min(axis=2))
    np.testing.assert_array_equal(_running(x, width, np.maximum), windows.max(axis=2))
