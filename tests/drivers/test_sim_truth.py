"""The simulated rig's own vehicle truth (``driver.settings.vehicle``) and the
dampers' condition (``suspension.damping_scale``): the truth's parameters and
modes move as the scale factors say, computed with rigctl's vehicle models
(:mod:`rigctl.vehicle`) from a vehicle scaled by hand here, and the configured
vehicle stays what rigctl is told."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.sim.plant import SimulatedRig
from drivers.sim.settings import parse_settings
from rigctl.config import ChannelConfig, VehicleConfig, load_rig_config
from rigctl.errors import ConfigError
from rigctl.vehicle.model import PitchPlaneModel
from rigctl.vehicle.onrig import RigVehicleModel

QUIET = {"noise": False, "default_bits": 0}
F_HZ = np.array([0.3, 1.0, 1.6, 2.0, 2.6, 4.0, 8.0, 11.0, 13.0, 20.0])
SCALES = {
    "stiffness_scale": (1.3, 0.85, 1.15),
    "mass_scale": 1.1,
    "inertia_ratio_scale": 0.7,
    "damping_lambda_scale": 1.5,
    "unsprung_mass_scale": 0.9,
    "tyre_stiffness_scale": 1.2,
}


@pytest.fixture
def rig():
    return load_rig_config(env={})


def scaled_by_hand(v: VehicleConfig, s: dict) -> VehicleConfig:
    """The vehicle the scales describe: k_i (N/m) times the stiffness scale, m
    times the mass scale, so k_i/m = k_i/m * s_k / s_m; I_r, lambda, the
    unsprung masses and the tyres each times their own."""
    ks = np.broadcast_to(np.asarray(s.get("stiffness_scale", 1.0), dtype=float), (3,))
    ms = s.get("mass_scale", 1.0)
    return VehicleConfig(
        **{
            **v.model_dump(),
            "mass_kg": v.mass_kg * ms,
            "inertia_ratio": v.inertia_ratio * s.get("inertia_ratio_scale", 1.0),
            "stiffness_per_mass": tuple(
                float(k) * float(f) / ms for k, f in zip(v.stiffness_per_mass, ks, strict=True)
            ),
            "damping_lambda_s": v.damping_lambda_s * s.get("damping_lambda_scale", 1.0),
            "unsprung_mass_kg": tuple(
                x * s.get("unsprung_mass_scale", 1.0) for x in v.unsprung_mass_kg
            ),
            "tyre_stiffness_n_m": tuple(
                x * s.get("tyre_stiffness_scale", 1.0) for x in v.tyre_stiffness_n_m
            ),
        }
    )


def sim_post_response(plant: SimulatedRig, f_hz: np.ndarray) -> np.ndarray:
    """Deflections per post position (3, 2, f) from the sim's continuous model."""
    a, b = plant.a_cont, plant.b_cont
    n_in = b.shape[1]
    c, d = plant.linear.readings[:, n_in:], plant.linear.readings[:, :n_in]
    names = [ch.name for ch in plant.rig.channels]
    rows = [names.index(f"{x}_lvdt") for x in ("front", "middle", "rear")]
    posts = [names.index(f"{x}_actuator") for x in ("middle", "rear")]
    out = np.empty((3, 2, f_hz.size), dtype=complex)
    for k, f in enumerate(f_hz):
        full = c @ np.linalg.solve(2j * np.pi * f * np.eye(a.shape[0]) - a, b) + d
        for j in range(2):
            out[:, j, k] = full[rows, j] / full[posts[j], j]
    return out


def body_modes(plant: SimulatedRig) -> tuple[np.ndarray, np.ndarray]:
    """Natural frequencies (Hz) and damping ratios of the two lowest modes of
    the trailer with the posts held (the sim's linearised suspension modes)."""
    ev = np.linalg.eigvals(plant.a_cont[:8, :8])
    ev = ev[ev.imag > 0]
    ev = ev[np.argsort(np.abs(ev))][:2]
    return np.abs(ev) / (2 * np.pi), -ev.real / np.abs(ev)


