"""The bounce test: its drive, and on the simulator against the sim's own
linearised suspension mode (the eigenvalues of its linear model)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from drivers.sim.plant import SimulatedRig
from rigctl.assess.bounce import run_bounce_test
from rigctl.assess.bouncedrive import bounce_drive, minimum_time_move
from rigctl.cli import main
from rigctl.config import RigConfig
from rigctl.runtime.play import preflight
from rigctl.runtime.preflight import limit_violation

pytestmark = pytest.mark.timeout(600)


def _rig(sim: dict | None = None, **actuator) -> RigConfig:
    acts = [
        {
            "name": a,
            "drive_channel": f"{a}_drive",
            "position_channel": f"{a}_actuator",
            "force_channel": f"{a}_load",
            "platen_mass_kg": 100.0,
            **actuator,
        }
        for a in ("middle", "rear")
    ]
    return RigConfig.model_validate(
        {"monitoring": {"enabled": False}, "actuators": acts, "driver": {"settings": sim or {}}}
    )


@pytest.mark.parametrize(
    ("v", "a", "d"), [(1.0, 60.0, 0.08), (0.5, 20.0, 0.08), (1.0, 60.0, 0.01), (2.0, 200.0, 0.05)]
)
def test_the_drop_is_the_minimum_time_move_within_the_limits(v, a, d):
    fs = 1000.0
    x = minimum_time_move(-d, v, a, fs)
    assert x[0] == x[1] == 0.0 and x[-1] == x[-2] == pytest.approx(-d, abs=1e-15)
    vel, acc = np.diff(x) * fs, np.diff(x, 2) * fs**2
    assert np.abs(vel).max() <= v * (1 + 1e-9) and np.abs(acc).max() <= a * (1 + 1e-9)
    # the continuous minimum time: accelerate, coast at v if there is room, decelerate
    t_min = v / a + d / v if d >= v * v / a else 2 * math.sqrt(d / a)
    assert (x.size - 3) / fs == pytest.approx(t_min, abs=3 / fs)


@pytest.mark.parametrize(("stroke", "drop"), [(0.1, 0.08), (0.03, 0.0588)])
def test_the_bounce_drive_starts_and_ends_at_rest_within_the_stroke(stroke, drop):
    rig = _rig(stroke_m=stroke)
    bd = bounce_drive(rig, repeats=3, settle_s=5.0)
    preflight(rig, bd.drive)  # refuses a drive that does not start and end at rest
    sp = bd.drive.samples
    for j, act in enumerate(rig.actuators):
        assert limit_violation(sp[:, j], act, 1000.0) is None
    assert bd.drop_m == pytest.approx(drop)
    assert len(bd.release_rows) == 3
    for r0, r1, e in zip(bd.release_rows, bd.rest_rows, bd.end_rows, strict=True):
        np.testing.assert_allclose(sp[r0] - sp[r1], bd.drop_m, rtol=1e-12)
        assert np.ptp(sp[r1:e], axis=0).max() == 0.0  # the posts stand still for the decay
        assert (e - r1) / 1000.0 == pytest.approx(5.0)


def _body_mode(rig: RigConfig) -> tuple[float, float]:
    """The sim's lowest body mode (damped frequency Hz, damping ratio) of its linear model."""
    ev = np.linalg.eigvals(SimulatedRig(rig).a_cont)
    lam = min((e for e in ev if 0 < e.imag / (2 * np.pi) < 4.0), key=lambda e: e.imag)
    return lam.imag / (2 * np.pi), -lam.real / abs(lam)


LINEAR = [
    {"nonlinear": False},
    {"suspension": {"spring_law": "linear", "rebound_ratio": 1.0}},
    {"nonlinear": False, "suspension": {"damping_scale": 5.0}},
    {"nonlinear": False, "vehicle": {"mass_scale": 0.7, "stiffness_scale": 1.2}},
]


@pytest.mark.parametrize("sim", LINEAR, ids=["linear", "linear-springs", "damped", "light"])
def test_bounce_on_linear_springs_matches_the_linearised_mode(sim):
    rig = _rig(sim)
    fd, zeta = _body_mode(rig)
    res = run_bounce_test(rig, repeats=2, settle_s=12.0, play_options={"handle_signals": False})
    d = res.to_dict()
    assert not d["tripped"]
    for axle in ("middle", "rear"):
        s = d["axles"][axle]
        for f, z in (
            (s["frequency_hz"], s["damping_ratio"]),
            (s["fit"]["frequency_hz"], s["fit"]["damping_ratio"]),
        ):
            assert f == pytest.approx(fd, rel=0.02)
            assert z == pytest.approx(zeta, rel=0.10)
        assert len(s["repeats"]) == 2 and s["frequency_hz_std"] < 0.005 * fd
        assert s["pass"]["frequency"] is bool(fd <= 2.0)
        assert s["pass"]["damping"] is bool(s["damping_annex"] > 0.2)
    ls = d["load_sharing"]
    assert sum(ls["lsc"].values()) == pytest.approx(2.0)


