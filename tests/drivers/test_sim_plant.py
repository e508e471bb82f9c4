"""Physics of the simulated rig against independent expectations: the static
loads of a statically indeterminate trailer, the modes of the linearised
system, the analytic linear frequency response, the actuator's bandwidth,
velocity limit and end stops, and the nonlinearities' physical effects."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from drivers.sim.plant import SimulatedRig
from drivers.sim.suspension import GRAVITY_M_S2
from rigctl.config import ChannelConfig, load_rig_config

QUIET = {"noise": False, "default_bits": 0}


@pytest.fixture
def rig():
    return load_rig_config(env={})


def run(plant: SimulatedRig, setpoints: np.ndarray, active: bool = True) -> np.ndarray:
    values = np.empty((setpoints.shape[0], plant.n_channels))
    plant.run_block(
        np.asarray(setpoints, dtype=float), active, values, np.empty(setpoints.shape[0])
    )
    return values


def col(rig, name: str) -> int:
    return [c.name for c in rig.channels].index(name)


def lock_in(x: np.ndarray, f_hz: float, fs: float) -> complex:
    """Complex amplitude of the f_hz component of x (integer periods)."""
    t = np.arange(x.shape[0]) / fs
    return complex(2.0 * np.mean((x - x.mean()) * np.exp(-2j * np.pi * f_hz * t)))


# ----------------------------------------------------------------- independent model


def vehicle_matrices(v):
    """M, K, C of [x, L*theta, w2, w3] with the posts fixed, and the post
    coupling (tyre stiffness and damping per post), written from the
    equations of docs/model.md (not from the plant's code)."""
    m, ir = v.mass_kg, v.inertia_ratio
    k = m * np.array(v.stiffness_per_mass)
    c = v.damping_lambda_s * k
    kt, ct, mu = (
        np.array(v.tyre_stiffness_n_m),
        np.array(v.tyre_damping_n_s_m),
        np.array(v.unsprung_mass_kg),
    )
    conn = np.array([[1, -v.alpha, 0, 0], [1, v.beta, -1, 0], [1, v.gamma, 0, -1]], float)
    mass = np.diag([m, m * ir, mu[1], mu[2]])
    stiff = sum(k[i] * np.outer(conn[i], conn[i]) for i in range(3)) + np.diag([0, 0, kt[1], kt[2]])
    damp = sum(c[i] * np.outer(conn[i], conn[i]) for i in range(3)) + np.diag([0, 0, ct[1], ct[2]])
    return mass, stiff, damp, conn, kt[1:], ct[1:]


def analytic_response(v, loop_gain, act, f_hz, fs):
    """Complex readings per unit command on each post: dict channel -> (2, n_f);
    ``fs`` (Hz) for the load cells' platen term (a mean over a sample)."""
    mass, stiff, damp, conn, kt, ct = vehicle_matrices(v)
    w = 2 * np.pi * np.asarray(f_hz)
    s = 1j * w
    wv = 2 * np.pi * act.valve_hz
    post = loop_gain / (s * (s**2 / wv**2 + 2 * act.valve_damping * s / wv + 1) + loop_gain)
    post = post * np.exp(-s * act.delay_s)
    out = {
        k: np.zeros((2, w.size), complex)
        for k in (
            "front_lvdt",
            "middle_lvdt",
            "rear_lvdt",
            "middle_load",
            "rear_load",
            "middle_actuator",
            "rear_actuator",
            "middle_accel",
            "rear_accel",
        )
    }
    for j in range(2):
        for n, sn in enumerate(s):
            force = np.zeros(4, complex)
            force[2 + j] = (kt[j] + sn * ct[j]) * post[n]
            x = np.linalg.solve(sn**2 * mass + sn * damp + stiff, force)
            for i, name in enumerate(("front_lvdt", "middle_lvdt", "rear_lvdt")):
                out[name][j, n] = conn[i] @ x
            for jj, axle in enumerate(("middle", "rear")):
                a = post[n] if jj == j else 0.0
                out[f"{axle}_actuator"][j, n] = a
                # the load cell under the platen also accelerates the platen, with
                # the post's mean acceleration over the sample just ended
                mean = (1 - np.exp(-sn / fs)) * fs / sn
                out[f"{axle}_load"][j, n] = (kt[jj] + sn * ct[jj]) * (
                    a - x[2 + jj]
                ) + act.platen_masses_kg[jj] * sn**2 * mean * a
                out[f"{axle}_accel"][j, n] = sn**2 * x[2 + jj]
    return out


# ----------------------------------------------------------------------- statics


def test_static_equilibrium_loads(rig):
    """Load cells read the static axle loads: the body on three suspensions
    (the middle and rear in series with their tyres, which the unsprung weight
    compresses beforehand), plus the unsprung weight."""
    v = rig.vehicle
    g = GRAVITY_M_S2
    mu = np.array(v.unsprung_mass_kg)
    k = v.mass_kg * np.array(v.stiffness_per_mass)
    kt = np.array(v.tyre_stiffness_n_m)
    k_eff = np.array([k[0], k[1] * kt[1] / (k[1] + kt[1]), k[2] * kt[2] / (k[2] + kt[2])])
    sag = np.array([0.0, mu[1] * g / kt[1], mu[2] * g / kt[2]])  # axle weight on the tyre
    lever = np.array([-v.alpha, v.beta, v.gamma])
    # rigid body, support i compressed by -(x + lever_i*p) - sag_i:
    # sum F_i = m g and sum lever_i*F_i = 0 with F_i = -k_eff_i*(x + lever_i*p + sag_i)
    a = -np.array(
        [[k_eff.sum(), (k_eff * lever).sum()], [(k_eff * lever).sum(), (k_eff * lever**2).sum()]]
    )
    rhs = np.array([v.mass_kg * g + (k_eff * sag).sum(), (k_eff * lever * sag).sum()])
    x, p = np.linalg.solve(a, rhs)
    axle_force = -k_eff * (x + lever * p + sag)
    expected = axle_force[1:] + np.array(v.unsprung_mass_kg[1:]) * g
    plant = SimulatedRig(rig, QUIET)
    values = run(plant, np.zeros((50, 2)))
    assert values[:, col(rig, "middle_load")] == pytest.approx(expected[0], rel=1e-9)
    assert values[:, col(rig, "rear_load")] == pytest.approx(expected[1], rel=1e-9)
    assert axle_force.sum() == pytest.approx(v.mass_kg * g)
    stand = plant.trailer.static_stand_n
    assert stand + expected.sum() == pytest.approx((v.mass_kg + mu.sum()) * g)
    # at rest the trailer stays at rest: no drop, no drift
    for name in ("front_lvdt", "middle_lvdt", "rear_lvdt", "middle_actuator", "middle_accel"):
        assert np.abs(values[:, col(rig, name)]).max() < 1e-12


def test_static_loads_with_default_noise_are_close(rig):
    plant = SimulatedRig(rig)
    values = run(plant, np.zeros((2000, 2)))
    load = values[:, col(rig, "middle_load")]
    assert load.mean() == pytest.approx(plant.trailer.static_tyre_n[0], abs=10.0)
    assert 20.0 < load.std() < 100.0  # the default 50 N noise, quantised


# ----------------------------------------------------------------------- modes


def test_wheel_hop_and_body_modes_in_range(rig):
    mass, stiff, _, _, _, _ = vehicle_matrices(rig.vehicle)
    w2 = np.linalg.eigvals(np.linalg.solve(mass, stiff)).real
    f = np.sort(np.sqrt(w2) / (2 * np.pi))
    assert 1.5 < f[0] < f[1] < 4.0, f  # body bounce and pitch (docs/model.md: 1.5-4 Hz)
    assert 10.0 < f[2] <= f[3] < 15.0, f  # wheel hop of middle and rear axles
    # the plant's own linearised system (posts held by their position loops) agrees
    plant = SimulatedRig(rig, QUIET)
    ev = np.linalg.eigvals(plant.a_cont[:8, :8])
    fn = np.sort(np.abs(ev[ev.imag > 0]) / (2 * np.pi))
    assert fn == pytest.approx(f, rel=0.01)


# ----------------------------------------------------------------------- linear response


def test_linear_sim_matches_analytic_response(rig):
    """Small multisine on both posts, nonlinear off: every channel's complex
    response equals the analytic one of the same equations (with the
    zero-order hold of the sampled command and the reading taken at the start
    of each sample)."""
    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig, {**QUIET, "nonlinear": False})
    f_mid = [0.5, 1.8, 4.0, 11.9, 30.0]
    f_rear = [0.75, 2.1, 6.0, 12.5, 25.0]
    n_settle, n_rec = int(20 * fs), int(20 * fs)
    t = np.arange(n_settle + n_rec) / fs
    amp = 2e-4
    sp = np.zeros((t.size, 2))
    for j, fl in enumerate((f_mid, f_rear)):
        for i, f in enumerate(fl):
            sp[:, j] += amp * np.sin(2 * np.pi * f * t + i)
    values = run(plant, sp)[n_settle:]
    act = plant.settings.actuator
    for j, fl in enumerate((f_mid, f_rear)):
        ref = analytic_response(rig.vehicle, plant.loop_gain, act, fl, fs)
        for i, f in enumerate(fl):
            w = 2 * np.pi * f
            zoh = np.sinc(f / fs) * np.exp(-1j * w / fs / 2)
            cmd = lock_in(sp[n_settle:, j], f, fs)
            for name, h in ref.items():
                got = lock_in(values[:, col(rig, name)], f, fs) / cmd
                want = h[j, i] * zoh
                scale = max(
                    abs(want),
                    1e-3 * max(abs(ref[n][j, i]) for n in ref if n.endswith(name.split("_")[1])),
                )
                assert abs(got - want) <= 5e-3 * scale, (name, f, got, want)


