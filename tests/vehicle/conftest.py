"""Vehicles of the paper for the model tests: Table 2 (modal test, coincident
modes), Table 3 (optimised), and the paper's inertia check (I_r 0.163,
stiffness 5% below Table 2)."""

from __future__ import annotations

import pytest

from rigctl.vehicle import PitchPlaneModel, VehicleParameters

GEOMETRY = {"alpha": 0.58, "beta": 0.173, "gamma": 0.42, "mass_kg": 19535.0, "wheelbase_m": 5.06}


@pytest.fixture
def table2() -> VehicleParameters:
    return VehicleParameters(
        **GEOMETRY,
        inertia_ratio=0.182,
        stiffness_per_mass=(39.95, 39.09, 39.09),
        damping_lambda_s=0.011,
        name="table2",
    )


@pytest.fixture
def table3() -> VehicleParameters:
    return VehicleParameters(
        **GEOMETRY,
        inertia_ratio=0.140,
        stiffness_per_mass=(44.32, 43.37, 43.37),
        damping_lambda_s=0.010,
        name="table3",
    )


@pytest.fixture
def inertia_check(table2: VehicleParameters) -> VehicleParameters:
    k = tuple(0.95 * v for v in table2.stiffness_per_mass)
    return table2.with_values(inertia_ratio=0.163, stiffness_per_mass=k, name="inertia-check")


@pytest.fixture
def coupled() -> VehicleParameters:
    """A vehicle with its Cg well away from the critical position (strongly
    coupled, well separated modes), so that the modal route is well
    conditioned."""
    return VehicleParameters(
        alpha=0.45,
        beta=0.303,
        gamma=0.55,
        inertia_ratio=0.15,
        stiffness_per_mass=(40.0, 45.0, 50.0),
        damping_lambda_s=0.012,
        name="coupled",
    )


@pytest.fixture
def model3(table3: VehicleParameters) -> PitchPlaneModel:
    return PitchPlaneModel(table3)