def test_scaled_truth_parameters(rig):
    plant = SimulatedRig(rig, {**QUIET, "vehicle": SCALES})
    v = rig.vehicle
    k = v.mass_kg * np.asarray(v.stiffness_per_mass)
    tp = plant.trailer
    np.testing.assert_allclose(tp.spring_n_m, k * np.array([1.3, 0.85, 1.15]), rtol=1e-12)
    assert tp.mass_kg == pytest.approx(1.1 * v.mass_kg)
    assert tp.inertia_ratio == pytest.approx(0.7 * v.inertia_ratio)
    np.testing.assert_allclose(tp.damper_n_s_m, 1.5 * v.damping_lambda_s * tp.spring_n_m)
    np.testing.assert_allclose(tp.unsprung_kg, 0.9 * np.asarray(v.unsprung_mass_kg[1:]))
    np.testing.assert_allclose(tp.tyre_n_m, 1.2 * np.asarray(v.tyre_stiffness_n_m[1:]))
    # the statics follow the truth: the stand and the posts carry its weight
    weight = (1.1 * v.mass_kg + 0.9 * sum(v.unsprung_mass_kg)) * 9.80665
    assert tp.static_stand_n + tp.static_tyre_n.sum() == pytest.approx(weight, rel=1e-12)
    np.testing.assert_allclose(plant.linear.static[[3, 4]], tp.static_tyre_n)  # the load cells
    # what rigctl is told does not change
    assert plant.rig.vehicle == v
    assert plant.vehicle.name.endswith("(sim truth)")


def test_truth_response_is_the_scaled_vehicles(rig):
    """The sim's deflection-per-post response equals rigctl's on-rig model of
    the vehicle scaled by hand, and is far from the configured vehicle's."""
    plant = SimulatedRig(rig, {**QUIET, "vehicle": SCALES})
    got = sim_post_response(plant, F_HZ)
    want = RigVehicleModel.from_config(scaled_by_hand(rig.vehicle, SCALES)).post_response(F_HZ)
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-12)
    told = RigVehicleModel.from_config(rig.vehicle).post_response(F_HZ)
    assert np.abs(got - told).max() > 0.2 * np.abs(told).max()


@pytest.mark.parametrize(
    "scales",
    [
        {"stiffness_scale": 1.3, "inertia_ratio_scale": 1.3},
        {"stiffness_scale": 0.7, "inertia_ratio_scale": 1.3},
        {"stiffness_scale": (0.85, 1.3, 0.7), "inertia_ratio_scale": 0.85, "mass_scale": 1.15},
        {"damping_lambda_scale": 2.0},
    ],
)
def test_body_modes_move_as_the_pitch_plane_model_predicts(rig, scales):
    """On near-rigid tyres the sim's suspension modes are the paper's
    pitch-plane modes (rigctl.vehicle.model) of the scaled vehicle: frequencies
    and damping ratios lambda*w/2. (The tyres 1000 times stiffer need a 50 us
    step for the explicit lift-off.)"""
    v = rig.vehicle.model_dump()
    v["tyre_stiffness_n_m"] = tuple(1000.0 * x for x in v["tyre_stiffness_n_m"])
    stiff = VehicleConfig(**v)
    plant = SimulatedRig(
        rig, {**QUIET, "internal_rate_hz": 20000.0, "vehicle": {"override": v, **scales}}
    )
    f, zeta = body_modes(plant)
    modes = PitchPlaneModel.from_config(scaled_by_hand(stiff, scales)).modes()
    np.testing.assert_allclose(f, modes.frequencies_hz, rtol=2e-3)
    np.testing.assert_allclose(zeta, modes.damping_ratios, rtol=5e-3)
    base = PitchPlaneModel.from_config(stiff).modes()
    moved = np.r_[f / base.frequencies_hz, zeta / base.damping_ratios] - 1
    assert np.abs(moved).max() > 0.05  # they really moved


def test_tyre_too_stiff_for_the_step_is_refused(rig):
    v = rig.vehicle.model_dump()
    v["tyre_stiffness_n_m"] = tuple(1000.0 * x for x in v["tyre_stiffness_n_m"])
    with pytest.raises(
        ConfigError,
        match=r"middle tyre .* too stiff .*internal_rate_hz to at "
        r"least \d+ Hz",
    ):
        SimulatedRig(rig, {"vehicle": {"override": v}})