# ----------------------------------------------------------------------- actuator


def test_actuator_bandwidth_is_about_30_hz(rig):
    """Default (nonlinear, loaded) post: -3 dB at 30 Hz. Tolerance 0.3 dB: the
    load-flow factor moves by under 1 % with the ~4 kN dynamic wheel force of
    a 1 mm motion (0.1 dB), the hold of the sampled command costs 0.01 dB at
    30 Hz, quantisation and noise average out over 60 periods."""
    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig)
    gains = {}
    for f in (5.0, 30.0, 60.0):
        n0, n = int(1 * fs), int(2 * fs)
        t = np.arange(n0 + n) / fs
        sp = np.zeros((t.size, 2))
        sp[:, 0] = 1e-3 * np.sin(2 * np.pi * f * t)
        pos = run(plant, sp)[n0:, col(rig, "middle_actuator")]
        gains[f] = 20 * math.log10(abs(lock_in(pos, f, fs) / lock_in(sp[n0:, 0], f, fs)))
    assert gains[30.0] == pytest.approx(-3.0, abs=0.3)
    assert -0.5 < gains[5.0] < 0.0
    assert gains[60.0] < -6.0


def test_loop_gain_design_is_independent_of_the_code(rig):
    plant = SimulatedRig(rig, QUIET)
    act = plant.settings.actuator
    wv = 2 * np.pi * act.valve_hz

    def mag(kv: float) -> float:
        s = 2j * np.pi * act.bandwidth_hz
        return abs(kv / (s * (s**2 / wv**2 + 2 * act.valve_damping * s / wv + 1) + kv))

    assert plant.loop_gain == pytest.approx(brentq(lambda k: mag(k) - 0.5**0.5, 1, 1e4), rel=1e-8)


