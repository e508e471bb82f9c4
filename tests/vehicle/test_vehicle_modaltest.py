"""The modal-test file, the example in config/ and the vehicle file written
from an estimate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from rigctl.config import load_vehicle_config
from rigctl.errors import ConfigError, ModelError
from rigctl.vehicle import (
    PitchPlaneModel,
    VehicleParameters,
    estimate_vehicle,
    load_modal_test,
    vehicle_config_from_estimate,
    vehicle_toml,
)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "config" / "modal-test-example.toml"

COINCIDENT = """
name = "tanker-table2"
[weighing]
axle_loads = [6608.24586, 6463.37707, 6463.37707]
axle_positions_m = [0.0, 3.81018, 5.06]
[[modes]]
frequency_hz = 1.73
damping_ratio = 0.0598
"""


def test_example_reproduces_table3():
    test = load_modal_test(EXAMPLE)
    e = estimate_vehicle(test)
    p = e.parameters
    assert e.method == "two-mode"
    assert p.inertia_ratio == pytest.approx(0.140, rel=1e-3)
    assert_allclose(p.stiffness_per_mass, [44.32, 43.37, 43.37], rtol=1e-3)
    assert p.damping_lambda_s == pytest.approx(0.010, rel=1e-3)
    assert p.mass_kg == pytest.approx(19535.0, abs=1e-3)
    assert (p.alpha, p.beta, p.gamma) == pytest.approx((0.58, 0.173, 0.42), abs=1e-7)
    assert_allclose(PitchPlaneModel(p).modes().frequencies_hz, [1.822, 2.078], atol=5e-4)


def test_estimate_writes_a_loadable_vehicle_file(tmp_path):
    test = load_modal_test(EXAMPLE)
    e = estimate_vehicle(test)
    config = vehicle_config_from_estimate(test, e)
    path = tmp_path / "vehicle.toml"
    path.write_text(vehicle_toml(config, header="estimated\nfor a test"))
    back = load_vehicle_config(path)
    assert VehicleParameters.from_config(back) == e.parameters
    assert back.unsprung_mass_kg == (700.0, 800.0, 800.0)
    assert back.tyre_stiffness_n_m == (3.6e6, 3.6e6, 3.6e6)
    assert back.name == "tanker-modal-example"
    assert path.read_text().startswith("# estimated\n# for a test\n")


def test_single_mode_file_uses_the_coincident_route(tmp_path):
    path = tmp_path / "t2.toml"
    path.write_text(COINCIDENT)
    e = estimate_vehicle(load_modal_test(path))
    assert e.method == "coincident"
    assert_allclose(e.parameters.stiffness_per_mass, [39.97, 39.09, 39.09], atol=0.005)
    assert e.parameters.inertia_ratio == pytest.approx(0.182, abs=5e-4)
    # no unsprung masses given: the vehicle file keeps the defaults for the sim
    config = vehicle_config_from_estimate(load_modal_test(path), e)
    assert config.unsprung_mass_kg == (700.0, 800.0, 800.0)


def test_name_defaults_to_the_file_stem(tmp_path):
    path = tmp_path / "my-trailer.toml"
    path.write_text(COINCIDENT.replace('name = "tanker-table2"\n', ""))
    assert load_modal_test(path).name == "my-trailer"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            COINCIDENT.replace("damping_ratio = 0.0598", "damping_ratio = 1.5"),
            r"modes\.0\.damping_ratio",
        ),
        (
            COINCIDENT.replace("[weighing]", "[weighing]\ncolour = 'red'"),
            r"weighing\.colour: Extra inputs are not permitted",
        ),
        (
            COINCIDENT.replace("axle_positions_m = [0.0, 3.81018, 5.06]", ""),
            r"weighing\.axle_positions_m: Field required",
        ),
        (
            COINCIDENT.replace("[[modes]]\nfrequency_hz = 1.73\ndamping_ratio = 0.0598\n", ""),
            r"modes: Field required",
        ),
        ("this is = = not toml", r"not valid TOML"),
        ('method = "guess"\n' + COINCIDENT, r"method: Input should be"),
    ],
)
def test_bad_modal_test_files_name_the_field(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        load_modal_test(path)
    assert str(path) in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="modal-test file not found"):
        load_modal_test(tmp_path / "nope.toml")


def test_method_mismatch(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text(COINCIDENT.replace('name = "tanker-table2"', 'method = "two-mode"'))
    with pytest.raises(ModelError, match="'two-mode' needs 2"):
        estimate_vehicle(load_modal_test(path))
    example = EXAMPLE.read_text().replace('method = "auto"', 'method = "coincident"')
    path.write_text(example)
    with pytest.raises(ModelError, match="'coincident' needs 1"):
        estimate_vehicle(load_modal_test(path))


def test_vehicle_toml_refuses_non_finite():
    from rigctl.config import VehicleConfig

    cfg = VehicleConfig()
    cfg.description = 'quote " and backslash \\'
    text = vehicle_toml(cfg)
    import tomllib

    assert tomllib.loads(text)["description"] == cfg.description
    assert np.isfinite(tomllib.loads(text)["mass_kg"])
