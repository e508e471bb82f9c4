"""Configuration files: the shipped TOML files, the default rig, error
messages, precedence (file < RIGCTL_* < CLI) and ``rigctl config``."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from rigctl.cli import main
from rigctl.config import RigConfig, VehicleConfig, load_rig_config, load_vehicle_config
from rigctl.errors import ConfigError


@pytest.fixture(scope="module")
def config_dir(repo_root: Path) -> Path:
    d = repo_root / "config"
    if not (d / "rig.toml").is_file():
        pytest.skip("config/ not found (installed package)")
    return d


# --------------------------------------------------------------------------- shipped files


def test_every_shipped_toml_parses(config_dir: Path) -> None:
    files = sorted(config_dir.rglob("*.toml"))
    assert len(files) >= 3
    for f in files:
        with f.open("rb") as fh:
            tomllib.load(fh)


def test_rig_toml_equals_the_defaults(config_dir: Path) -> None:
    cfg = load_rig_config(config_dir / "rig.toml", env={})
    assert cfg == RigConfig()
    assert cfg == load_rig_config(env={})


def test_vehicle_files_hold_the_papers_tables(config_dir: Path) -> None:
    modal = load_vehicle_config(config_dir / "vehicles" / "tanker-modal.toml")
    optimised = load_vehicle_config(config_dir / "vehicles" / "tanker-optimised.toml")
    for v in (modal, optimised):  # Table 1
        assert (v.mass_kg, v.wheelbase_m, v.alpha, v.beta, v.gamma) == (
            19535.0,
            5.06,
            0.58,
            0.173,
            0.42,
        )
    assert (modal.inertia_ratio, modal.stiffness_per_mass, modal.damping_lambda_s) == (
        0.182,
        (39.95, 39.09, 39.09),
        0.011,
    )  # Table 2
    assert (optimised.inertia_ratio, optimised.stiffness_per_mass, optimised.damping_lambda_s) == (
        0.140,
        (44.32, 43.37, 43.37),
        0.010,
    )  # Table 3
    assert optimised == VehicleConfig()  # the defaults are the optimised tanker
    assert modal.name == "tanker-modal"


def test_every_vehicle_file_loads(config_dir: Path) -> None:
    for f in sorted((config_dir / "vehicles").glob("*.toml")):
        assert load_vehicle_config(f).name == f.stem


# --------------------------------------------------------------------------- errors


def _write(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "pieces"),
    [
        ("sample_rate_hz = -5\n", ["sample_rate_hz", "greater than or equal to 100", "-5"]),
        ("sample_rat_hz = 500\n", ["sample_rat_hz", "Extra inputs are not permitted"]),
        ('[[channels]]\nname = "a"\nkind = "pressure"\n', ["channels.0.kind", "'pressure'"]),
        ("[safety]\ntracking_error_m = 0\n", ["safety.tracking_error_m", "greater than 0"]),
        ('[driver]\nname = ""\n', ["driver.name", "at least 1 character"]),
        ("[vehicle]\nalpha = 0.5\n", ["vehicle", "alpha + gamma must equal 1"]),
        (
            "[iteration.identify]\nband_hz = [40.0, 1.0]\n",
            ["iteration.identify.band_hz", "0 <= low < high", "[40.0, 1.0]"],
        ),
        ("[safety]\nmotion_filter_hz = 0\n", ["safety.motion_filter_hz", "greater than 0"]),
        (
            "[service]\nparent_timeout_s = 0\n",
            ["service.parent_timeout_s", "greater than or equal to 0.1", "0"],
        ),
        (
            "[safety]\nmotion_filter_hz = 300\n",
            ["safety.motion_filter_hz", "less than or equal to 200", "300"],
        ),
        (
            "sample_rate_hz = 200\n[safety]\nmotion_filter_hz = 120\n",
            [
                "safety.motion_filter_hz (120 Hz) must be below the Nyquist frequency",
                "sample_rate_hz (100 Hz)",
            ],
        ),
    ],
)
def test_invalid_file_names_file_field_and_value(tmp_path: Path, text: str, pieces) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_rig_config(p, env={})
    msg = str(info.value)
    assert msg.startswith(str(p))
    for piece in pieces:
        assert piece in msg


def test_bad_vehicle_file_is_named(tmp_path: Path) -> None:
    v = _write(tmp_path, "alpha = 0.5\ngamma = 0.42\n", "v.toml")
    p = _write(tmp_path, 'vehicle = "v.toml"\n')
    with pytest.raises(ConfigError, match=r"v\.toml: \(top level\): alpha \+ gamma must equal 1"):
        load_rig_config(p, env={})
    assert v.is_file()
    stiff = _write(tmp_path, "stiffness_per_mass = [1.0, -2.0, 3.0]\n", "s.toml")
    with pytest.raises(ConfigError, match="middle stiffness per unit mass must be 0 < value"):
        load_vehicle_config(stiff)


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="configuration file not found"):
        load_rig_config(tmp_path / "absent.toml", env={})
    with pytest.raises(ConfigError, match="is a directory"):
        load_rig_config(tmp_path, env={})
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_rig_config(_write(tmp_path, "name = \n"), env={})
    with pytest.raises(ConfigError, match="not a text file"):
        bad = tmp_path / "bin.toml"
        bad.write_bytes(b'name = "\xff\xfe"\n')
        load_rig_config(bad, env={})


# --------------------------------------------------------------------------- precedence


def test_env_beats_file_and_cli_beats_env(tmp_path: Path) -> None:
    p = _write(tmp_path, "sample_rate_hz = 500.0\n[safety]\ntracking_error_m = 0.02\n")
    assert load_rig_config(p, env={}).sample_rate_hz == 500.0
    env = {
        "RIGCTL_SAMPLE_RATE_HZ": "800",
        "RIGCTL_SAFETY__TRACKING_ERROR_M": "0.03",
        "RIGCTL_MONITORING__ENABLED": "false",
    }
    cfg = load_rig_config(p, env=env)
    assert cfg.sample_rate_hz == 800.0
    assert cfg.safety.tracking_error_m == 0.03
    assert cfg.monitoring.enabled is False
    cfg = load_rig_config(p, env=env, overrides={"sample_rate_hz": 1024.0})
    assert cfg.sample_rate_hz == 1024.0
    assert cfg.safety.tracking_error_m == 0.03


def test_rigctl_config_names_the_file(tmp_path: Path) -> None:
    p = _write(tmp_path, 'name = "from-env"\n')
    assert load_rig_config(env={"RIGCTL_CONFIG": str(p)}).name == "from-env"


def test_bad_env_and_cli_values_name_their_source(tmp_path: Path) -> None:
    with pytest.raises(
        ConfigError,
        match=r"environment variable RIGCTL_SAMPLE_RATE_HZ: "
        r"sample_rate_hz: .*'fast'",
    ):
        load_rig_config(env={"RIGCTL_SAMPLE_RATE_HZ": "fast"})
    with pytest.raises(ConfigError, match=r"command-line option for safety\.stuck_samples"):
        load_rig_config(env={}, overrides={"safety.stuck_samples": 1})


def test_vehicle_file_from_env_or_cli(config_dir: Path) -> None:
    modal = config_dir / "vehicles" / "tanker-modal.toml"
    assert load_rig_config(env={"RIGCTL_VEHICLE": str(modal)}).vehicle.inertia_ratio == 0.182
    cfg = load_rig_config(env={}, overrides={"vehicle": str(modal)})
    assert cfg.vehicle.name == "tanker-modal"


# --------------------------------------------------------------------------- rigctl config


def test_config_show_prints_toml_that_loads_back(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.delenv("RIGCTL_CONFIG", raising=False)
    monkeypatch.setenv("RIGCTL_SAFETY__TRACKING_ERROR_M", "0.04")
    assert main(["config", "show", "--set", "name=shown", "--set", "iteration.gain=0.5"]) == 0
    out = capsys.readouterr().out
    p = _write(tmp_path, out, "shown.toml")
    cfg = load_rig_config(p, env={})
    expected = RigConfig()
    expected.name = "shown"
    expected.iteration.gain = 0.5
    expected.safety.tracking_error_m = 0.04
    assert cfg == expected


def test_config_show_json(config_dir: Path, capsys, monkeypatch) -> None:
    monkeypatch.delenv("RIGCTL_CONFIG", raising=False)
    assert main(["config", "show", "--config", str(config_dir / "rig.toml"), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert RigConfig.model_validate(data["config"]) == RigConfig()
    assert data["source"].endswith("rig.toml")


def test_config_show_bad_set(capsys) -> None:
    assert main(["config", "show", "--set", "nonsense"]) == 2
    assert "expected FIELD=VALUE" in capsys.readouterr().err


def test_config_check(config_dir: Path, tmp_path: Path, capsys) -> None:
    assert main(["config", "check", str(config_dir / "rig.toml")]) == 0
    assert "valid rig configuration" in capsys.readouterr().out
    assert (
        main(["config", "check", str(config_dir / "vehicles" / "tanker-modal.toml"), "--json"]) == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["valid"] and data["kind"] == "vehicle" and data["inertia_ratio"] == 0.182
    bad = _write(tmp_path, "sample_rate_hz = -5\n")
    assert main(["config", "check", str(bad), "--json"]) == 2
    captured = capsys.readouterr()
    data = json.loads(captured.out)
    assert not data["valid"] and "sample_rate_hz" in data["error"]
    assert "sample_rate_hz" in captured.err
    bad_vehicle = _write(tmp_path, "mass_kg = -1\nalpha = 0.58\n", "veh.toml")
    assert main(["config", "check", str(bad_vehicle)]) == 2
    assert "mass_kg: Input should be greater than 0" in capsys.readouterr().err


def test_config_check_console_script_exits_2_without_traceback(tmp_path: Path) -> None:
    bad = _write(tmp_path, "[safety]\nstuck_samples = 1\n")
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from rigctl.cli import main; sys.exit(main())",
            "config",
            "check",
            str(bad),
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert f"{bad}: safety.stuck_samples" in proc.stderr
    assert "greater than or equal to 2" in proc.stderr