def test_velocity_limit_respected(rig):
    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig, QUIET)
    sp = np.zeros((int(0.3 * fs), 2))
    sp[10:, 0] = 0.05  # a 50 mm step: the loop alone would ask for ~5.8 m/s
    pos = run(plant, sp)[:, col(rig, "middle_actuator")]
    speed = np.abs(np.diff(pos)) * fs
    limit = rig.actuators[0].velocity_m_s
    assert speed.max() <= limit * (1 + 1e-9)
    assert speed.max() > 0.95 * limit  # the limit, not something slower, is what caps it
    assert pos[-1] == pytest.approx(0.05, abs=2e-4)


def test_end_stops_respected_and_flagged(rig):
    from drivers.base import Status

    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig, QUIET)
    sp = np.zeros((int(0.5 * fs), 2))
    sp[:, 1] = np.minimum(np.arange(sp.shape[0]) / fs * 0.5, 0.2)  # ramp far past the stroke
    values = np.empty((sp.shape[0], plant.n_channels))
    status = plant.run_block(sp, True, values, np.empty(sp.shape[0]))
    pos = values[:, col(rig, "rear_actuator")]
    stop = rig.actuators[1].stroke_m + plant.settings.actuator.end_stop_margin_m
    assert pos.max() == pytest.approx(stop, abs=1e-12)
    assert Status.ACTUATOR_FAULT in status
    flagged = (plant.last_status & int(Status.ACTUATOR_FAULT)) != 0
    assert flagged.any()
    np.testing.assert_array_equal(flagged, pos >= stop)


