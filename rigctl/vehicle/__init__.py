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

import importlib
import sys
import types
from typing import TYPE_CHECKING

if TYPE_CHECKING:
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
    from rigctl.vehicle.model import (
        COINCIDENT_RELATIVE_SEPARATION,
        ModalProperties,
        PitchPlaneModel,
    )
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

# The names load with their submodule on first use (PEP 562): `import
# rigctl.vehicle.response` must not import scipy.optimize and scipy.signal
# (the fit and the simulation) with it, which would cost a command that only
# needs the frequency responses most of its start-up time.
_SUBMODULE = {
    "AxleGeometry": "estimate", "MeasuredMode": "estimate", "ModalEstimate": "estimate",
    "geometry_from_axle_loads": "estimate", "parameters_from_coincident_mode": "estimate",
    "parameters_from_modes": "estimate",
    "FitResult": "fit", "fit_lab_response": "fit", "fit_lab_time_histories": "fit",
    "ModalTestFile": "modaltest", "estimate_vehicle": "modaltest",
    "load_modal_test": "modaltest", "vehicle_config_from_estimate": "modaltest",
    "vehicle_toml": "modaltest",
    "COINCIDENT_RELATIVE_SEPARATION": "model", "ModalProperties": "model",
    "PitchPlaneModel": "model",
    "AXLES": "params", "VehicleParameters": "params",
    "MATCHES": "response", "lab_response": "response", "lab_response_modal": "response",
    "road_deflections": "response", "road_deflections_modal": "response",
    "road_wheel_inputs": "response", "shaker_transfer": "response",
    "shakers_from_deflections": "response", "wheel_to_deflection": "response",
    "SimulationResult": "simulate", "simulate": "simulate",
    "simulate_time_history": "simulate",
    "CgSweep": "sweep", "sweep_cg": "sweep",
}  # fmt: skip


def __getattr__(name: str):
    try:
        module = _SUBMODULE[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Package(types.ModuleType):
    """Importing the submodule ``simulate`` sets the package attribute of that
    name to the module; the package's ``simulate`` is the function (as it was
    when this package imported everything eagerly)."""

    def __setattr__(self, name: str, value: object) -> None:
        if isinstance(value, types.ModuleType) and _SUBMODULE.get(name) == name:
            self.__dict__.pop(name, None)  # resolved again by __getattr__
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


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
