"""The simulated posts: the platen between load cell and tyre (the load cell
reads the tyre force plus the platen's inertia, the truth available as a
channel of its own), accelerometers on the posts, and the closed-loop
bandwidth over a 15-40 Hz, 1-5 ms range of post bandwidths and lags."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.actuator import closed_loop_response
from drivers.sim.plant import SimulatedRig
from drivers.sim.sensors import Quantity, resolve_quantities
from drivers.sim.settings import ActuatorSettings, parse_settings
from rigctl.config import ChannelConfig, load_rig_config
from rigctl.errors import ConfigError

QUIET = {"noise": False, "default_bits": 0}


@pytest.fixture
def rig():
    """The default rig with true tyre-force channels and post accelerometers."""
    r = load_rig_config(env={})
    extra = [
        *(
            ChannelConfig(name=f"{a}_tyre", unit="N", kind="load", range=(-5e5, 5e5))
            for a in ("middle", "rear")
        ),
        *(
            ChannelConfig(name=f"{a}_post_accel", unit="m/s^2", kind="accel", range=(-500.0, 500.0))
            for a in ("middle", "rear")
        ),
    ]
    return r.model_copy(update={"channels": [*r.channels, *extra]})


TRUTH = {
    "middle_tyre": {"measures": "tyre_force", "noise_std": 0.0, "bits": 0},
    "rear_tyre": {"measures": "tyre_force", "noise_std": 0.0, "bits": 0},
}


def col(rig, name: str) -> int:
    return [c.name for c in rig.channels].index(name)


def run(plant: SimulatedRig, setpoints: np.ndarray) -> np.ndarray:
    values = np.empty((setpoints.shape[0], plant.n_channels))
    plant.run_block(np.asarray(setpoints, dtype=float), True, values, np.empty(setpoints.shape[0]))
    return values


def lock_in(x: np.ndarray, f_hz: float, fs: float) -> complex:
    t = np.arange(x.shape[0]) / fs
    return complex(2.0 * np.mean((x - x.mean()) * np.exp(-2j * np.pi * f_hz * t)))


def random_drive(n: int, fs: float, rms: float, band=(0.5, 30.0), seed=4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    spec = np.fft.rfft(rng.standard_normal((n, 2)), axis=0)
    f = np.fft.rfftfreq(n, 1 / fs)
    spec[(f < band[0]) | (f > band[1])] = 0.0
    x = np.fft.irfft(spec, n, axis=0)
    return rms * x / x.std(axis=0)


# ------------------------------------------------------------------------ platen


def test_channels_resolve_to_post_and_tyre_quantities(rig):
    q = dict(
        zip(
            [c.name for c in rig.channels],
            resolve_quantities(rig, parse_settings({"sensors": TRUTH})),
            strict=True,
        )
    )
    assert q["middle_post_accel"] == Quantity("post_accel", 0)
    assert q["rear_post_accel"] == Quantity("post_accel", 1)
    assert q["middle_accel"] == Quantity("accel", 0)  # still the axle's
    assert q["middle_tyre"] == Quantity("tyre_force", 0)
    assert q["rear_load"] == Quantity("load", 1)
    # without the settings a load channel that is no actuator's reads nothing
    assert resolve_quantities(rig)[col(rig, "rear_tyre")] == Quantity("none")
    # measures names the quantity whatever the name says
    told = parse_settings(
        {
            "sensors": {
                "middle_accel": {"measures": "post_accel"},
                "middle_post_accel": {"measures": "axle_accel"},
            }
        }
    )
    swapped = resolve_quantities(rig, told)
    assert swapped[col(rig, "middle_accel")] == Quantity("post_accel", 0)
    assert swapped[col(rig, "middle_post_accel")] == Quantity("accel", 0)


def test_measures_on_an_actuator_channel_is_refused(rig):
    with pytest.raises(
        ConfigError,
        match=r"middle_load is an actuator's position or force "
        r"channel",
    ):
        SimulatedRig(rig, {"sensors": {"middle_load": {"measures": "tyre_force"}}})


@pytest.mark.parametrize("platen", [100.0, (60.0, 180.0)])
def test_load_cell_is_tyre_force_plus_platen_inertia(rig, platen):
    """Everywhere, lift-off included: load cell = tyre force + platen mass x the
    post accelerometer (what a correction for the platen's inertia inverts), and the tyre
    never pulls while the load cell can read below zero (the platen decelerating
    with the wheel in the air)."""
    fs = rig.sample_rate_hz
    n = int(3 * fs)
    t = np.arange(n) / fs
    sp = np.zeros((n, 2))
    sp[:, 0] = 0.012 * np.sin(2 * np.pi * 12.0 * t) * np.minimum(t / 0.5, 1)
    sp[:, 1] = random_drive(n, fs, 0.003)[:, 1]
    plant = SimulatedRig(rig, {**QUIET, "sensors": TRUTH, "actuator": {"platen_mass_kg": platen}})
    values = run(plant, sp)
    masses = np.broadcast_to(np.asarray(platen, dtype=float), (2,))
    for j, axle in enumerate(("middle", "rear")):
        load = values[:, col(rig, f"{axle}_load")]
        tyre = values[:, col(rig, f"{axle}_tyre")]
        accel = values[:, col(rig, f"{axle}_post_accel")]
        np.testing.assert_allclose(load, tyre + masses[j] * accel, rtol=1e-10, atol=1e-6)
        assert np.abs(masses[j] * accel).max() > 1e3  # the inertia is not negligible here
        assert tyre.min() > -1e-6
    assert values[:, col(rig, "middle_load")].min() < -100.0


def test_no_platen_reads_the_tyre(rig):
    fs = rig.sample_rate_hz
    sp = random_drive(int(2 * fs), fs, 0.004)
    values = run(
        SimulatedRig(rig, {**QUIET, "sensors": TRUTH, "actuator": {"platen_mass_kg": 0.0}}), sp
    )
    for axle in ("middle", "rear"):
        np.testing.assert_array_equal(
            values[:, col(rig, f"{axle}_load")], values[:, col(rig, f"{axle}_tyre")]
        )


def test_post_accelerometer_measures_the_posts_motion(rig):
    """The post accelerometer reads the post's mean acceleration over each
    sample: against the post position's spectrum, s*(1 - exp(-s/fs))*fs."""
    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig, {**QUIET, "nonlinear": False})
    freqs = (2.0, 8.0, 21.0)
    n0, n = int(2 * fs), int(4 * fs)
    t = np.arange(n0 + n) / fs
    sp = np.zeros((t.size, 2))
    for i, f in enumerate(freqs):
        sp[:, 1] += 3e-4 * np.sin(2 * np.pi * f * t + i)
    values = run(plant, sp)[n0:]
    pos, acc = values[:, col(rig, "rear_actuator")], values[:, col(rig, "rear_post_accel")]
    for f in freqs:
        s = 2j * np.pi * f
        want = s * (1 - np.exp(-s / fs)) * fs
        got = lock_in(acc, f, fs) / lock_in(pos, f, fs)
        assert abs(got - want) < 2e-3 * abs(want), f
    assert np.abs(values[:, col(rig, "middle_post_accel")]).max() < 1e-9  # that post held


