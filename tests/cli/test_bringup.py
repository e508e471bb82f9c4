"""``rigctl check``, ``zero``, ``jog`` and ``home`` on the simulated rig,
with sign-flipped and mis-scaled channels (the sim's per-sensor ``gain``)."""

from __future__ import annotations

import json

import pytest

from rigctl.cli import main
from rigctl.config import RigConfig, load_rig_config
from rigctl.runtime.zeroing import RestReading


@pytest.fixture(autouse=True)
def _private_lock_dir(monkeypatch, tmp_path):
    # the rig lock of the default sim rig may be held by another test process
    monkeypatch.delenv("RIGCTL_CONFIG", raising=False)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path / "run"))


def _write(tmp_path, sensors=None) -> str:
    lines = [
        'name = "bringup-sim"',
        "",
        "[driver]",
        'name = "sim"',
        "",
        "[driver.settings]",
        "seed = 3",
    ]
    for ch, values in (sensors or {}).items():
        lines += ["", f"[driver.settings.sensors.{ch}]"]
        lines += [f"{k} = {v!r}" for k, v in values.items()]
    p = tmp_path / "rig.toml"
    p.write_text("\n".join(lines) + "\n")
    return str(p)


def _check(tmp_path, capsys, sensors=None, *extra):
    code = main(["check", "--json", "--config", _write(tmp_path, sensors), *extra])
    out = capsys.readouterr()
    return code, json.loads(out.out), out


def _failed(res):
    return {
        (f["channel"], f["what"]) for a in res["actuators"] for f in a["findings"] if not f["ok"]
    }


@pytest.mark.parametrize(
    "seed_sensors",
    [
        None,
        {"middle_actuator": {"noise_std": 1e-4}},
        {"rear_load": {"noise_std": 200.0, "offset": 500.0}},
    ],
)
def test_check_passes_on_a_correct_rig(tmp_path, capsys, seed_sensors):
    code, res, out = _check(tmp_path, capsys, seed_sensors)
    assert code == 0, out
    assert res["ok"] and not _failed(res)
    rig = load_rig_config(_write(tmp_path, seed_sensors))
    for a, act in zip(res["actuators"], rig.actuators, strict=True):
        assert a["step_m"] == pytest.approx(0.05 * act.stroke_m)
        pos = next(f for f in a["findings"] if f["what"] == "position")
        assert pos["measured"] == pytest.approx(1.0, abs=0.02)
        lat = next(f for f in a["findings"] if f["what"] == "latency")
        # the sim: a 2 ms transport delay and a 30 Hz closed loop, about 5 ms of lag
        assert 0.002 <= lat["measured"] <= 0.02


@pytest.mark.parametrize(
    ("sensors", "bad"),
    [
        ({"middle_actuator": {"gain": 2.0}}, ("middle_actuator", "position")),
        ({"rear_actuator": {"gain": 0.5}}, ("rear_actuator", "position")),
        ({"middle_lvdt": {"gain": -1.0}}, ("middle_lvdt", "lvdt")),
        ({"rear_lvdt": {"gain": -1.0}}, ("rear_lvdt", "lvdt")),
        ({"rear_lvdt": {"gain": 2.0}}, ("rear_lvdt", "lvdt")),
        ({"middle_load": {"gain": -1.0}}, ("middle_load", "load")),
    ],
)
def test_check_finds_a_flipped_or_mis_scaled_channel(tmp_path, capsys, sensors, bad):
    code, res, _ = _check(tmp_path, capsys, sensors)
    assert code == 1
    assert not res["ok"]
    assert _failed(res) == {bad}  # that channel, and only it


def test_check_a_flipped_position_trips_and_exits_1(tmp_path, capsys):
    # the post follows its command but its transducer reads the other way: the
    # supervisor's tracking check trips on the first step
    code, res, _ = _check(tmp_path, capsys, {"middle_actuator": {"gain": -1.0}})
    assert code == 1
    assert res["actuators"][0]["tripped"] and "tracking" in res["actuators"][0]["tripped"]
    assert len(res["actuators"]) == 1  # not stepped again


def test_check_without_vehicle_skips_load_and_lvdt(tmp_path, capsys):
    code, res, _ = _check(tmp_path, capsys, {"middle_lvdt": {"gain": -1.0}}, "--no-vehicle")
    assert code == 0
    assert {f["what"] for a in res["actuators"] for f in a["findings"]} == {
        "position",
        "latency",
        "still",
    }


def test_check_table_and_bad_step(tmp_path, capsys):
    cfg = _write(tmp_path, {"rear_lvdt": {"gain": -1.0}})
    assert main(["check", "--config", cfg]) == 1
    out = capsys.readouterr().out
    assert "rear_lvdt" in out and "MISMATCH" in out
    assert main(["check", "--config", cfg, "--step", "0.9"]) == 2
    assert "0.5" in capsys.readouterr().err


def test_zero_writes_a_reading_that_reads_back(tmp_path, capsys):
    offsets = {"middle_lvdt": 0.003, "rear_lvdt": -0.002}
    cfg = _write(tmp_path, {k: {"offset": v} for k, v in offsets.items()})
    out = tmp_path / "zero.json"
    assert main(["zero", "--config", cfg, "-o", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    reading = RestReading.from_dict(json.loads(out.read_text()))
    assert reading.to_dict() == printed
    got = reading.offsets()
    for name, v in offsets.items():
        # the static ride height reads 0 on the sim: the mean is the offset
        assert got[name] == pytest.approx(v, abs=2e-4)
    assert reading.channels["middle_load"].mean > 0  # the static wheel load stays in


def test_zero_refuses_a_dead_channel(tmp_path, capsys):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        'name = "bringup-sim"\n[driver]\nname = "sim"\n[[driver.settings.faults]]\n'
        'kind = "nan"\nchannel = "rear_lvdt"\nat_s = 0.0\n'
    )
    assert main(["zero", "--config", str(cfg)]) == 2
    assert "rear_lvdt" in capsys.readouterr().err


def test_jog_and_home(tmp_path, capsys):
    cfg = _write(tmp_path)
    stroke = RigConfig().actuators[0].stroke_m
    assert (
        main(["jog", "middle", str(0.2 * stroke), "--dwell", "0.2", "--config", cfg, "--json"]) == 0
    )
    res = json.loads(capsys.readouterr().out)
    assert not res["tripped"] and res["samples"] > 0
    assert main(["home", "--config", cfg]) == 0
    assert "at home" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["jog", "front", "0.01"], "front"),
        (["jog", "middle", "5.0"], "stroke"),
        (["jog", "middle", "nan"], "stroke"),
        (["jog", "middle", "0.01", "--dwell", "-1"], "dwell"),
    ],
)
def test_jog_bad_input_exits_2(tmp_path, capsys, argv, needle):
    assert main([*argv, "--config", _write(tmp_path)]) == 2
    assert needle in capsys.readouterr().err


def test_a_zero_sensor_gain_is_refused(tmp_path, capsys):
    assert main(["check", "--config", _write(tmp_path, {"rear_lvdt": {"gain": 0.0}})]) == 2
    assert "gain" in capsys.readouterr().err
