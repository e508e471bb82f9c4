"""Parameter validation: every bad value raises ModelError naming it."""

from __future__ import annotations

import math

import pytest

from rigctl.config import VehicleConfig
from rigctl.errors import InputError, ModelError
from rigctl.vehicle import PitchPlaneModel, VehicleParameters

GOOD = {
    "alpha": 0.58,
    "beta": 0.173,
    "gamma": 0.42,
    "inertia_ratio": 0.14,
    "stiffness_per_mass": (44.32, 43.37, 43.37),
    "damping_lambda_s": 0.01,
}


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"stiffness_per_mass": (44.32, -1.0, 43.37)}, r"middle stiffness per unit mass.*-1"),
        ({"stiffness_per_mass": (0.0, 43.37, 43.37)}, r"front stiffness"),
        ({"stiffness_per_mass": (44.32, 43.37)}, r"stiffness_per_mass must be three values"),
        ({"stiffness_per_mass": 5.0}, r"stiffness_per_mass must be three values"),
        ({"stiffness_per_mass": (44.32, math.nan, 43.37)}, r"stiffness_per_mass \(middle\)"),
        ({"gamma": 0.43}, r"alpha \+ gamma must equal 1"),
        ({"beta": 0.5}, r"beta must lie between -alpha and gamma"),
        ({"beta": -0.6}, r"beta must lie between"),
        ({"inertia_ratio": 0.0}, r"inertia_ratio I_r must be > 0"),
        ({"damping_lambda_s": -0.01}, r"damping_lambda_s.*>= 0"),
        ({"alpha": 1.2, "gamma": -0.2}, r"alpha must lie in \(0, 1\)"),
        ({"mass_kg": -5.0}, r"mass_kg must be > 0"),
        ({"wheelbase_m": 0.0}, r"wheelbase_m L must be > 0"),
        ({"inertia_ratio": "heavy"}, r"inertia_ratio must be a number"),
        ({"damping_lambda_s": math.inf}, r"damping_lambda_s must be finite"),
    ],
)
def test_bad_parameters_name_the_parameter(change, match):
    with pytest.raises(ModelError, match=match):
        VehicleParameters(**{**GOOD, **change})


def test_model_error_is_an_input_error():
    # the CLI maps InputError to exit 2; ValueError keeps working for callers
    with pytest.raises(InputError):
        VehicleParameters(**{**GOOD, "gamma": 0.5})
    with pytest.raises(ValueError, match="alpha"):
        VehicleParameters(**{**GOOD, "gamma": 0.5})


def test_from_config_uses_every_model_field():
    cfg = VehicleConfig(
        inertia_ratio=0.182,
        stiffness_per_mass=(39.95, 39.09, 39.09),
        damping_lambda_s=0.011,
        name="t2",
        mass_kg=20000.0,
        wheelbase_m=5.0,
    )
    p = VehicleParameters.from_config(cfg)
    assert p.inertia_ratio == 0.182
    assert p.stiffness_per_mass == (39.95, 39.09, 39.09)
    assert p.damping_lambda_s == 0.011
    assert (p.mass_kg, p.wheelbase_m, p.name) == (20000.0, 5.0, "t2")
    back = VehicleConfig.model_validate(p.to_config_dict())
    assert VehicleParameters.from_config(back) == p


def test_default_vehicle_config_is_table3():
    m = PitchPlaneModel.from_config(VehicleConfig())
    assert m.params.stiffness_per_mass == (44.32, 43.37, 43.37)
    assert m.params.inertia_ratio == 0.14


def test_derived_geometry():
    p = VehicleParameters(**GOOD)
    assert p.axle_offsets == (-0.58, 0.173, 0.42)
    assert p.axle_positions_m == pytest.approx((0.0, 0.753 * 5.06, 5.06))
    assert p.stiffness_n_m[0] == pytest.approx(44.32 * 19535.0)


def test_model_rejects_a_config_object():
    with pytest.raises(TypeError, match="from_config"):
        PitchPlaneModel(VehicleConfig())  # type: ignore[arg-type]


def test_with_values_validates_again():
    p = VehicleParameters(**GOOD)
    with pytest.raises(ModelError, match="inertia_ratio"):
        p.with_values(inertia_ratio=-1.0)