def test_platen_correction_recovers_the_tyre_force_under_noise(rig):
    """With the default sensor noise, load cell minus platen mass times the
    post accelerometer is the tyre force to within the load cell's noise,
    where the uncorrected load cell is off by kN at 20-30 Hz."""
    fs = rig.sample_rate_hz
    sp = random_drive(int(4 * fs), fs, 0.001, band=(20.0, 30.0))
    plant = SimulatedRig(rig, {"sensors": TRUTH})
    values = run(plant, sp)[int(0.5 * fs) :]
    mass = plant.settings.actuator.platen_masses_kg[0]
    tyre = values[:, col(rig, "middle_tyre")]
    load = values[:, col(rig, "middle_load")]
    corrected = load - mass * values[:, col(rig, "middle_post_accel")]
    raw_error = np.sqrt(np.mean((load - tyre) ** 2))
    error = np.sqrt(np.mean((corrected - tyre) ** 2))
    assert raw_error > 1500.0
    assert error < 80.0  # the 50 N cell noise, 5 N of accelerometer noise, quantisation


def test_platen_settings_validated():
    assert ActuatorSettings(platen_mass_kg=(50.0, 200.0)).platen_masses_kg == (50.0, 200.0)
    assert ActuatorSettings().platen_masses_kg == (100.0, 100.0)
    with pytest.raises(
        ConfigError,
        match=r"actuator.platen_mass_kg.*platen mass must lie in "
        r"\[0, 2000\] kg",
    ):
        parse_settings({"actuator": {"platen_mass_kg": -5.0}})
    with pytest.raises(ConfigError, match=r"got 5000"):
        parse_settings({"actuator": {"platen_mass_kg": [100.0, 5000.0]}})