@pytest.mark.parametrize("scale", [0.0, 0.5, 2.0])
def test_damping_scale_scales_the_mode_damping(rig, scale):
    """The dampers' condition multiplies every damper: the suspension modes'
    damping ratios scale with it (0: only the tyres' damping is left, nearly
    nothing on near-rigid tyres), the frequencies do not move."""
    v = rig.vehicle.model_dump()
    v["tyre_stiffness_n_m"] = tuple(1000.0 * x for x in v["tyre_stiffness_n_m"])
    base = {**QUIET, "internal_rate_hz": 20000.0, "vehicle": {"override": v}}
    f0, z0 = body_modes(SimulatedRig(rig, base))
    plant = SimulatedRig(rig, {**base, "suspension": {"damping_scale": scale}})
    f, z = body_modes(plant)
    np.testing.assert_allclose(z, scale * z0, rtol=1e-2, atol=1e-5)
    np.testing.assert_allclose(f, f0, rtol=1e-3)
    np.testing.assert_allclose(
        plant.trailer.damper_n_s_m, scale * SimulatedRig(rig, base).trailer.damper_n_s_m
    )


def test_dampers_disconnected_friction_stays(rig):
    """The damper-disabled bounce run: a pulse on the middle post, then the
    body rings down by the tyres alone; with Coulomb friction it still decays
    (the friction is in the suspension, not in the damper)."""
    fs = rig.sample_rate_hz
    n = int(8 * fs)
    t = np.arange(n) / fs
    sp = np.zeros((n, 2))
    sp[:, 0] = 0.01 * np.exp(-(((t - 0.3) / 0.05) ** 2))
    ring = {}
    for label, sus in (
        ("dampers", {}),
        ("none", {"damping_scale": 0.0}),
        ("friction", {"damping_scale": 0.0, "friction_n": 1000.0}),
    ):
        plant = SimulatedRig(rig, {**QUIET, "suspension": {"rebound_ratio": 1.0, **sus}})
        values = np.empty((n, plant.n_channels))
        plant.run_block(sp, True, values, np.empty(n))
        lvdt = values[:, [c.name for c in rig.channels].index("front_lvdt")]
        ring[label] = np.ptp(lvdt[int(5 * fs) :]) / np.ptp(lvdt[int(1 * fs) : int(2 * fs)])
    assert ring["none"] > 0.5  # hardly decays in 4 s without dampers
    assert ring["dampers"] < 0.2
    assert ring["friction"] < 0.7 * ring["none"]


def test_stiffer_less_damped_suspension_raises_the_dlc(rig):
    """The same random post motion: a 30% stiffer, half-damped suspension gives
    a larger dynamic load coefficient (std / mean of the true tyre force)."""
    extra = [
        ChannelConfig(name=f"{a}_tyre", unit="N", kind="load", range=(-5e5, 5e5))
        for a in ("middle", "rear")
    ]
    r = rig.model_copy(update={"channels": [*rig.channels, *extra]})
    truth = {f"{a}_tyre": {"measures": "tyre_force"} for a in ("middle", "rear")}
    fs = r.sample_rate_hz
    n = int(30 * fs)
    rng = np.random.default_rng(3)
    spec = np.fft.rfft(rng.standard_normal((n, 2)), axis=0)
    f = np.fft.rfftfreq(n, 1 / fs)
    spec[(f < 0.5) | (f > 20.0)] = 0.0
    sp = np.fft.irfft(spec, n, axis=0)
    sp *= 0.003 / sp.std(axis=0)
    dlc = {}
    for label, extra_settings in (
        ("nominal", {}),
        ("harsh", {"vehicle": {"stiffness_scale": 1.3}, "suspension": {"damping_scale": 0.5}}),
    ):
        plant = SimulatedRig(r, {**QUIET, "sensors": truth, **extra_settings})
        values = np.empty((n, plant.n_channels))
        plant.run_block(sp, True, values, np.empty(n))
        tyre = values[int(3 * fs) :, -2:]
        dlc[label] = tyre.std(axis=0) / tyre.mean(axis=0)
    assert np.all(dlc["harsh"] > 1.05 * dlc["nominal"])


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"vehicle": {"stiffness_scale": 5.0}}, r"stiffness scale factors must lie in \[0.25, 4\]"),
        ({"vehicle": {"stiffness_scale": [1.0, 1.0, 0.1]}}, r"got 0.1"),
        ({"vehicle": {"mass_scale": 0.0}}, r"vehicle.mass_scale"),
        ({"vehicle": {"override": {"alpha": 0.5, "gamma": 0.4}}}, r"alpha \+ gamma must equal 1"),
        ({"vehicle": {"stifness_scale": 1.1}}, r"vehicle.stifness_scale: Extra inputs"),
        ({"suspension": {"damping_scale": -1}}, r"suspension.damping_scale"),
    ],
)
def test_bad_truth_settings(settings, match):
    with pytest.raises(ConfigError, match=match):
        parse_settings(settings)