def test_step_sign_and_scale_against_statics(rig):
    """A slow 5 mm rise of the middle post: the post reads +5 mm; the middle
    suspension compresses and its load cell gains what the static solution
    of the raised support predicts."""
    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig, QUIET)
    n = int(15 * fs)
    sp = np.zeros((n, 2))
    ramp = int(2 * fs)  # raised cosine: hardly excites the 1.7-2 Hz body modes
    sp[:ramp, 0] = 0.0025 * (1 - np.cos(np.pi * np.arange(ramp) / ramp))
    sp[ramp:, 0] = 0.005
    end = run(plant, sp)[-1]
    _mass, stiff, _, conn, kt, _ = vehicle_matrices(rig.vehicle)
    x = np.linalg.solve(stiff, np.array([0, 0, kt[0] * 0.005, 0]))
    assert end[col(rig, "middle_actuator")] == pytest.approx(0.005, rel=1e-3)
    for i, name in enumerate(("front_lvdt", "middle_lvdt", "rear_lvdt")):
        assert end[col(rig, name)] == pytest.approx(conn[i] @ x, rel=0.01, abs=2e-6)
    assert end[col(rig, "middle_lvdt")] < 0  # compression
    dload = end[col(rig, "middle_load")] - plant.trailer.static_tyre_n[0]
    assert dload == pytest.approx(kt[0] * (0.005 - x[2]), rel=0.01)
    assert dload > 0


def test_stable_and_consistent_across_loop_rates(rig):
    """100-2048 Hz loops (substepped below 1 kHz) give the same 1 Hz response."""
    amps = {}
    for fs in (100.0, 256.0, 1000.0, 2048.0):
        r = rig.model_copy(update={"sample_rate_hz": fs})
        plant = SimulatedRig(r, QUIET)
        n0, n = int(4 * fs), int(4 * fs)
        t = np.arange(n0 + n) / fs
        sp = np.zeros((t.size, 2))
        sp[:, 1] = 0.01 * np.sin(2 * np.pi * 1.0 * t)
        values = run(plant, sp)[n0:]
        assert np.all(np.isfinite(values))
        amps[fs] = lock_in(values[:, col(r, "rear_lvdt")], 1.0, fs) / lock_in(sp[n0:, 1], 1.0, fs)
    ref = amps[2048.0]
    for fs, a in amps.items():
        # the hold of the command delays by half a sample: compare magnitudes
        assert abs(a) == pytest.approx(abs(ref), rel=0.01), fs
    assert SimulatedRig(rig.model_copy(update={"sample_rate_hz": 100.0}), QUIET).substeps == 10


# ----------------------------------------------------------------------- nonlinearity


def with_tyre_channels(rig):
    """The rig with a true tyre-force channel per post, and their settings."""
    extra = [
        ChannelConfig(name=f"{axle}_tyre", unit="N", kind="load", range=(-5e5, 5e5))
        for axle in ("middle", "rear")
    ]
    rig = rig.model_copy(update={"channels": [*rig.channels, *extra]})
    return rig, {"middle_tyre": {"measures": "tyre_force"}, "rear_tyre": {"measures": "tyre_force"}}


def test_tyre_cannot_pull(rig):
    """Shaking at wheel hop lifts the wheel: the nonlinear tyre force never reads
    below zero, the linear one does (the load cells read the platen's inertia
    on top, which can be negative when airborne)."""
    rig, truth = with_tyre_channels(rig)
    fs = rig.sample_rate_hz
    n = int(2 * fs)
    t = np.arange(n) / fs
    sp = np.zeros((n, 2))
    sp[:, 0] = 0.012 * np.sin(2 * np.pi * 12.0 * t) * np.minimum(t / 0.5, 1)
    loads = {}
    for nl in (True, False):
        plant = SimulatedRig(rig, {**QUIET, "nonlinear": nl, "sensors": truth})
        loads[nl] = run(plant, sp)[:, col(rig, "middle_tyre")]
    assert loads[False].min() < -1e4
    assert loads[True].min() == pytest.approx(0.0, abs=1e-6)  # rounding of ~1e5 N sums
    assert np.mean(np.abs(loads[True]) < 1e-6) > 0.05  # airborne for part of each cycle


