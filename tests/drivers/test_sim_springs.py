"""Spring laws and bump stops of the simulated suspensions: the force-deflection
curves against their formulas (written here from the physics, not from the
code), their linear limit, the plant's static equilibrium on a raised post
against an independent nonlinear static solve, and the stability of stiff
stops without dampers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import fsolve

from drivers.sim.plant import SimulatedRig
from drivers.sim.settings import SuspensionSettings
from drivers.sim.springs import spring_tension, spring_tension_deviation, stop_force
from rigctl.config import load_rig_config

QUIET = {"noise": False, "default_bits": 0}
K = 8.5e5  # N/m, about the default trailer's axle stiffness


@pytest.fixture
def rig():
    return load_rig_config(env={})


def col(rig, name: str) -> int:
    return [c.name for c in rig.channels].index(name)


def run(plant: SimulatedRig, setpoints: np.ndarray) -> np.ndarray:
    values = np.empty((setpoints.shape[0], plant.n_channels))
    plant.run_block(setpoints, True, values, np.empty(setpoints.shape[0]))
    return values


# ------------------------------------------------- the laws, written from the physics


def air_tension(d, k, h, n, area=0.06):
    """Air spring from the gas law: volume V = A*(h + d), p*V^n constant, the
    absolute static pressure from the stiffness at rest (dF/dd = n*p0*A/h)."""
    p0 = k * h / (n * area)
    v0 = area * h
    p = p0 * (v0 / (area * (h + d))) ** n
    return area * (p0 - p)  # the force drop is the tension gained


def stop_expected(p, ks, onset):
    """A rubber stop whose stiffness rises linearly over ``onset``, then stays."""
    p = np.maximum(p, 0.0)
    if onset == 0:
        return ks * p
    # integral of the stiffness ks*min(x/onset, 1) from 0 to p
    return np.where(p < onset, ks * p**2 / (2 * onset), ks * onset / 2 + ks * (p - onset))


def test_cubic_law_formula():
    s = SuspensionSettings(spring_law="cubic", progression=1.5, reference_m=0.08)
    d = np.linspace(-0.1, 0.1, 41)
    np.testing.assert_allclose(
        spring_tension(d, K, s), K * d * (1 + 1.5 * (d / 0.08) ** 2), rtol=1e-12
    )
    np.testing.assert_allclose(spring_tension(d, K, s), -spring_tension(-d, K, s))  # odd


def test_air_law_is_the_polytropic_gas_column():
    s = SuspensionSettings(spring_law="air", air_height_m=0.25, polytropic_index=1.3)
    d = np.linspace(-0.15, 0.15, 61)  # down to 60% of the column compressed
    np.testing.assert_allclose(
        spring_tension(d, K, s), air_tension(d, K, 0.25, 1.3), rtol=1e-10, atol=1e-6
    )
    # harder in bump than in rebound (the cubic is symmetric)
    t = spring_tension(np.array([-0.07, 0.07]), K, s)
    assert -t[0] > 1.4 * K * 0.07 and t[1] < 0.8 * K * 0.07
    # isothermal is softer than adiabatic in bump at the same stiffness at rest
    iso = SuspensionSettings(spring_law="air", air_height_m=0.25, polytropic_index=1.0)
    assert -spring_tension(-0.07, K, iso) < -t[0]


def test_air_law_follows_its_tangent_when_deeply_compressed():
    s = SuspensionSettings(spring_law="air", air_height_m=0.1, polytropic_index=1.4)
    knee = -0.075  # 1 + d/h = 0.25
    slope = K * 0.25**-2.4
    d = np.array([knee - 0.05, knee - 0.02])
    np.testing.assert_allclose(
        spring_tension(d, K, s), air_tension(knee, K, 0.1, 1.4) + slope * (d - knee), rtol=1e-12
    )
    eps = 1e-7
    left = spring_tension(knee - eps, K, s)
    right = spring_tension(knee + eps, K, s)
    assert (right - left) / (2 * eps) == pytest.approx(slope, rel=1e-5)  # C1 at the knee
    assert np.isfinite(spring_tension(-0.2, K, s))  # past the column's length: no singularity


@pytest.mark.parametrize("onset", [0.0, 0.01])
def test_stops_formula_and_continuity(onset):
    s = SuspensionSettings(
        spring_law="linear",
        bump_clearance_m=0.04,
        rebound_clearance_m=0.06,
        stop_stiffness_n_m=3e6,
        stop_onset_m=onset,
    )
    d = np.linspace(-0.1, 0.1, 201)
    expected = K * d - stop_expected(-0.04 - d, 3e6, onset) + stop_expected(d - 0.06, 3e6, onset)
    np.testing.assert_allclose(spring_tension(d, K, s), expected, rtol=1e-12, atol=1e-9)
    free = (d > -0.04) & (d < 0.06)
    np.testing.assert_allclose(spring_tension_deviation(d[free], K, s), 0.0, atol=1e-9)
    if onset:  # soft onset: the stiffness builds up continuously
        p = np.array([onset - 1e-8, onset + 1e-8])
        slope = np.diff(stop_force(p, s)) / 2e-8
        assert slope[0] == pytest.approx(3e6, rel=1e-4)
        assert stop_force(1e-4, s) == pytest.approx(3e6 * 1e-8 / (2 * onset))


@pytest.mark.parametrize(
    "settings",
    [
        {"spring_law": "cubic"},
        {"spring_law": "cubic", "progression": 3.0, "reference_m": 0.05},
        {"spring_law": "air"},
        {"spring_law": "air", "air_height_m": 0.1, "polytropic_index": 1.4},
        {"spring_law": "linear", "bump_clearance_m": 0.02, "rebound_clearance_m": 0.02},
    ],
)
def test_linear_limit_at_small_deflection(settings):
    """Every law has the vehicle's stiffness at rest; its deviation from the
    linear spring is of second order (air: ``-k*(n+1)*d^2/(2h)``, the Taylor
    term of the gas law) or third order (cubic: ``k*p*d^3/r^2``) in d."""
    s = SuspensionSettings(**settings)
    eps = 1e-6
    slope = (spring_tension(eps, K, s) - spring_tension(-eps, K, s)) / (2 * eps)
    assert slope == pytest.approx(K, rel=1e-6)
    for d in (1e-4, -1e-4):
        dev = spring_tension_deviation(d, K, s)
        if s.spring_law == "air":
            n, h = s.polytropic_index, s.air_height_m
            assert dev == pytest.approx(-K * (n + 1) * d**2 / (2 * h), rel=2e-3)
        elif s.spring_law == "cubic":
            assert dev == pytest.approx(K * s.progression * d**3 / s.reference_m**2, rel=1e-6)
        else:
            assert dev == 0.0
        assert abs(dev) < 2e-3 * K * abs(d)  # the linear spring to 0.2% at 0.1 mm


# ----------------------------------------------------- the plant's static equilibrium


def static_solve(plant: SimulatedRig, posts: np.ndarray, tension) -> np.ndarray:
    """Deflections (3,) of the trailer at rest on posts raised by ``posts`` (m),
    from the force balances with the spring law ``tension(d, k)`` and linear
    tyres (no damper or friction at rest)."""
    v = plant.vehicle
    k = v.mass_kg * np.asarray(v.stiffness_per_mass)
    kt = np.asarray(v.tyre_stiffness_n_m)[1:]
    lever = np.array([-v.alpha, v.beta, v.gamma])

    def deflections(q):
        x, p, w2, w3 = q
        return np.array([x + lever[0] * p, x + lever[1] * p - w2, x + lever[2] * p - w3])

    def balance(q):
        t = np.array([tension(di, ki) for di, ki in zip(deflections(q), k, strict=True)])
        return np.array(
            [
                -t.sum() / k[0],
                -(lever * t).sum() / k[0],
                (t[1] + kt[0] * (posts[0] - q[2])) / k[0],
                (t[2] + kt[1] * (posts[1] - q[3])) / k[0],
            ]
        )

    q = fsolve(balance, np.array([posts.mean(), 0.0, *posts]), xtol=1e-13)
    assert np.abs(balance(q)).max() < 1e-10
    return deflections(q)


LAWS = {
    "cubic": (
        {"spring_law": "cubic", "progression": 2.0},
        lambda d, k: k * d * (1 + 2.0 * (d / 0.1) ** 2),
    ),
    "air": ({"spring_law": "air", "air_height_m": 0.2}, lambda d, k: air_tension(d, k, 0.2, 1.3)),
    "stops": (
        {
            "spring_law": "linear",
            "bump_clearance_m": 0.02,
            "rebound_clearance_m": 0.015,
            "stop_stiffness_n_m": 2e6,
            "stop_onset_m": 0.005,
        },
        lambda d, k: (
            k * d - stop_expected(-0.02 - d, 2e6, 0.005) + stop_expected(d - 0.015, 2e6, 0.005)
        ),
    ),
}


@pytest.mark.parametrize("law", list(LAWS))
def test_static_deflections_on_raised_posts(rig, law):
    """The middle post raised 60 mm and the rear lowered 30 mm, slowly, then
    held: the LVDTs settle where the nonlinear static balance puts them (and
    far from where linear springs would)."""
    settings, tension = LAWS[law]
    fs = rig.sample_rate_hz
    plant = SimulatedRig(rig, {**QUIET, "suspension": settings})
    posts = np.array([0.06, -0.03])
    n, ramp = int(16 * fs), int(3 * fs)
    shape = 0.5 * (1 - np.cos(np.pi * np.arange(ramp) / ramp))
    sp = np.tile(posts, (n, 1))
    sp[:ramp] = shape[:, None] * posts
    end = run(plant, sp)[-1]
    got = np.array([end[col(rig, f"{a}_lvdt")] for a in ("front", "middle", "rear")])
    want = static_solve(plant, posts, tension)
    np.testing.assert_allclose(got, want, rtol=3e-3, atol=2e-5)
    linear = static_solve(plant, posts, lambda d, k: k * d)
    assert np.abs(want - linear).max() > 2e-3  # the law really mattered here


def test_small_motion_matches_the_linear_law(rig):
    """A 0.2 mm multisine: the air law and far-away stops respond as linear
    springs (to 0.5% of the response), and stops never touched change nothing."""
    fs = rig.sample_rate_hz
    n = int(6 * fs)
    t = np.arange(n) / fs
    sp = np.column_stack([2e-4 * np.sin(2 * np.pi * 1.7 * t), 2e-4 * np.sin(2 * np.pi * 2.3 * t)])
    base = {**QUIET, "suspension": {"spring_law": "linear", "rebound_ratio": 1.0}}
    lvdts = [col(rig, f"{a}_lvdt") for a in ("front", "middle", "rear")]
    ref = run(SimulatedRig(rig, base), sp)[:, lvdts]
    air = run(
        SimulatedRig(rig, {**QUIET, "suspension": {"spring_law": "air", "rebound_ratio": 1.0}}), sp
    )[:, lvdts]
    assert np.abs(air - ref).max() < 5e-3 * np.abs(ref).max()
    assert np.abs(air - ref).max() > 0  # but it is the air law
    far = {
        **QUIET,
        "suspension": {
            "spring_law": "linear",
            "rebound_ratio": 1.0,
            "bump_clearance_m": 0.05,
            "rebound_clearance_m": 0.05,
        },
    }
    np.testing.assert_array_equal(run(SimulatedRig(rig, far), sp)[:, lvdts], ref)


def test_stiff_stops_without_dampers_stay_stable(rig):
    """Stops 60 times stiffer than the springs, dampers disconnected, no tyre
    damping: after a hard pulse into the stops the axles ring on them, the
    energy moving between the modes but not growing. The spring force is held
    over each step from the mid-step deflection; held from the step's start
    (patched in below) it pumps ~ks*h/2 = 25 kN s/m of negative damping into
    the 800 kg axle and the rig runs away within a second."""
    v = rig.vehicle.model_dump()
    v["tyre_damping_n_s_m"] = (0.0, 0.0, 0.0)
    settings = {
        **QUIET,
        "vehicle": {"override": v},
        "suspension": {
            "spring_law": "linear",
            "damping_scale": 0.0,
            "rebound_ratio": 1.0,
            "bump_clearance_m": 0.003,
            "rebound_clearance_m": 0.003,
            "stop_stiffness_n_m": 5e7,
            "stop_onset_m": 0.0,
        },
    }
    fs = rig.sample_rate_hz
    n = int(12 * fs)
    t = np.arange(n) / fs
    sp = np.zeros((n, 2))
    sp[:, 0] = 0.02 * np.exp(-(((t - 0.3) / 0.03) ** 2))
    lvdt = run(SimulatedRig(rig, settings), sp)[:, col(rig, "middle_lvdt")]
    early = np.abs(lvdt[int(0.5 * fs) : int(3 * fs)]).max()
    late = np.abs(lvdt[int(8 * fs) :]).max()
    assert early > 0.004  # it rang on the stops (3 mm away)
    assert np.all(np.isfinite(lvdt))
    assert late < 1.25 * early
    start_of_step = SimulatedRig(rig, settings)
    consts = list(start_of_step._consts)
    assert consts[3] == pytest.approx(0.5 / fs)  # the mid-step prediction's h/2
    consts[3] = 0.0
    start_of_step._consts = tuple(consts)
    runaway = run(start_of_step, sp[: int(2 * fs)])[:, col(rig, "middle_lvdt")]
    assert np.abs(runaway).max() > 0.1  # into the LVDT's range limit


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"spring_law": "leaf"}, r"suspension.spring_law"),
        (
            {"spring_law": "air", "progression": 2.0},
            r"progression do not apply to spring_law='air'",
        ),
        (
            {"spring_law": "cubic", "air_height_m": 0.3},
            r"air_height_m do not apply to spring_law='cubic'",
        ),
        ({"stop_stiffness_n_m": 1e6}, r"stop_stiffness_n_m set without a stop"),
        ({"bump_clearance_m": 0.0}, r"suspension.bump_clearance_m"),
        ({"spring_law": "air", "polytropic_index": 1.6}, r"suspension.polytropic_index"),
    ],
)
def test_bad_spring_settings(rig, settings, match):
    from rigctl.errors import ConfigError

    with pytest.raises(ConfigError, match=match):
        SimulatedRig(rig, {"suspension": settings})


def test_spring_settings_the_rig_cannot_carry(rig):
    from rigctl.errors import ConfigError

    # P0 = k*h/n below the static suspension force F0: a negative gauge pressure;
    # the shortest column that carries the load is n*F0/k on the worst axle
    tp = SimulatedRig(rig).trailer
    need = float(np.max(1.3 * tp.static_suspension_n / tp.spring_n_m))
    assert 0.08 < need < 0.12
    with pytest.raises(
        ConfigError, match=rf"gauge pressure below zero .* air_height_m must exceed {need:.3g} m"
    ):
        SimulatedRig(rig, {"suspension": {"spring_law": "air", "air_height_m": 0.06}})
    with pytest.raises(
        ConfigError,
        match=r"stop_stiffness_n_m=5e\+08 N/m is too stiff for a "
        r"1 ms step on a 800 kg axle",
    ):
        SimulatedRig(rig, {"suspension": {"bump_clearance_m": 0.05, "stop_stiffness_n_m": 5e8}})
    # at a finer step it is fine; and the linear model has no stops to check
    SimulatedRig(
        rig,
        {
            "internal_rate_hz": 4000.0,
            "suspension": {"bump_clearance_m": 0.05, "stop_stiffness_n_m": 5e8},
        },
    )
    SimulatedRig(
        rig,
        {"nonlinear": False, "suspension": {"bump_clearance_m": 0.05, "stop_stiffness_n_m": 5e8}},
    )