# ---------------------------------------------------------------------- bandwidth


def gain_db(plant: SimulatedRig, rig, f: float) -> tuple[float, complex]:
    """Measured post position / command at ``f`` (1 mm sine): dB and the ratio."""
    fs = rig.sample_rate_hz
    n0, n = int(1 * fs), int(2 * fs)
    t = np.arange(n0 + n) / fs
    sp = np.zeros((t.size, 2))
    sp[:, 0] = 1e-3 * np.sin(2 * np.pi * f * t)
    pos = run(plant, sp)[n0:, col(rig, "middle_actuator")]
    ratio = lock_in(pos, f, fs) / lock_in(sp[n0:, 0], f, fs)
    return 20 * math.log10(abs(ratio)), ratio


@pytest.mark.parametrize(
    ("bandwidth_hz", "delay_s", "fs"),
    [
        (15.0, 0.001, 1000.0),
        (15.0, 0.005, 1000.0),
        (40.0, 0.001, 1000.0),
        (40.0, 0.005, 1000.0),
        (40.0, 0.005, 256.0),
        (40.0, 0.003, 2048.0),
    ],
)
def test_closed_loop_bandwidth_and_delay_over_the_range(rig, bandwidth_hz, delay_s, fs):
    """The loaded, nonlinear post: -3 dB at the set bandwidth (0.15 dB: the
    load-flow factor under the wheel and platen forces of a 1 mm motion) once
    the hold of the sampled command is accounted for (sinc(f/fs): 0.35 dB at
    40 Hz of a 256 Hz loop), and the phase at a third of it that of the
    designed loop with its delay and the half-sample hold (2 degrees)."""
    r = rig.model_copy(update={"sample_rate_hz": fs})
    act = {"bandwidth_hz": bandwidth_hz, "delay_s": delay_s}
    plant = SimulatedRig(r, {"actuator": act})
    db, _ = gain_db(plant, r, bandwidth_hz)
    hold_db = 20 * math.log10(np.sinc(bandwidth_hz / fs))
    assert db - hold_db == pytest.approx(-3.0, abs=0.15)
    f = bandwidth_hz / 3
    _, ratio = gain_db(plant, r, f)
    # the delay is whole integration steps
    steps = round(delay_s / plant.step_s) * plant.step_s
    want = closed_loop_response(ActuatorSettings(**{**act, "delay_s": steps}), [f])[0]
    want *= np.sinc(f / fs) * np.exp(-1j * np.pi * f / fs)  # the command held over a sample
    assert math.degrees(abs(np.angle(ratio / want))) < 2.0
    assert abs(ratio) == pytest.approx(abs(want), rel=0.03)


def test_bandwidth_range_is_representable():
    for bw in (15.0, 40.0):
        for delay in (0.001, 0.005):
            parse_settings({"actuator": {"bandwidth_hz": bw, "delay_s": delay}})
    with pytest.raises(ConfigError, match=r"bandwidth_hz \(40.0\) must be below 0.8 x valve_hz"):
        parse_settings({"actuator": {"bandwidth_hz": 40.0, "valve_hz": 45.0}})