def test_asymmetric_damping_jacks_the_suspension_down(rig):
    """Rebound damping above compression damping makes the suspension extend
    more slowly than it compresses, so under shaking it rides lower."""
    fs = rig.sample_rate_hz
    n = int(6 * fs)
    t = np.arange(n) / fs
    sp = np.zeros((n, 2))
    sp[:, 0] = 0.01 * np.sin(2 * np.pi * 8.0 * t)
    means = {}
    for ratio in (1.0, 3.0):
        plant = SimulatedRig(
            rig, {**QUIET, "suspension": {"rebound_ratio": ratio, "progression": 0.0}}
        )
        means[ratio] = run(plant, sp)[int(3 * fs) :, col(rig, "middle_lvdt")].mean()
    assert abs(means[1.0]) < 5e-5
    assert means[3.0] < -2e-4


def test_progressive_spring_stiffens_at_large_deflection(rig):
    """A large slow rise compresses a progressive suspension less than a linear one."""
    fs = rig.sample_rate_hz
    n = int(8 * fs)
    sp = np.zeros((n, 2))
    sp[:, 0] = np.minimum(np.arange(n) / fs / 2.0, 1.0) * 0.09
    ends = {}
    for prog in (0.0, 3.0):
        plant = SimulatedRig(rig, {**QUIET, "suspension": {"progression": prog}})
        ends[prog] = run(plant, sp)[-1, col(rig, "middle_lvdt")]
    assert ends[0.0] < ends[3.0] < 0


def test_friction_resists_slow_motion(rig):
    fs = rig.sample_rate_hz
    n = int(6 * fs)
    t = np.arange(n) / fs
    sp = np.zeros((n, 2))
    sp[:, 1] = 0.01 * np.sin(2 * np.pi * 1.5 * t)
    amp = {}
    for fric in (0.0, 3000.0):
        plant = SimulatedRig(
            rig, {**QUIET, "suspension": {"friction_n": fric, "friction_velocity_m_s": 0.01}}
        )
        amp[fric] = np.ptp(run(plant, sp)[int(2 * fs) :, col(rig, "rear_lvdt")])
    assert amp[3000.0] < 0.9 * amp[0.0]