def test_the_nonlinear_default_sim_bounces_faster_than_its_linearisation():
    # the cubic springs stiffen with the deflection: a few tens of mm of
    # bounce raise the frequency by about 1-2 % (docs/road-friendliness.md)
    rig = _rig()
    fd, zeta = _body_mode(rig)
    d = run_bounce_test(rig, repeats=1, play_options={"handle_signals": False}).to_dict()
    for s in d["axles"].values():
        assert 1.0 < s["frequency_hz"] / fd < 1.03
        assert s["damping_ratio"] == pytest.approx(zeta, rel=0.1)


def test_friction_shows_as_a_constant_loss_per_cycle():
    fr = {}
    for friction in (0.0, 1500.0):
        rig = _rig(
            {"suspension": {"spring_law": "linear", "rebound_ratio": 1.0, "friction_n": friction}}
        )
        d = run_bounce_test(rig, repeats=1, play_options={"handle_signals": False}).to_dict()
        fr[friction] = [s["friction_fraction"] for s in d["axles"].values()]
    assert max(fr[0.0]) < 0.05
    assert min(fr[1500.0]) > 0.1


def test_cli_damped_and_dampers_disabled_runs(tmp_path, capsys):
    damped = tmp_path / "damped.toml"
    damped.write_text(
        "[monitoring]\nenabled = false\n[driver.settings]\nnonlinear = false\n"
        "[driver.settings.suspension]\ndamping_scale = 5.0\n"
    )
    off = tmp_path / "off.toml"
    off.write_text(
        "[monitoring]\nenabled = false\n[driver.settings]\nnonlinear = false\n"
        "[driver.settings.suspension]\ndamping_scale = 0.0\n"
    )
    out = tmp_path / "bounce.html"
    assert (
        main(
            ["test", "bounce", "--config", str(damped), "--repeats", "2", "--json", "-o", str(out)]
        )
        == 0
    )
    base = json.loads(capsys.readouterr().out)
    assert base["pass"] and all(s["pass"]["damping"] for s in base["axles"].values())
    for s in base["axles"].values():
        assert set(s) >= {"frequency_hz", "damping_ratio", "damping_annex", "repeats", "pass"}
        assert s["damping_annex"] > s["damping_ratio"]  # the formula reads high
    assert out.read_text().count("data:image/png;base64,") == 2
    (tmp_path / "base.json").write_text(json.dumps(base))
    rc = main(
        [
            "test",
            "bounce",
            "--config",
            str(off),
            "--repeats",
            "1",
            "--dampers-disabled",
            "--baseline",
            str(tmp_path / "base.json"),
            "--json",
        ]
    )
    res = json.loads(capsys.readouterr().out)
    assert res["dampers_disabled"]
    for axle, s in res["axles"].items():
        assert s["pass"]["damping"] is None
        assert s["dampers_disabled_ratio"] == pytest.approx(
            s["damping_annex"] / base["axles"][axle]["damping_annex"]
        )
        assert s["pass"]["dampers_disabled_ratio"] is True
    assert rc == (0 if res["pass"] else 1)


def test_cli_bad_input_exits_2(tmp_path, capsys):
    stiff = tmp_path / "overdamped.toml"
    stiff.write_text(
        "[monitoring]\nenabled = false\n[driver.settings]\nnonlinear = false\n"
        "[driver.settings.suspension]\ndamping_scale = 10.0\n"
    )
    assert main(["test", "bounce", "--config", str(stiff), "--repeats", "1"]) == 2
    assert "too short" in capsys.readouterr().err
    assert main(["test", "bounce", "--channels", "middle=middle_load"]) == 2
    assert "of kind 'lvdt'" in capsys.readouterr().err
    assert (
        main(["test", "bounce", "--dampers-disabled", "--baseline", str(tmp_path / "none.json")])
        == 2
    )
    assert "no such file" in capsys.readouterr().err
    assert main(["test", "bounce", "--dampers-disabled", "--baseline", str(stiff)]) == 2
    assert "not a `rigctl test bounce --json` result" in capsys.readouterr().err
    base = tmp_path / "base.json"
    base.write_text(
        json.dumps({"dampers_disabled": False, "axles": {"middle": {"damping_annex": 0.25}}})
    )
    assert main(["test", "bounce", "--baseline", str(base)]) == 2
    assert "--dampers-disabled" in capsys.readouterr().err
    assert main(["test", "bounce", "--repeats", "0"]) == 2
    assert "repeats" in capsys.readouterr().err


@pytest.mark.parametrize(("at_s", "analysed"), [(3.0, 0), (24.0, 1)])
def test_a_trip_fails_the_test_with_what_was_recorded(tmp_path, capsys, at_s, analysed):
    cfg = tmp_path / "fault.toml"
    cfg.write_text(
        "[monitoring]\nenabled = false\n[driver.settings]\nnonlinear = false\n"
        f'[[driver.settings.faults]]\nkind = "runaway"\nchannel = "rear"\n'
        f"at_s = {at_s}\n"
    )
    rc = main(["test", "bounce", "--config", str(cfg), "--repeats", "2", "--json"])
    assert rc == 1  # the rig's failure, not bad input
    out = capsys.readouterr()
    if analysed == 0:
        assert "before the first decay was recorded" in out.err and "runaway" not in out.out
    else:
        res = json.loads(out.out)
        assert res["tripped"] and not res["pass"]
        assert all(len(s["repeats"]) == 1 for s in res["axles"].values())
        assert any("1 of 2 drops" in n for n in res["notes"])
