"""The pitch-plane vehicle model of de Pont, Thakur & Costache and its
parameter estimation.

- :mod:`~rigctl.vehicle.params`: validated parameters (Tables 1-3).
- :mod:`~rigctl.vehicle.model`: matrices M, C, K, natural modes and the
  paper's modal quantities ``p_i``, ``K_1..K_3``.
- :mod:`~rigctl.vehicle.response`: frequency responses (road, laboratory,
  road-to-shaker transfer functions, EQs 13-25).
- :mod:`~rigctl.vehicle.simulate`: time-domain simulation.
- :mod:`~rigctl.vehicle.estimate`: parameters from axle loads and a modal
  test (Appendix B, EQs 9-10).
- :mod:`~rigctl.vehicle.fit`: parameters fitted to measured drives and
  deflections (the Table 3 step).
- :mod:`~rigctl.vehicle.modaltest`: the modal-test TOML file.
- :mod:`~rigctl.vehicle.sweep`: natural frequencies and ``p_i`` against the
  Cg position (figures 2-3).

Conventions, the paper's misprints and the numbers the tests check: ``docs/model.md``.
"""

from rigctl.vehicle.estimate import (
    AxleGeometry,
    MeasuredMode,
    ModalEstimate,
    geometry_from_axle_loads,
    parameters_from_coincident_mode,
    parameters_from_modes,
)
from rigctl.vehicle.fit import FitResult, fit_lab_response, fit_lab_time_histories
from rigctl.vehicle.modaltest import (
    ModalTestFile,
    estimate_vehicle,
    load_modal_test,
    vehicle_config_from_estimate,
    vehicle_toml,
)
from rigctl.vehicle.model import COINCIDENT_RELATIVE_SEPARATION, ModalProperties, PitchPlaneModel
from rigctl.vehicle.params import AXLES, VehicleParameters
from rigctl.vehicle.response import (
    MATCHES,
    lab_response,
    lab_response_modal,
    road_deflections,
    road_deflections_modal,
    road_wheel_inputs,
    shaker_transfer,
    shakers_from_deflections,
    wheel_to_deflection,
)
from rigctl.vehicle.simulate import SimulationResult, simulate, simulate_time_history
from rigctl.vehicle.sweep import CgSweep, sweep_cg

__all__ = [
    "AXLES",
    "COINCIDENT_RELATIVE_SEPARATION",
    "MATCHES",
    "AxleGeometry",
    "CgSweep",
    "FitResult",
    "MeasuredMode",
    "ModalEstimate",
    "ModalProperties",
    "ModalTestFile",
    "PitchPlaneModel",
    "SimulationResult",
    "VehicleParameters",
    "estimate_vehicle",
    "fit_lab_response",
    "fit_lab_time_histories",
    "geometry_from_axle_loads",
    "lab_response",
    "lab_response_modal",
    "load_modal_test",
    "parameters_from_coincident_mode",
    "parameters_from_modes",
    "road_deflections",
    "road_deflections_modal",
    "road_wheel_inputs",
    "shaker_transfer",
    "shakers_from_deflections",
    "simulate",
    "simulate_time_history",
    "sweep_cg",
    "vehicle_config_from_estimate",
    "vehicle_toml",
    "wheel_to_deflection",
]
