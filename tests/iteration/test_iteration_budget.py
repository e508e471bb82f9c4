"""The error budget (rigctl/iteration/budget.py) on errors built from known
parts: each part found where it was put, the parts adding up exactly."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.iteration.budget import PARTS, budget_message, error_budget

FS = 200.0
N = round(40 * FS)
T = np.arange(N) / FS
BAND = (0.3, 40.0)
#: Whole cycles in the 40 s record: each tone's power falls on its own line.
BELOW = 0.05 * np.sin(2 * np.pi * 0.1 * T)  # mean square 1.25e-3
ABOVE = 0.02 * np.sin(2 * np.pi * 60.0 * T)  # 2e-4
CLIPPED = 0.03 * np.sin(2 * np.pi * 5.0 * T)  # 4.5e-4, what the limits took away
REST = 0.01 * np.sin(2 * np.pi * 3.0 * T)  # 5e-5, orthogonal to the clipped part
LIFT = slice(round(20 * FS), round(20.5 * FS))


def _burst() -> np.ndarray:
    """A Hann-windowed 10 Hz burst in 20-20.5 s: in band, and on those samples only."""
    b = np.zeros(N)
    w = np.hanning(LIFT.stop - LIFT.start)
    b[LIFT] = 0.2 * w * np.sin(2 * np.pi * 10.0 * T[LIFT])
    return b


def _case():
    target = np.column_stack([np.sin(2 * np.pi * 2.0 * T), 0.5 * np.sin(2 * np.pi * 1.5 * T)])
    error = np.column_stack([BELOW + ABOVE + CLIPPED + REST + _burst(), REST])
    mask = np.zeros(N, dtype=bool)
    mask[LIFT] = True
    return target, target - error, mask


def _ms(x):
    return float(np.mean(x**2))


def test_each_part_is_found_where_it_was_put_and_the_parts_add_up():
    target, response, mask = _case()
    noise = 0.004 * np.random.default_rng(2).standard_normal((N, 2))
    repeat = response + noise
    clipped = np.column_stack([CLIPPED, np.zeros(N)])
    b = error_budget(
        target,
        response,
        ("a", "b"),
        fs_hz=FS,
        error_band_hz=BAND,
        repeat=repeat,
        clipped_change=clipped,
        liftoff=mask,
    )
    t_ms = 0.5
    a = b["a"]

    def ms(part):  # back from % of the target's RMS to a mean square
        return (a["parts"][part]["pct"] / 100) ** 2 * t_ms

    # (The burst's own spectrum leaks a few 1e-5 of its power out of the band.)
    assert ms("below_band") == pytest.approx(_ms(BELOW), rel=1e-3)
    assert ms("above_band") == pytest.approx(_ms(ABOVE), rel=1e-3)
    # The floor: half the in-band power of the two plays' difference.
    in_band = (BAND[1] - BAND[0]) / (FS / 2)
    floor = 0.004**2 * in_band / 2
    assert ms("repeatability") == pytest.approx(floor, rel=0.1)
    # Everything in band on the lift-off samples (the burst and the others'
    # share of those 0.5 s), less the floor's share of them.
    f = mask.mean()
    on_lift = np.sum((_burst() + CLIPPED + REST)[LIFT] ** 2) / N
    assert ms("liftoff") == pytest.approx(on_lift - floor * f, rel=0.02)
    # All of the clipped content's direction (off the lift-off samples), none
    # of the orthogonal rest.
    assert ms("clipping") == pytest.approx(_ms(CLIPPED) * (1 - f), rel=0.02)
    assert ms("rest") == pytest.approx(_ms(REST) * (1 - f) - floor * (1 - f), rel=0.1)
    # Exactly additive: the squares of the parts make the full figure's.
    total = sum((a["parts"][p]["pct"]) ** 2 for p in PARTS)
    assert total == pytest.approx(a["rms_error_full_pct"] ** 2, rel=1e-9)
    assert sum(a["parts"][p]["share"] for p in PARTS) == pytest.approx(1.0, rel=1e-12)
    full = 100 * np.sqrt(_ms(response[:, 0] - target[:, 0]) / t_ms)
    assert a["rms_error_full_pct"] == pytest.approx(full, rel=1e-6)
    assert a["repeat_measured"] and a["repeat_full_pct"] == pytest.approx(
        100 * 0.004 / np.sqrt(2) / np.sqrt(t_ms), rel=0.05
    )
    # Channel b: no clipped content, nothing on the lift-off samples but its share of REST.
    pb = b["b"]["parts"]
    assert pb["clipping"]["pct"] == 0.0 and pb["below_band"]["pct"] < 1e-6
    assert (pb["liftoff"]["pct"] / 100) ** 2 * 0.125 == pytest.approx(
        (_ms(REST[LIFT]) - floor) * f, rel=0.2
    )
    lines = budget_message(b, BAND)
    assert lines[0].startswith(f"a: {a['rms_error_full_pct']:.2f}% full band, ")
    assert "below the band" in lines[0] and "drive-limit clipping" in lines[0]


def test_clipping_counts_only_what_the_clipped_content_would_remove():
    target, response, mask = _case()
    kw = {"fs_hz": FS, "error_band_hz": BAND, "liftoff": mask}
    # Content that would have pushed the error the other way removes nothing.
    away = error_budget(
        target, response, ("a", "b"), clipped_change=np.column_stack([-CLIPPED, 0 * T]), **kw
    )
    assert away["a"]["parts"]["clipping"]["pct"] == 0.0
    # Twice the error along it: half of it would have been played, so it
    # explains the error along it once (a = 0.5 of 2x).
    twice = error_budget(
        target, response, ("a", "b"), clipped_change=np.column_stack([2 * CLIPPED, 0 * T]), **kw
    )
    ms = (twice["a"]["parts"]["clipping"]["pct"] / 100) ** 2 * 0.5
    assert ms == pytest.approx(_ms(CLIPPED), rel=0.02)
    # Without a second play the floor is not measured and not guessed.
    none = error_budget(target, response, ("a", "b"), **kw)
    assert none["a"]["parts"]["repeatability"]["pct"] == 0.0
    assert not none["a"]["repeat_measured"] and "repeat_full_pct" not in none["a"]
    assert "repeatability not measured" in budget_message(none, BAND)[0]


def test_a_floor_larger_than_the_error_takes_all_of_the_band_and_no_more():
    target, response, _ = _case()
    repeat = response + 0.5 * np.random.default_rng(3).standard_normal((N, 2))
    b = error_budget(target, response, ("a", "b"), fs_hz=FS, error_band_hz=BAND, repeat=repeat)
    p = b["a"]["parts"]
    assert p["repeatability"]["pct"] == pytest.approx(b["a"]["rms_error_pct"], rel=1e-9)
    assert p["rest"]["pct"] == p["liftoff"]["pct"] == p["clipping"]["pct"] == 0.0
