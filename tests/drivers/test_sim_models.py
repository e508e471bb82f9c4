"""The simulated rig's component models in isolation: suspension nonlinearity,
valve load-flow relation, position-loop design, settings parsing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.sim.actuator import closed_loop_response, load_flow_factor, loop_gain_for_bandwidth
from drivers.sim.settings import ActuatorSettings, SuspensionSettings, parse_settings
from drivers.sim.suspension import suspension_tension_deviation, trailer_parameters
from rigctl.config import VehicleConfig
from rigctl.errors import ConfigError


def test_suspension_deviation_values():
    s = SuspensionSettings(progression=1.0, reference_m=0.1, rebound_ratio=2.0)
    k, c = 1e5, 1e3
    # cubic hardening: k * 1 * d^3 / ref^2
    assert suspension_tension_deviation(0.05, 0.0, k, c, s) == pytest.approx(1250.0)
    assert suspension_tension_deviation(-0.05, 0.0, k, c, s) == pytest.approx(-1250.0)
    # rebound 4/3 c, compression 2/3 c: the same mean as the linear damper
    assert suspension_tension_deviation(0.0, 0.1, k, c, s) == pytest.approx(100.0 / 3)
    assert suspension_tension_deviation(0.0, -0.1, k, c, s) == pytest.approx(100.0 / 3)
    f = SuspensionSettings(
        progression=0.0, rebound_ratio=1.0, friction_n=2000.0, friction_velocity_m_s=0.01
    )
    assert suspension_tension_deviation(0.0, 1.0, k, c, f) == pytest.approx(2000.0)
    assert suspension_tension_deviation(0.0, -0.01, k, c, f) == pytest.approx(-2000 * math.tanh(1))


def test_load_flow_factor():
    f0, cap = 7e4, 3e5
    assert load_flow_factor([0.1, -0.1], f0, cap, f0, cap) == pytest.approx([1.0, 1.0])
    up, down = load_flow_factor([0.1, -0.1], 1.5e5, cap, f0, cap)
    assert up == pytest.approx(math.sqrt(1.5e5 / 2.3e5))  # heavier: slower up
    assert down == pytest.approx(math.sqrt(4.5e5 / 3.7e5))  # faster down
    assert load_flow_factor(0.1, f0, 0.2 * cap, f0, cap) == 0.0  # cannot lift the load


def test_closed_loop_response_shape():
    act = ActuatorSettings()
    kv = loop_gain_for_bandwidth(act)
    h = closed_loop_response(act, [1e-3, act.bandwidth_hz], include_delay=False)
    assert abs(h[0]) == pytest.approx(1.0, abs=1e-6)
    assert abs(h[1]) == pytest.approx(2**-0.5, rel=1e-9)
    hd = closed_loop_response(act, [10.0], loop_gain=kv)
    h0 = closed_loop_response(act, [10.0], loop_gain=kv, include_delay=False)
    assert np.angle(hd / h0)[0] == pytest.approx(-2 * np.pi * 10.0 * act.delay_s)


def test_loop_design_errors():
    with pytest.raises(ConfigError, match="resonates"):
        loop_gain_for_bandwidth(ActuatorSettings(valve_damping=0.1))
    with pytest.raises(ConfigError, match=r"bandwidth_hz \(50.0\) must be below 0.8 x valve_hz"):
        parse_settings({"actuator": {"bandwidth_hz": 50.0, "valve_hz": 60.0}})


def test_trailer_needs_wheels_and_sensible_statics():
    with pytest.raises(ConfigError, match="of the middle and rear axles must be > 0"):
        trailer_parameters(VehicleConfig(unsprung_mass_kg=(700.0, 0.0, 800.0)))
    tp = trailer_parameters(VehicleConfig())
    assert np.all(tp.static_suspension_n > 0)
    assert tp.static_stand_n > 0


def test_settings_example_in_the_docs_is_valid():
    import tomllib

    import drivers.sim.settings as module

    block = module.__doc__.split("::", 1)[1].splitlines()
    # the literal block: its indented lines, up to the first paragraph after it
    end = next(
        (i for i, line in enumerate(block) if line and not line.startswith("    ")), len(block)
    )
    toml = "\n".join(line[4:] for line in block[:end])
    settings = parse_settings(tomllib.loads(toml)["driver"]["settings"])
    assert settings.faults[0].kind == "dropout"
    assert settings.sensors["middle_load"].offset == 150.0
