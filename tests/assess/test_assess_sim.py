"""Wheel forces on the simulated rig, where the true tyre force is known
(sensors that measure it, ``measures = "tyre_force"``)."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.assess import assess_wheel_forces, wheel_forces
from rigctl.config import RigConfig
from rigctl.io.mcap import read_time_history
from rigctl.runtime.play import play_drive
from tests.iteration_support import make_short_target

pytestmark = pytest.mark.timeout(300)


def _channels(extra: list[dict] = ()) -> list[dict]:
    chans = [
        {"name": "middle_lvdt", "unit": "m", "kind": "lvdt", "range": [-0.2, 0.2]},
        {"name": "rear_lvdt", "unit": "m", "kind": "lvdt", "range": [-0.2, 0.2]},
        {"name": "middle_load", "unit": "N", "kind": "load", "range": [-5e5, 5e5]},
        {"name": "rear_load", "unit": "N", "kind": "load", "range": [-5e5, 5e5]},
        {"name": "middle_actuator", "unit": "m", "kind": "actuator", "range": [-0.15, 0.15]},
        {"name": "rear_actuator", "unit": "m", "kind": "actuator", "range": [-0.15, 0.15]},
        {"name": "middle_tyre", "unit": "N", "kind": "other", "range": [-5e5, 5e5]},
        {"name": "rear_tyre", "unit": "N", "kind": "other", "range": [-5e5, 5e5]},
    ]
    return chans + list(extra)


def _rig(
    *,
    config_platen: float = 100.0,
    sim: dict | None = None,
    accel: bool = False,
) -> RigConfig:
    # the truth channels: 1 N of noise and no ADC steps, so the stuck-sensor check is quiet
    sensors = {
        n: {"measures": "tyre_force", "noise_std": 1.0, "bits": 0}
        for n in ("middle_tyre", "rear_tyre")
    }
    extra = []
    if accel:
        extra = [
            {"name": f"{a}_post_accel", "unit": "m/s^2", "kind": "accel", "range": [-500.0, 500.0]}
            for a in ("middle", "rear")
        ]
        sensors.update({f"{a}_post_accel": {"measures": "post_accel"} for a in ("middle", "rear")})
    acts = [
        {
            "name": a,
            "drive_channel": f"{a}_drive",
            "position_channel": f"{a}_actuator",
            "force_channel": f"{a}_load",
            "platen_mass_kg": config_platen,
            **({"accel_channel": f"{a}_post_accel"} if accel else {}),
        }
        for a in ("middle", "rear")
    ]
    settings = {"sensors": sensors, **(sim or {})}
    return RigConfig.model_validate(
        {
            "channels": _channels(extra),
            "actuators": acts,
            "monitoring": {"enabled": False},
            "driver": {"name": "sim", "settings": settings},
        }
    )


@pytest.fixture(scope="module")
def road_drives(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("roads")
    return {
        seed: read_time_history(make_short_target(tmp / f"r{seed}.mcap", seed=seed), "/drive")
        for seed in (2, 5)
    }


def _play(rig: RigConfig, drive):
    r = play_drive(rig, drive, handle_signals=False)
    assert not r.tripped
    static = dict(zip([a.name for a in rig.actuators], r.static_load_n, strict=True))
    return r.response, static


@pytest.mark.parametrize("accel", [False, True], ids=["from-position", "accelerometer"])
@pytest.mark.parametrize("platen", [60.0, 150.0])
def test_platen_correction_recovers_the_true_tyre_force(road_drives, accel, platen):
    rig = _rig(config_platen=platen, sim={"actuator": {"platen_mass_kg": platen}}, accel=accel)
    h, static = _play(rig, road_drives[2])
    wf = wheel_forces(h, rig, static_n=static)
    for j, a in enumerate(("middle", "rear")):
        truth = h[f"{a}_tyre"]
        raw_err = np.std(h[f"{a}_load"] - truth)
        err = np.std(wf.force_n[:, j] - truth)
        # the inertia error (about 7 N per kg of platen here) is gone down to
        # the load cell's own noise and, from position, the filter's corner
        assert raw_err > 5.0 * platen
        assert err < 0.15 * raw_err
        assert err < 80.0
        # the static load measured at rest: the true one within the cell's noise
        assert static[a] == pytest.approx(np.mean(truth[:100]), abs=400.0)
        dlc_true = np.std(truth - static[a]) / static[a]
        assert np.std(wf.dynamic_n[:, j]) / static[a] == pytest.approx(dlc_true, rel=2e-3)


def test_the_rig_configs_platen_is_used_not_the_sims(road_drives):
    # a rig file that says 0 kg gets no correction, whatever the sim carries
    rig = _rig(config_platen=0.0, sim={"actuator": {"platen_mass_kg": 120.0}})
    h, static = _play(rig, road_drives[2])
    wf = wheel_forces(h, rig, static_n=static)
    assert wf.accel_source == {"middle": "none", "rear": "none"}
    np.testing.assert_array_equal(wf.force_n[:, 0], h["middle_load"])
    assert np.std(wf.force_n[:, 0] - h["middle_tyre"]) > 600.0


@pytest.mark.parametrize("nonlinear", [True, False])
@pytest.mark.parametrize("seed", [2, 5])
def test_a_stiffer_less_damped_suspension_has_a_higher_dlc(road_drives, seed, nonlinear):
    drive = road_drives[seed]
    dlc = {}
    for name, sim in (
        ("nominal", {}),
        ("stiff", {"vehicle": {"stiffness_scale": 1.5}, "suspension": {"damping_scale": 0.5}}),
    ):
        rig = _rig(sim={"nonlinear": nonlinear, **sim})
        h, static = _play(rig, drive)
        a = assess_wheel_forces(wheel_forces(h, rig, static_n=static))
        dlc[name] = [(m.dlc, m.fourth_power) for m in a.axles]
    # measured: the DLC 1.75-1.96 times the nominal (docs/road-friendliness.md)
    for (d0, f0), (d1, f1) in zip(dlc["nominal"], dlc["stiff"], strict=True):
        assert d1 > 1.5 * d0
        assert f1 > f0 > 1.0