def test_inner_loop_matches_the_reference_nonlinearities(rig):
    """The plain-float corrections of the inner loop equal the vectorised
    reference functions (suspension tension with the spring at the mid-step
    deflection, load-flow at the wheel and platen load with velocity limit)
    evaluated on the recorded states, and the recorded post acceleration is
    the post velocity's change over the step."""
    from drivers.sim.actuator import load_flow_factor
    from drivers.sim.suspension import GRAVITY_M_S2, suspension_tension_deviation

    settings = {
        **QUIET,
        "suspension": {"friction_n": 1500.0, "rebound_ratio": 2.5, "progression": 2.0},
    }
    plant = SimulatedRig(rig, settings)
    n = 3000
    h = 1.0 / rig.sample_rate_hz
    t = np.arange(n) * h
    cmds = np.column_stack([0.02 * np.sin(2 * np.pi * 3.1 * t), 0.015 * np.sin(2 * np.pi * 9 * t)])
    rows = plant._advance(cmds.tolist(), n, (False, False), (1.0, 1.0)).copy()
    u, s = rows[:, :11], rows[:, 11:]
    tp = plant.trailer
    x, p, w2, w3, xd, pd, w2d, w3d, a2, a3, q2, q3, g2, g3 = s.T
    lev = tp.lever
    d = np.column_stack([x + lev[0] * p, x + lev[1] * p - w2, x + lev[2] * p - w3])
    dd = np.column_stack([xd + lev[0] * pd, xd + lev[1] * pd - w2d, xd + lev[2] * pd - w3d])
    expected = suspension_tension_deviation(
        d + 0.5 * h * dd, dd, tp.spring_n_m, tp.damper_n_s_m, plant.settings.suspension
    )
    np.testing.assert_allclose(u[1:, 2:5], expected[1:], rtol=1e-9, atol=1e-6)
    # post velocity: valve flow times the load-flow factor at the wheel force
    # (with the previous step's correction in the tyre damper) plus the platen's
    # weight and inertia (the valve flow's rate), then limited
    cap = plant.settings.actuator.force_capacity_n
    platen = plant.settings.actuator.platen_masses_kg
    for j, (a, w, wd, q, g) in enumerate(((a2, w2, w2d, q2, g2), (a3, w3, w3d, q3, g3))):
        dv_prev = u[:-1, 7 + j]
        wheel = (
            tp.static_tyre_n[j]
            + tp.tyre_n_m[j] * (a[1:] - w[1:])
            + tp.tyre_n_s_m[j] * (q[1:] + dv_prev - wd[1:])
        )
        piston = np.maximum(wheel, 0.0) + platen[j] * (GRAVITY_M_S2 + g[1:])
        static = tp.static_tyre_n[j] + platen[j] * GRAVITY_M_S2
        v = q[1:] * load_flow_factor(q[1:], piston, cap, static, cap)
        v = np.clip(v, -plant.velocity_limit_m_s[j], plant.velocity_limit_m_s[j])
        np.testing.assert_allclose(q[1:] + u[1:, 7 + j], v, rtol=1e-9, atol=1e-12)
        assert np.abs(u[1:, 7 + j]).max() > 1e-4  # the load really changed the flow
        velocity = q + u[:, 7 + j]
        np.testing.assert_allclose(u[1:, 9 + j], np.diff(velocity) / h, rtol=1e-9, atol=1e-9)
    assert np.abs(expected).max() > 1e3  # and the suspension was really nonlinear


def test_long_block_same_as_short_blocks_and_bounded_buffer(rig):
    n = 10000
    sp = np.zeros((n, 2))
    sp[:, 0] = 0.003 * np.sin(2 * np.pi * 1.7 * np.arange(n) / rig.sample_rate_hz)
    one = SimulatedRig(rig)
    whole = run(one, sp)
    many = SimulatedRig(rig)
    parts = np.vstack([run(many, sp[k : k + 999]) for k in range(0, n, 999)])
    assert np.array_equal(whole, parts)
    assert one._flat.nbytes < 2_000_000  # segments, not one row per sample of the drive


@pytest.mark.parametrize("delay_s", [0.0, 0.002, 0.005])
def test_transport_delay(rig, delay_s):
    """A command sent with sample 10 moves the post first in the reading
    1 + delay samples later (the reading precedes the command in a cycle)."""
    plant = SimulatedRig(rig, {**QUIET, "actuator": {"delay_s": delay_s}})
    sp = np.zeros((40, 2))
    sp[10:, 1] = 0.001
    pos = run(plant, sp)[:, col(rig, "rear_actuator")]
    first = 10 + 1 + round(delay_s * rig.sample_rate_hz)
    assert np.all(pos[:first] == 0.0)
    assert pos[first] > 0.0


def test_wheel_force_never_pulls_when_the_velocity_limit_clips(rig):
    """Regression: with the post clipped by its velocity limit, the tyre force
    used for lift-off must follow the clipped position (the load cell read -900 N
    before the platen's inertia was in it; the true tyre force is checked now)."""
    fs = 256.0
    r = rig.model_copy(update={"sample_rate_hz": fs})
    rng = np.random.default_rng(5)
    n = int(20 * fs)
    spec = np.fft.rfft(rng.standard_normal((n, 2)), axis=0)
    f = np.fft.rfftfreq(n, 1 / fs)
    spec[(f < 0.5) | (f > 40.0)] = 0.0
    sp = np.fft.irfft(spec, n, axis=0)
    sp *= 0.012 / sp.std(axis=0)
    r, truth = with_tyre_channels(r)
    plant = SimulatedRig(r, {**QUIET, "sensors": truth})
    values = run(plant, sp)
    speed = np.abs(np.diff(values[:, col(r, "middle_actuator")])) * fs
    assert speed.max() == pytest.approx(r.actuators[0].velocity_m_s, rel=1e-6)  # it clipped
    for name in ("middle_tyre", "rear_tyre"):
        assert values[:, col(r, name)].min() > -1e-6
