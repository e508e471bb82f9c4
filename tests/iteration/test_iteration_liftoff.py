"""Tyre lift-off left out of the drive correction, and drives faded to rest at
their ends: the pieces, and what they do inside the iteration."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.config import IterationConfig
from rigctl.dsp.filtering import fade_ends, raised_cosine
from rigctl.errors import InputError
from rigctl.iteration.liftoff import liftoff_weight
from rigctl.iteration.update import DriveIterator, IterationSettings
from rigctl.signals import Channel, TimeHistory
from tests.iteration_support import DRIVES, band_limited_target, plant, second_order_frf

FS = 200.0


def _loads(n: int, lifted: list[tuple[float, float]], *, static: float = 70e3) -> TimeHistory:
    """A rear load cell at ``static`` N with 20 kN of 3 Hz motion, at 0 N
    inside each ``(start_s, end_s)``; a middle one that never lifts."""
    t = np.arange(n) / FS
    rear = static + 20e3 * np.sin(2 * np.pi * 3 * t)
    for a, b in lifted:
        rear[(t >= a) & (t < b)] = 0.0
    middle = static + 10e3 * np.sin(2 * np.pi * 2 * t)
    return TimeHistory(
        FS,
        [Channel("middle_load", "N", "load"), Channel("rear_load", "N", "load")],
        np.column_stack([middle, rear]),
    )


def test_lift_off_events_are_found_with_their_times_and_duration():
    r = _loads(2000, [(2.0, 2.1), (6.5, 6.55)])
    w, events = liftoff_weight(
        r, ["middle_load", "rear_load"], fraction=0.05, margin_s=0.0, edge_s=0.0
    )
    assert [e.channel for e in events] == ["rear_load"]
    ev = events[0]
    assert ev.start_s == pytest.approx((2.0, 6.5), abs=1 / FS)
    assert ev.duration_s == pytest.approx(0.15, abs=2 / FS)
    # The threshold is 5% of the channel's mean (the static load, less the holes).
    assert ev.threshold == pytest.approx(0.05 * r["rear_load"].mean())
    t = np.arange(2000) / FS
    assert np.all(w[(t >= 2.0) & (t < 2.1)] == 0.0)
    assert np.all(w[(t < 1.9) | ((t > 2.2) & (t < 6.4)) | (t > 6.7)] == 1.0)
    msg = ev.message(4)
    assert msg.startswith(f"iteration 4: rear_load fell below {ev.threshold:.4g} N (tyre off")
    assert "t = 2.00, 6.50 s (2 events, 0.150 s in all)" in msg
    assert "left out of the drive correction" in msg


def test_margin_widens_and_edges_smooth_the_hole():
    r = _loads(2000, [(4.0, 4.1)])
    w, _ = liftoff_weight(r, ["rear_load"], fraction=0.05, margin_s=0.05, edge_s=0.1)
    t = np.arange(2000) / FS
    # Zero on the lifted samples (the margin is wider than half the edge),
    # below 1 over the margin, rising to 1 over the edge.
    assert np.all(w[(t >= 4.0) & (t < 4.1)] == 0.0)
    assert np.all(w[(t >= 3.95) & (t < 4.15)] < 1.0)
    assert np.all((w >= 0) & (w <= 1))
    # No step larger than one edge's slope: 1 / (edge samples).
    assert np.max(np.abs(np.diff(w))) <= 1 / round(0.1 * FS) + 1e-12
    assert np.all(w[(t < 3.8) | (t > 4.3)] == 1.0)


def test_no_lift_off_no_weight_and_bad_settings_are_refused():
    r = _loads(1000, [])
    assert liftoff_weight(r, ["middle_load", "rear_load"]) == (None, [])
    lifted = _loads(1000, [(1.0, 1.2)])
    assert liftoff_weight(lifted, ["rear_load"], fraction=0.0) == (None, [])
    assert liftoff_weight(lifted, ["no_such_load"]) == (None, [])  # skipped, not an error
    for kw, text in (
        ({"fraction": 1.0}, "fraction"),
        ({"fraction": -0.1}, "fraction"),
        ({"margin_s": -1.0}, "margin"),
        ({"edge_s": -1.0}, "edge"),
    ):
        with pytest.raises(InputError, match=text):
            liftoff_weight(lifted, ["rear_load"], **kw)


def test_fade_ends_brings_both_ends_to_rest_and_leaves_the_middle():
    x = np.ones((1000, 2))
    y = fade_ends(x.copy(), 100)
    assert np.all(y[0] == 0) and np.all(y[-1] == 0)
    assert np.array_equal(y[100:-100], x[100:-100])
    w = raised_cosine(100)
    assert w[0] == 0 and w[-1] == pytest.approx(1.0)
    assert np.all(np.diff(w) >= 0)
    assert abs(w[1] - w[0]) < 1e-3 and abs(w[-1] - w[-2]) < 1e-3  # zero slope at both ends
    # A fade longer than half the record fades each half, never overlapping.
    z = fade_ends(np.ones((10, 1)), 50)
    assert z[0, 0] == 0 and z[-1, 0] == 0 and np.all(z >= 0)


def _iterator(**changes):
    s = IterationSettings(**{"tolerance_pct": 0.01, "update": "classic", **changes})
    return DriveIterator(
        second_order_frf(), band_limited_target(), s, list(DRIVES), ["middle_load", "rear_load"]
    )


def test_every_drive_starts_and_ends_at_rest_with_the_fade():
    it = _iterator(fade_s=1.0)
    d1 = it.frf_initial_drive()
    n = round(1.0 * FS)
    raw = _iterator(fade_s=0.0).frf_initial_drive()
    assert np.abs(raw.samples[0]).max() > 0  # the inverse filter reaches the ends
    assert np.all(d1.samples[0] == 0) and np.all(d1.samples[-1] == 0)
    assert np.array_equal(d1.samples[n:-n], raw.samples[n:-n])
    play = plant(second_order_frf(), 0.8)
    step = it.step(1, d1, play(d1))
    assert np.all(step.next_drive.samples[0] == 0) and np.all(step.next_drive.samples[-1] == 0)


def test_lift_off_samples_are_left_out_of_the_correction():
    # A response equal to the target except a 0.3 s burst of error where the
    # rear wheel is off its post: with the lift-off weight there is nothing
    # left to correct; without it the burst drives a correction.
    target = band_limited_target()
    n = target.samples.shape[0]
    t = np.arange(n) / FS
    burst = (t >= 20.0) & (t < 20.3)
    resp = target.samples.copy()
    resp[burst] += 0.004
    loads = _loads(n, [(19.9, 20.4)])
    response = TimeHistory(
        FS, [*target.channels, *loads.channels], np.column_stack([resp, loads.samples])
    )
    d = _iterator(fade_s=0.0).frf_initial_drive()
    watched = _iterator(fade_s=0.0, liftoff_fraction=0.05).step(1, d, response)
    blind = _iterator(fade_s=0.0, liftoff_fraction=0.0).step(1, d, response)
    change_watched = np.abs(watched.next_drive.samples - d.samples).max()
    change_blind = np.abs(blind.next_drive.samples - d.samples).max()
    assert change_blind > 1e-3
    assert change_watched < 0.05 * change_blind
    assert any("rear_load fell below" in m for m in watched.notices)
    assert not any("fell below" in m for m in blind.notices)
    # The metrics still count the lift-off: the operator sees the real error.
    assert watched.worst_rms_error_pct == blind.worst_rms_error_pct > 0


def test_the_settings_refuse_bad_values_and_old_sessions_resume_without_them():
    with pytest.raises(InputError, match="fade_s"):
        IterationSettings(fade_s=-1.0)
    with pytest.raises(InputError, match="liftoff_fraction"):
        IterationSettings(liftoff_fraction=1.0)
    with pytest.raises(ValueError, match="fade_s"):
        IterationConfig(fade_s=-0.5)
    with pytest.raises(ValueError, match="liftoff_fraction"):
        IterationConfig(liftoff_fraction=1.5)
    # A session record written before the two settings existed: they are off.
    old = IterationSettings().to_dict()
    del old["fade_s"], old["liftoff_fraction"]
    s = IterationSettings.from_dict(old)
    assert s.fade_s == 0.0 and s.liftoff_fraction == 0.0
    assert IterationSettings.from_dict(IterationSettings().to_dict()) == IterationSettings()
