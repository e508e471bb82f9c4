"""The trailer-on-the-rig model (rigctl/vehicle/onrig.py) against the
simulated rig's own state-space model, reciprocity and the static kinematics
of a body on three supports."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sim.plant import SimulatedRig
from rigctl.config import load_rig_config
from rigctl.errors import ModelError
from rigctl.vehicle.onrig import RigVehicleModel

LVDTS = ("front_lvdt", "middle_lvdt", "rear_lvdt")
POSTS = ("middle_actuator", "rear_actuator")
F_HZ = np.array([0.05, 0.5, 1.2, 1.67, 2.02, 3.0, 7.0, 10.7, 18.0, 35.0])


def _sim_frf(rig, f_hz):
    """The sim's exact continuous FRF from its inputs to its channels,
    (channels, inputs, f), straight from drivers/sim/linear.py's matrices."""
    sim = SimulatedRig(rig)
    a, b = sim.a_cont, sim.b_cont
    n_in = b.shape[1]
    c, d = sim.linear.readings[:, n_in:], sim.linear.readings[:, :n_in]
    out = np.empty((c.shape[0], n_in, f_hz.size), dtype=complex)
    for k, f in enumerate(f_hz):
        out[:, :, k] = c @ np.linalg.solve(2j * np.pi * f * np.eye(a.shape[0]) - a, b) + d
    names = [ch.name for ch in rig.channels]
    return out, names


@pytest.fixture(scope="module")
def rig():
    return load_rig_config(env={})


def test_post_and_tension_responses_equal_the_simulators(rig):
    model = RigVehicleModel.from_config(rig.vehicle)
    full, names = _sim_frf(rig, F_HZ)
    rows = [names.index(n) for n in LVDTS]
    posts = [names.index(n) for n in POSTS]
    # The sim's inputs 0-1 are the post commands (through its servo valves),
    # 2-4 the suspension tensions: per unit post *position*, the LVDTs see P.
    p_sim = np.stack([full[rows, j] / full[posts[j], j] for j in range(2)], axis=1)
    p = model.post_response(F_HZ)
    assert p.shape == (3, 2, F_HZ.size)
    np.testing.assert_allclose(p, p_sim, rtol=1e-9, atol=1e-12)
    g = model.tension_response(F_HZ)
    np.testing.assert_allclose(g, full[rows, 2:5], rtol=1e-9, atol=1e-15)


def test_tension_response_is_symmetric_by_reciprocity(rig):
    g = RigVehicleModel.from_config(rig.vehicle).tension_response(F_HZ)
    np.testing.assert_allclose(g, g.transpose(1, 0, 2), rtol=1e-12, atol=1e-18)


def test_a_rigid_rotation_about_the_front_axle_deflects_nothing_at_rest(rig):
    # Quasi-static, a body on three supports follows the posts kinematically
    # where it can: raising the posts in proportion to their distance behind
    # the front axle turns the body about it with every spring unchanged.
    model = RigVehicleModel.from_config(rig.vehicle)
    p0 = model.post_response([0.0])[:, :, 0]
    s = model.lever
    turn = np.array([s[1] - s[0], s[2] - s[0]])
    np.testing.assert_allclose(p0 @ turn, 0.0, atol=1e-12)
    # One post alone does deflect the suspensions: the rank is one, not zero.
    assert np.abs(p0[:, 0]).max() > 0.1


def test_a_rig_model_needs_tyres_on_the_posts(rig):
    v = rig.vehicle.model_copy(update={"tyre_stiffness_n_m": None})
    with pytest.raises(ModelError, match="needs unsprung_mass_kg and tyre_stiffness_n_m"):
        RigVehicleModel.from_config(v)
    model = RigVehicleModel.from_config(rig.vehicle)
    with pytest.raises(ModelError, match="finite values >= 0 Hz"):
        model.post_response([-1.0])
