"""The simulated rig's named variants (drivers/sim/variants.py): the covering
sample, the settings each case makes, and every level played once through
``play`` in virtual time: stable, no trip at rest, and the posts follow a
small drive as their designed closed loop predicts."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from drivers.sim import SimDriver
from drivers.sim.actuator import closed_loop_response
from drivers.sim.plant import SimulatedRig
from drivers.sim.settings import parse_settings
from drivers.sim.variants import (
    DIMENSIONS,
    SENSOR_OFFSETS,
    Case,
    default_case,
    level_cases,
    sample_cases,
)
from rigctl.config import load_rig_config
from rigctl.runtime.play import play_drive
from rigctl.signals import TimeHistory

RIG = load_rig_config(env={})
FS = RIG.sample_rate_hz
DRIVE_HZ = 1.0
DRIVE_M = 0.005


@pytest.fixture
def rig():
    return load_rig_config(env={})


def lock_in(x: np.ndarray, f_hz: float, fs: float) -> complex:
    t = np.arange(x.shape[0]) / fs
    return complex(2.0 * np.mean((x - x.mean()) * np.exp(-2j * np.pi * f_hz * t)))


# ------------------------------------------------------------------------ sampler


@pytest.mark.parametrize("n", [9, 12, 25])
def test_sample_covers_every_level_evenly(n):
    cases = sample_cases(n, seed=3)
    assert len(cases) == n
    for dim, levels in DIMENSIONS.items():
        counts = Counter(c.level(dim).name for c in cases)
        assert set(counts) == {lv.name for lv in levels}, dim
        assert max(counts.values()) - min(counts.values()) <= 1, dim


def test_sample_is_stable_and_seeded():
    assert sample_cases(12, seed=0) == sample_cases(12, seed=0)
    assert sample_cases(12, seed=0) != sample_cases(12, seed=1)
    # A matrix's results are compared across runs and machines: this list must
    # not change silently (random.Random.random's sequence is guaranteed).
    assert sample_cases(9, seed=0)[0].name == PINNED_FIRST_CASE


#: Recorded from the first run of the sampler (a regression pin, not a derivation).
PINNED_FIRST_CASE = (
    "spring=cubic,actuator=30Hz-5ms,friction=0N,damper=ratio1,sensors=noise1-offsets,vehicle=+15%"
)


def test_sample_needs_enough_cases():
    with pytest.raises(ValueError, match="8 cases cannot cover the 9 levels"):
        sample_cases(8)


def test_level_cases_take_each_level_once():
    cases = level_cases()
    assert len(cases) == sum(len(v) for v in DIMENSIONS.values())
    base = dict(default_case().levels)
    for dim, levels in DIMENSIONS.items():
        mine = [
            c
            for c in cases
            if c.level(dim).name != base[dim] or all(c.level(d).name == base[d] for d in DIMENSIONS)
        ]
        assert {c.level(dim).name for c in mine} == {lv.name for lv in levels}


def test_case_refuses_unknown_levels():
    with pytest.raises(ValueError, match="spring has no level 'leaf'"):
        Case(tuple((d, "leaf" if d == "spring" else lv[0].name) for d, lv in DIMENSIONS.items()))
    with pytest.raises(ValueError, match="a case needs one level of each"):
        Case((("spring", "cubic"),))


def test_case_settings(rig):
    levels = dict(default_case().levels)
    levels.update(spring="air", actuator="40Hz-5ms", sensors="noise3-offsets", vehicle="-30%")
    case = Case(tuple(levels.items()))
    s = case.settings(rig)
    assert s["suspension"]["spring_law"] == "air"
    assert s["actuator"] == {"bandwidth_hz": 40.0, "delay_s": 0.005}
    assert s["noise"] == 3.0
    assert s["vehicle"] == {"stiffness_scale": 0.7, "inertia_ratio_scale": 0.7}
    # an offset on every channel of a kind that has one, alternating in sign
    for kind, size in SENSOR_OFFSETS.items():
        offsets = [s["sensors"][c.name]["offset"] for c in rig.channels if c.kind == kind]
        assert offsets == [size * (-1) ** i for i in range(len(offsets))]
    parsed = parse_settings(s)
    assert parsed.sensors["middle_load"].offset == 500.0
    # merged onto the rig's own settings
    base = rig.model_validate(
        {**rig.model_dump(), "driver": {"name": "sim", "settings": {"seed": 7}}}
    )
    assert case.rig(base).driver.settings["seed"] == 7
    assert case.rig(base).driver.settings["actuator"]["delay_s"] == 0.005


# ----------------------------------------------------------------- played once


def _play(case: Case):
    """Rest, then a small drive, on the case's rig; returns the results and the plant."""
    r = case.rig(RIG)
    t = np.arange(int(2 * FS)) / FS
    x = DRIVE_M * np.sin(2 * np.pi * DRIVE_HZ * t)
    rest = TimeHistory(FS, ["middle_drive", "rear_drive"], np.zeros((int(1 * FS), 2)))
    drive = TimeHistory(FS, ["middle_drive", "rear_drive"], np.c_[x, -x])
    with SimDriver(r) as d:
        at_rest = play_drive(r, rest, driver=d, clock="virtual", handle_signals=False)
        moved = play_drive(r, drive, driver=d, clock="virtual", handle_signals=False)
        plant = d.plant
    return at_rest, moved, x, plant


