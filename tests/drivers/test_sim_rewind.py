"""Rewinding the simulated rig (the virtual-time loop's speculative blocks):
a block exchanged, rewound and replayed cycle by cycle gives the readings of
a run that never speculated, bit for bit, faults and noise chunks included."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.base import State
from drivers.sim import SimDriver

FS = 1000.0


def _setpoints(n):
    t = np.arange(n) / FS
    return np.c_[0.01 * np.sin(2 * np.pi * 2.0 * t), 0.005 * np.sin(2 * np.pi * 3.0 * t)]


def _driver(rig, faults):
    d = SimDriver(rig)
    d.configure()
    for f in faults:
        d.inject_fault(**f)
    d.activate()
    return d


def _frame_row(frame):
    return np.r_[frame.values, frame.timestamp, int(frame.status)]


FAULT_SETS = {
    "none": [],
    "mixed": [
        {"kind": "nan", "channel": "rear_lvdt", "at_s": 3.3, "duration_s": 0.5},
        {"kind": "stuck", "channel": "middle_load", "at_s": 5.01, "duration_s": 1.0},
        {"kind": "stall", "channel": "rear", "at_s": 6.2, "duration_s": 0.3},
        {"kind": "comm_loss", "at_s": 7.1, "duration_s": 0.2},
        {"kind": "runaway", "channel": "middle", "at_s": 1.1, "duration_s": 0.01},
        {"kind": "stale", "at_s": 2.2, "duration_s": 0.3},
        {"kind": "out_of_range", "channel": "rear_accel", "at_s": 4.0, "duration_s": 0.4},
    ],
}


@pytest.mark.parametrize("faults", list(FAULT_SETS))
def test_speculate_rewind_replay_is_bit_identical(rig_config, faults):
    n, block = 9000, 250  # 9000 rows cross two of the 4096-row noise chunks
    sp = _setpoints(n)
    d = _driver(rig_config, FAULT_SETS[faults])
    ref = np.array([_frame_row(d.exchange(sp[i])) for i in range(n)])
    d.close()

    d = _driver(rig_config, FAULT_SETS[faults])
    v, ts, st = np.zeros((block, 9)), np.zeros(block), np.zeros(block, dtype=np.int64)
    rows = []
    for j, k in enumerate(range(0, n, block)):
        s = slice(k, k + block)
        snap = d.exchange_block_speculative(sp[s], v, ts, st)
        assert snap is not None
        if j % 2:  # keep the speculative readings
            rows.extend(np.c_[v, ts, st])
        else:  # rewind, replay one cycle at a time
            d.rewind(snap)
            rows.extend(_frame_row(d.exchange(x)) for x in sp[s])
    d.close()
    np.testing.assert_array_equal(np.array(rows), ref)


def test_rewind_keeps_a_fault_injected_after_the_snapshot(rig_config):
    d = _driver(rig_config, [])
    sp = _setpoints(100)
    v, ts, st = np.zeros((100, 9)), np.zeros(100), np.zeros(100, dtype=np.int64)
    snap = d.exchange_block_speculative(sp, v, ts, st)
    fault = d.inject_fault("nan", "rear_lvdt", at_s=0.05)
    d.rewind(snap)
    assert fault in d.plant.faults.faults
    assert d.plant.time_s == 0.0
    frames = [d.exchange(x).values.copy() for x in sp]
    assert np.isnan(frames[50][2]) and not np.isnan(frames[49][2])
    d.close()


def test_speculation_needs_an_active_driver(rig_config):
    d = SimDriver(rig_config)
    d.configure()
    v, ts, st = np.zeros((10, 9)), np.zeros(10), np.zeros(10, dtype=np.int64)
    assert d.exchange_block_speculative(_setpoints(10), v, ts, st) is None  # INACTIVE
    assert d.plant.time_s == 0.0
    d.close()


def test_a_refused_block_leaves_the_rig_untouched(rig_config):
    """Non-finite setpoints: nothing applied, the driver not faulted; the
    per-cycle path that follows reports it the usual way."""
    d = _driver(rig_config, [])
    sp = _setpoints(10)
    sp[5, 1] = np.nan
    v, ts, st = np.zeros((10, 9)), np.zeros(10), np.zeros(10, dtype=np.int64)
    before = d.plant.state
    assert d.exchange_block_speculative(sp, v, ts, st) is None
    np.testing.assert_array_equal(d.plant.state, before)
    assert d.plant.time_s == 0.0 and d.state is State.ACTIVE
    d.close()


def test_rewind_refuses_what_is_not_a_snapshot(rig_config):
    d = _driver(rig_config, [])
    d.exchange(_setpoints(1)[0])
    with pytest.raises(TypeError, match=r"sim: rewind needs a snapshot of this driver.*NoneType"):
        d.rewind(None)
    assert d.plant.time_s == pytest.approx(1.0 / FS)  # the rig did not move back
    d.close()
