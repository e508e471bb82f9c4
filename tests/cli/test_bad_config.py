"""Bad configuration that used to escape ``rigctl config check``: absurd
numbers, unknown or unimportable drivers, channels without a kind, TLS from
the environment. Each fails the check with exit 2 and a message naming the
field, the value and what is allowed, and fails ``play``/``iterate`` the
same way before anything is written."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.config import RigConfig, load_rig_config
from rigctl.errors import ConfigError
from rigctl.io.mcap import write_mcap
from rigctl.signals import Channel, TimeHistory
from tests.iteration_support import make_short_target

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(autouse=True)
def _no_env_config(monkeypatch):
    for key in [k for k in __import__("os").environ if k.startswith("RIGCTL_")]:
        monkeypatch.delenv(key)


def _rig(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _check(capsys, path: Path) -> tuple[int, str]:
    code = main(["config", "check", str(path)])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


@pytest.mark.parametrize(
    ("text", "pieces"),
    [
        (
            "[safety]\nramp_min_time_s = 1e308\n",
            ["safety.ramp_min_time_s", "1e+308", "allowed 0 <= value <= 300"],
        ),
        (
            "[safety]\nramp_min_time_s = 1e7\n",
            ["safety.ramp_min_time_s", "10000000.0", "allowed 0 <= value <= 300"],
        ),
        ("[safety]\nramp_min_time_s = inf\n", ["safety.ramp_min_time_s", "finite number"]),
        ("[safety]\ntracking_error_m = nan\n", ["safety.tracking_error_m", "finite number"]),
        ("sample_rate_hz = 1e9\n", ["sample_rate_hz", "allowed 100 <= value <= 2048"]),
        ("[safety]\nstuck_samples = 10000000000\n", ["safety.stuck_samples", "100000"]),
        ("[recording]\nqueue_blocks = 100000000\n", ["recording.queue_blocks", "10000"]),
        ("[iteration]\nmax_iterations = 100000\n", ["iteration.max_iterations", "<= 100"]),
        ("[iteration.identify]\nduration_s = 1e9\n", ["iteration.identify.duration_s", "<= 3600"]),
        (
            "[iteration.identify]\nband_hz = [0.3, 1e9]\n",
            ["iteration.identify.band_hz", "high <= 1000"],
        ),
        ("[iteration]\nband_hz = [0.3, 1e9]\n", ["iteration.band_hz", "high <= 1000"]),
        ("[monitoring]\nblock_period_s = 1e6\n", ["monitoring.block_period_s", "<= 1"]),
        ("[vehicle]\nmass_kg = 1e30\n", ["mass_kg", "allowed 0 < value <= 200000"]),
        (
            "[vehicle]\ntyre_stiffness_n_m = [3.6e6, 3.6e6, 1e30]\n",
            ["rear tyre stiffness must be 0 <= value <= 1e+10 N/m"],
        ),
        (
            "[[actuators]]\nname = 'm'\ndrive_channel = 'middle_drive'\n"
            "position_channel = 'middle_actuator'\nforce_channel = 'middle_load'\n"
            "velocity_m_s = 0.001\n",
            ["actuator 'm': a ramp over its full stroke would take", "at most 600 s"],
        ),
        (
            "[driver.settings.actuator]\nvalve_hz = 1e12\n",
            ["driver.settings (sim)", "actuator.valve_hz", "1000000000000.0"],
        ),
    ],
)
def test_absurd_numbers_fail_the_check_naming_field_value_and_range(tmp_path, capsys, text, pieces):
    code, err = _check(capsys, _rig(tmp_path, text))
    assert code == 2, err
    for piece in pieces:
        assert piece in err, (piece, err)


def test_the_shipped_rig_file_still_passes(repo_root, capsys):
    code = main(["config", "check", str(repo_root / "config" / "rig.toml"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["valid"] and out["driver_class"] == "drivers.sim.driver:SimDriver"


@pytest.fixture
def broken_driver_module(tmp_path, monkeypatch):
    """An importable module whose import needs a package that is not installed."""
    (tmp_path / "rigctl_test_broken_driver.py").write_text(
        "import rigctl_package_that_is_not_installed\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "rigctl_test_broken_driver:Driver"
    sys.modules.pop("rigctl_test_broken_driver", None)


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("hydraulix", "no driver named 'hydraulix'; known drivers: analog, can, sim"),
        ("rigctl_no_such_module:Driver", "module 'rigctl_no_such_module' not found"),
        ("rigctl.config:RigConfig", "is not a RigDriver subclass"),
        ("broken", "needs the package 'rigctl_package_that_is_not_installed'"),
    ],
)
def test_unknown_or_unimportable_drivers_fail_the_check(
    tmp_path, capsys, name, match, broken_driver_module
):
    if name == "broken":
        name = broken_driver_module
    code, err = _check(capsys, _rig(tmp_path, f'[driver]\nname = "{name}"\n'))
    assert code == 2 and match in err, err


def _drive_file(tmp_path: Path) -> Path:
    fs = 1000.0
    t = np.arange(500) / fs
    x = 0.002 * np.sin(2 * np.pi * 2 * t)
    th = TimeHistory(
        fs,
        [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")],
        np.c_[x, x],
    )
    p = tmp_path / "drive.mcap"
    write_mcap(p, {"/drive": th})
    return p


def test_play_with_an_unknown_driver_exits_2_and_writes_nothing(tmp_path, capsys):
    cfg = _rig(tmp_path, '[driver]\nname = "hydraulix"\n')
    out = tmp_path / "out.mcap"
    code = main(
        ["play", str(_drive_file(tmp_path)), "--config", str(cfg), "-o", str(out), "--no-monitor"]
    )
    err = capsys.readouterr().err
    assert code == 2 and "no driver named 'hydraulix'" in err and "Traceback" not in err
    assert not out.exists()


def test_iterate_with_an_unknown_driver_leaves_no_session(tmp_path, capsys):
    target = make_short_target(tmp_path / "target.mcap")
    cfg = _rig(tmp_path, '[driver]\nname = "hydraulix"\n')
    session = tmp_path / "session"
    argv = ["iterate", str(target), "--session", str(session), "--no-monitor", "--config", str(cfg)]
    for _ in range(2):  # the rerun with the same --session is not refused as "in use"
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2 and "no driver named 'hydraulix'" in err, err
        assert "already holds a session" not in err
        assert not session.exists()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            '[[channels]]\nname = "middle_actuator"\nunit = "m"\n',
            r"channels\.0\.kind: Field required",
        ),
        (
            '[[channels]]\nname = "middle_actuator"\nkind = "lvdt"\n'
            '[[channels]]\nname = "middle_load"\nkind = "load"\n'
            '[[actuators]]\nname = "middle"\ndrive_channel = "middle_drive"\n'
            'position_channel = "middle_actuator"\nforce_channel = "middle_load"\n',
            r"position_channel 'middle_actuator' is of kind 'lvdt'; it must be of kind 'actuator'",
        ),
        (
            '[[channels]]\nname = "middle_actuator"\nkind = "actuator"\n'
            '[[channels]]\nname = "middle_load"\nkind = "accel"\n'
            '[[actuators]]\nname = "middle"\ndrive_channel = "middle_drive"\n'
            'position_channel = "middle_actuator"\nforce_channel = "middle_load"\n',
            r"force_channel 'middle_load' is of kind 'accel'; it must be of kind 'load'",
        ),
    ],
)
def test_channels_need_a_kind_that_fits_their_role(tmp_path, capsys, text, match):
    code, err = _check(capsys, _rig(tmp_path, text))
    assert code == 2 and re.search(match, err), err


# ------------------------------------------------------------------------ environment


def test_tls_settings_from_several_environment_variables(tmp_path):
    env = {
        "RIGCTL_MONITORING__TLS__ROOT_CA_CERTIFICATE": "/etc/rigctl/ca.pem",
        "RIGCTL_MONITORING__TLS__CONNECT_CERTIFICATE": "/etc/rigctl/rig.pem",
        "RIGCTL_MONITORING__TLS__CONNECT_PRIVATE_KEY": "/etc/rigctl/rig.key",
        "RIGCTL_MONITORING__CONNECT": '["tls/127.0.0.1:7447"]',
    }
    tls = load_rig_config(env=env).monitoring.tls
    assert tls.root_ca_certificate == "/etc/rigctl/ca.pem"
    assert (tls.connect_certificate, tls.connect_private_key) == (
        "/etc/rigctl/rig.pem",
        "/etc/rigctl/rig.key",
    )


def test_an_incomplete_tls_table_from_the_environment_names_the_variable():
    env = {"RIGCTL_MONITORING__TLS__CONNECT_CERTIFICATE": "/etc/rigctl/rig.pem"}
    with pytest.raises(ConfigError) as info:
        load_rig_config(env=env)
    assert str(info.value) == (
        "environment variable RIGCTL_MONITORING__TLS__CONNECT_CERTIFICATE"
        ": monitoring.tls.root_ca_certificate: Field required"
    )


def test_an_override_error_names_its_source_and_a_file_error_the_file(tmp_path):
    cfg = _rig(tmp_path, "[safety]\ntracking_error_m = 0.02\n")
    with pytest.raises(
        ConfigError,
        match=r"^environment variable RIGCTL_SAFETY__RAMP_MIN_TIME_S:"
        r" safety\.ramp_min_time_s: .* \(got 1e\+308; allowed 0 <= value <= 300\)$",
    ):
        load_rig_config(cfg, env={"RIGCTL_SAFETY__RAMP_MIN_TIME_S": "1e308"})
    bad = _rig(tmp_path, "[safety]\ntracking_error_m = -1\n", "bad.toml")
    with pytest.raises(ConfigError, match=rf"^{re.escape(str(bad))}: safety\.tracking_error_m"):
        load_rig_config(bad, env={"RIGCTL_SAFETY__RAMP_MIN_TIME_S": "2"})
    # an override may repair what the file alone gets wrong: one document, one validation
    half = _rig(tmp_path, '[monitoring.tls]\nconnect_certificate = "/c.pem"\n', "half.toml")
    with pytest.raises(ConfigError, match="root_ca_certificate: Field required"):
        load_rig_config(half, env={})
    fixed = load_rig_config(half, env={"RIGCTL_MONITORING__TLS__ROOT_CA_CERTIFICATE": "/ca.pem"})
    assert fixed.monitoring.tls.root_ca_certificate == "/ca.pem"


def test_defaults_are_within_every_bound():
    RigConfig()  # the built-in simulated rig validates
    assert RigConfig.model_validate(RigConfig().model_dump()) == RigConfig()