def _check(case: Case) -> None:
    at_rest, moved, x, plant = _play(case)
    assert not at_rest.tripped, at_rest.trip
    assert not moved.tripped, moved.trip
    still = at_rest.response.select(["front_lvdt", "middle_lvdt", "rear_lvdt"]).samples
    offsets = plant.sensors.offset[:3]
    assert np.abs(still - offsets).max() < 1e-3  # at rest: noise (x3) and offsets only
    resp = moved.response
    act = plant.settings.actuator
    want = closed_loop_response(act, [DRIVE_HZ])[0]
    for j, name in enumerate(("middle_actuator", "rear_actuator")):
        pos = resp.select([name]).samples[:, 0]
        cmd = x if j == 0 else -x
        got = lock_in(pos, DRIVE_HZ, FS) / lock_in(cmd, DRIVE_HZ, FS)
        assert abs(got - want) < 0.02 * abs(want), (name, got, want)
        fit = (
            got
            * lock_in(cmd, DRIVE_HZ, FS)
            * np.exp(2j * np.pi * DRIVE_HZ * np.arange(pos.size) / FS)
        ).real
        rest = pos - pos.mean() - fit
        assert np.sqrt(np.mean(rest**2)) < 0.02 * DRIVE_M  # follows: nothing else in it
    lvdt = resp.select(["front_lvdt", "middle_lvdt", "rear_lvdt"]).samples
    assert np.all(np.isfinite(lvdt))
    assert 2e-4 < np.abs(lvdt - lvdt.mean(axis=0)).max() < 0.02  # the trailer moved, mildly


@pytest.mark.parametrize(
    "case",
    level_cases(),
    ids=lambda c: (
        "-".join(f"{d}={n}" for d, n in c.levels if n != dict(default_case().levels)[d])
        or "default"
    ),
)
def test_every_level_plays(case):
    _check(case)


@pytest.mark.parametrize("case", sample_cases(9, seed=0), ids=lambda c: c.name)
def test_sampled_cases_play(case):
    _check(case)


def test_every_level_builds_its_plant(rig):
    """And the levels reach the plant: the truth's stiffness, the delay in
    steps, the noise and the offsets of the sensors."""
    base = SimulatedRig(rig, default_case().settings(rig))
    for case in level_cases():
        plant = SimulatedRig(rig, case.settings(rig))
        s = plant.settings
        np.testing.assert_allclose(
            plant.trailer.spring_n_m / base.trailer.spring_n_m,
            s.vehicle.stiffness_scales,
            rtol=1e-12,
        )
        assert plant.delay_steps == round(s.actuator.delay_s * FS)
        np.testing.assert_allclose(plant.sensors.noise_std, s.noise_scale * base.sensors.noise_std)
        assert np.any(plant.sensors.offset != 0) == case.level("sensors").offsets
