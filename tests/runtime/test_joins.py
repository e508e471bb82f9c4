"""The commanded sequence as played: joins of the ramps with the drive's ends,
the ``"ramp"`` join policy, and the trip ramp from a moving setpoint.

Every check of a commanded sequence here is computed independently of the
project's checking code: first and second differences of the setpoints,
times fs and fs^2, against the actuator limits of the default rig (stroke
+/- 0.1 m about 0, 1 m/s, 60 m/s^2, 1 kHz).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rig_double import LagRig
from test_loop import Collect

from drivers.base import State, Status
from rigctl.config import load_rig_config
from rigctl.dsp.filtering import fade_ends, raised_cosine
from rigctl.errors import DriveJoinError, DriveLimitError, InputError
from rigctl.runtime.loop import DriveLoop, VirtualClock
from rigctl.runtime.play import play_drive
from rigctl.runtime.safety import build_program, stop_segment, trip_ramp
from rigctl.signals import TimeHistory

FS = 1000.0
V_MAX, A_MAX, STROKE = 1.0, 60.0, 0.1
NAMES = ["middle_drive", "rear_drive"]


def velocity(sp, fs=FS):
    return np.diff(sp, axis=0) * fs


def acceleration(sp, fs=FS):
    return np.diff(sp, 2, axis=0) * fs * fs


def assert_within_limits(sp, v_max=V_MAX, a_max=A_MAX, fs=FS):
    """The whole sequence within the velocity and acceleration limits."""
    v = np.abs(velocity(sp, fs)).max()
    a = np.abs(acceleration(sp, fs)).max()
    assert v <= v_max * (1 + 1e-9), f"commanded velocity {v} m/s > {v_max}"
    assert a <= a_max * (1 + 1e-9), f"commanded acceleration {a} m/s^2 > {a_max}"


def moving_drive(v_start=0.5, v_end=0.5, half_periods=32):
    """A drive within every per-sample limit whose start and end move at
    about ``v_start`` and ``v_end`` (m/s, one speed for both moving ends): a
    sine from a zero crossing to a zero crossing, faded to rest over a
    quarter of its length at an end whose speed is 0."""
    v = max(v_start, v_end)
    amp = max(0.01, v * v / 50.0)  # peak acceleration v^2 / amp <= 50 m/s^2
    w = v / amp
    n = round(half_periods * np.pi / w * FS) + 1
    x = amp * np.sin(w * np.arange(n) / FS)
    fade = raised_cosine(n // 4)
    if v_start == 0:
        x[: n // 4] *= fade
    if v_end == 0:
        x[-(n // 4) :] *= fade[::-1]
    return TimeHistory(FS, NAMES, np.c_[x, -0.5 * x], {"source": "test"})


# ---------------------------------------------------------------- stop segment

# The default rig, read once: the property tests below do not change it.
RIG = load_rig_config(env={})
ACT = RIG.actuators[0]


def fastest_stop_distance(v, a_max=A_MAX, fs=FS):
    """The least distance (m) a sequence leaving at v can travel before rest
    when its velocity may change by at most a_max / fs per sample."""
    step = a_max / fs
    j = np.arange(1, math.ceil(abs(v) / step) + 1)
    return float(np.clip(abs(v) - j * step, 0, None).sum() / fs)


@settings(max_examples=300, deadline=None)
@given(
    position=st.floats(-STROKE, STROKE),
    v=st.floats(-V_MAX, V_MAX),
    a0=st.one_of(st.none(), st.floats(-A_MAX, A_MAX)),
)
def test_stop_segment_matches_the_join_ends_at_rest_within_limits(position, v, a0):
    seg = stop_segment(position, v, ACT, FS, acceleration=a0)
    # The drive's last samples: position reached at velocity v (and acceleration a0).
    a_prev = 0.0 if a0 is None else a0
    x1 = position - v / FS
    x2 = 2 * x1 - position + a_prev / FS**2
    seq = np.r_[x2, x1, position, seg]
    if v == 0:
        assert seg.size == 0
        return
    # position and velocity match at the join: the first step leaves at v
    # (changed by no more than the acceleration limit allows in one sample)
    assert abs((seg[0] - position) * FS - v) <= A_MAX / FS * (1 + 1e-9)
    # at rest at the end: the last two setpoints are equal
    assert seg.size >= 1 and seq[-1] == seq[-2]
    # within the velocity and acceleration limits, the join included (the
    # synthetic x2 only sets the drive's own end acceleration: no velocity check)
    assert np.abs(velocity(seq[1:])).max() <= V_MAX * (1 + 1e-9)
    assert np.abs(acceleration(seq)).max() <= A_MAX * (1 + 1e-9)
    # within the stroke, or else even the fastest possible stop leaves it
    if np.abs(seg).max() > STROKE:
        assert abs(position + math.copysign(fastest_stop_distance(v), v)) > STROKE - 1e-12
    # never further than a smooth stop needs: 0.94 v^2 / a_max (+ one sample)
    travel = np.abs(seg - position).max()
    limit = 1.875 / 2 * v * v / A_MAX + abs(v) / FS
    if a0 is None:
        assert travel <= limit * (1 + 1e-9)


def test_stop_segment_matches_the_drive_acceleration_where_it_can(rig_config):
    act = ACT
    v, a0, p = -0.5, 30.0, 0.0
    seg = stop_segment(p, v, act, FS, acceleration=a0)
    x1 = p - v / FS
    x2 = 2 * x1 - p + a0 / FS**2
    a = acceleration(np.r_[x2, x1, p, seg])
    assert a[0] == pytest.approx(a0)  # the drive's own
    assert a[1] == pytest.approx(a0, rel=1e-6)  # the join: continuous, not a jump to 0
    assert np.abs(np.diff(a)).max() * FS < 2e4  # no jerk spike anywhere
    assert_within_limits(np.r_[x2, x1, p, seg])


def test_stop_segment_falls_back_to_the_fastest_stop_near_the_stroke(rig_config):
    act = ACT
    v = 0.9
    smooth = 1.875 / 2 * v * v / A_MAX  # 12.7 mm
    fastest = fastest_stop_distance(v)  # about 6.3 mm
    p = STROKE - (smooth + fastest) / 2
    seg = stop_segment(p, v, act, FS)
    assert np.abs(seg).max() <= STROKE
    assert seg[-1] - p == pytest.approx(fastest, abs=1e-12)
    assert_within_limits(np.r_[p - v / FS, p, seg])


# --------------------------------------------------------------- build_program


def test_moving_end_refused_naming_channel_end_velocity_and_limit(rig_config):
    d = moving_drive(0.0, 0.5)
    with pytest.raises(DriveJoinError) as err:
        build_program(rig_config, d.samples, [0.0, 0.0])
    e = err.value
    assert e.channel == "middle_drive" and e.end == "end"
    assert e.velocity_m_s == pytest.approx(0.5, rel=1e-3)
    assert e.value == pytest.approx(-e.velocity_m_s * FS, rel=1e-2)  # ~ -500 m/s^2
    assert e.limit == A_MAX
    msg = str(e)
    assert "'middle_drive' ends moving at 0.5" in msg and "limit +/-60 m/s^2" in msg
    assert "--join ramp" in msg and "0.06 m/s" in msg
    with pytest.raises(DriveJoinError, match=r"'middle_drive' starts moving at 0\.5") as err:
        build_program(rig_config, moving_drive(0.5, 0.0).samples, [0.0, 0.0])
    assert err.value.end == "start"


@pytest.mark.parametrize(("v", "ok"), [(0.0599, True), (0.0601, False)])
def test_at_rest_rule_is_the_acceleration_limit_over_the_sample_rate(rig_config, v, ok):
    # A drive ending at home moving at v: the ramp out is still, so the join's
    # second difference is exactly -v * fs against the 60 m/s^2 limit.
    rise = np.linspace(0, 1, 101)
    u = np.r_[np.zeros(10), v * rise**3 * (10 - 15 * rise + 6 * rise**2), np.full(50, v)]
    x = np.cumsum(u) / FS
    x -= x[-1]  # at rest at the start, at home at the end, moving at v
    sp = np.c_[x, np.zeros_like(x)]
    if ok:
        prog = build_program(rig_config, sp, [0.0, 0.0])
        assert prog.join_out_rows == 0
        assert_within_limits(prog.setpoints)
    else:
        with pytest.raises(DriveJoinError, match="ends moving"):
            build_program(rig_config, sp, [0.0, 0.0])


def test_join_ramp_program_within_limits_and_drive_unchanged(rig_config):
    d = moving_drive(0.5, 0.5)
    start = [0.03, -0.02]
    prog = build_program(rig_config, d.samples, start, join="ramp")
    sp = prog.setpoints
    assert_within_limits(sp)
    np.testing.assert_array_equal(sp[prog.drive_start : prog.drive_end], d.samples)
    np.testing.assert_array_equal(sp[0], start)
    np.testing.assert_array_equal(sp[-1], [0.0, 0.0])
    assert (np.abs(sp) <= STROKE).all()
    # the joining segments are short: 1.875 v / a_max = 16 ms at 0.5 m/s
    assert 10 <= prog.join_in_rows <= 20 and 10 <= prog.join_out_rows <= 20
    # and they carry the drive's velocity across the joins (not a stop there)
    v = velocity(sp)
    a, b = prog.drive_start, prog.drive_end
    for join, drive_side in ((a - 1, a), (b - 1, b - 2)):
        assert np.abs(v[drive_side]).max() > 0.45
        assert (np.abs(v[join] - v[drive_side]) <= A_MAX / FS * (1 + 1e-9)).all()
    # a drive at rest gets no segment, whatever the policy
    faded = fade_ends(d.samples.copy(), 500)
    rest = build_program(rig_config, faded, start, join="ramp")
    assert rest.join_in_rows == rest.join_out_rows == 0


def test_join_that_would_leave_the_stroke_refused(rig_config):
    # At rest, then up to 0.9 m/s (within 60 m/s^2) and on to 2 mm from the
    # end of the stroke: no stop within the acceleration limit fits (>= 6 mm).
    rise = np.linspace(0, 1, 61)
    u = np.r_[np.zeros(100), 0.9 * rise**3 * (10 - 15 * rise + 6 * rise**2), np.full(20, 0.9)]
    x = np.cumsum(u) / FS
    x += 0.098 - x[-1]
    sp = np.c_[x, np.zeros_like(x)]
    assert_within_limits(sp)
    with pytest.raises(DriveJoinError, match=r"outside home 0 \+/- 0.1 m") as err:
        build_program(rig_config, sp, [0.0, 0.0], join="ramp")
    assert err.value.end == "end" and err.value.channel == "middle_drive"
    assert "ends moving at 0.9 m/s at 0.098 m" in str(err.value)
    # 10 mm from the end it fits (the fastest stop: 6.3 mm)
    prog = build_program(rig_config, sp - 0.008, [0.0, 0.0], join="ramp")
    assert np.abs(prog.setpoints).max() <= STROKE
    assert_within_limits(prog.setpoints)


@pytest.mark.parametrize(("signal", "duration_s"), [("random", 120.0), ("periodic-random", 48.0)])
def test_identification_excitation_joins_at_rest(rig_config, signal, duration_s):
    """identify plays its excitation through play_drive with the default
    "refuse" policy: its raised-cosine tapers must make both ends at rest."""
    from dataclasses import replace

    from rigctl.iteration.identify import IdentifySettings, plan_excitation
    from rigctl.runtime.safety import validate_drive

    s = replace(
        IdentifySettings.from_config(rig_config.iteration.identify),
        signal=signal,
        duration_s=duration_s,
    )
    ex, _ = plan_excitation(rig_config, s)
    prog = build_program(rig_config, validate_drive(rig_config, ex.drive), [0.0, 0.0])
    assert prog.join_in_rows == prog.join_out_rows == 0
    assert_within_limits(prog.setpoints)
    # far from the rule's edge: the ends move at well under a_max / fs = 0.06 m/s
    assert np.abs(velocity(ex.drive.samples[:2])).max() < 1e-3
    assert np.abs(velocity(ex.drive.samples[-2:])).max() < 1e-3


def test_unknown_join_policy(rig_config):
    with pytest.raises(InputError, match="join must be one of refuse, ramp, got 'step'"):
        build_program(rig_config, np.zeros((10, 2)), [0.0, 0.0], join="step")


# ------------------------------------------------------------------ trip ramp


@settings(max_examples=200, deadline=None)
@given(
    position=st.floats(-0.09, 0.09),
    v=st.floats(-V_MAX, V_MAX),
)
def test_trip_ramp_stops_within_limits_and_goes_home(position, v):
    sp = np.array([position, -position / 2])
    prev = sp - np.array([v, -v / 2]) / FS
    ramp = trip_ramp(RIG, sp, prev)
    seq = np.r_[prev[None], sp[None], ramp]
    assert_within_limits(seq)
    np.testing.assert_array_equal(ramp[-1], [0.0, 0.0])
    # continues at the commanded velocity: the first step changes it by <= a_max / fs
    assert np.abs(velocity(seq)[1] - velocity(seq)[0]).max() <= A_MAX / FS * (1 + 1e-9)


# ---------------------------------------------------------------------- the loop


def _play(rig, drive, driver=None, **kw):
    drv = driver or LagRig(rig)
    if drv.state is State.UNCONFIGURED:
        drv.configure()
    col = Collect()
    res = play_drive(
        rig, drive, driver=drv, clock="virtual", consumers=[col], handle_signals=False, **kw
    )
    return res, col, drv


@pytest.mark.parametrize(("v_start", "v_end"), [(0.5, 0.0), (0.0, 0.5), (0.9, 0.9)])
def test_moving_drive_refused_before_anything_moves(rig_config, v_start, v_end):
    drv = LagRig(rig_config)
    drv.configure()
    with pytest.raises(DriveLimitError, match="moving at"):
        play_drive(rig_config, moving_drive(v_start, v_end), driver=drv, handle_signals=False)
    assert drv.activations == 0 and drv.sent == [] and drv.n == 0
    # the loop itself refuses it too, after reading the start position, before activation
    loop = DriveLoop(rig_config, drv, clock=VirtualClock())
    with pytest.raises(DriveLimitError, match="moving at"):
        loop.run(moving_drive(v_start, v_end).samples)
    assert drv.activations == 0 and drv.sent == [] and drv.state is State.INACTIVE


def test_join_ramp_plays_within_limits_aligned_to_drive_sample_zero(rig_config):
    d = moving_drive(0.5, 0.5)
    drv = LagRig(rig_config, start_position=[0.01, 0.0])
    res, col, _ = _play(rig_config, d, drv, join="ramp")
    assert not res.tripped and res.samples == d.n_samples
    sp = col.sp
    assert_within_limits(sp)
    n_in = round(res.ramp_in_s * FS)
    np.testing.assert_array_equal(sp[n_in : n_in + d.n_samples], d.samples)
    assert res.response.n_samples == d.n_samples and res.response.start_time == d.start_time
    assert res.join == "ramp" and 0.01 <= res.join_in_s <= 0.02 and 0.01 <= res.join_out_s <= 0.02
    out = res.to_dict()
    assert out["join"] == "ramp" and out["join_in_s"] == res.join_in_s
    assert col.summary["join"] == {
        "policy": "ramp",
        "join_in_s": res.join_in_s,
        "join_out_s": res.join_out_s,
    }
    # the default comes from the config
    rig = rig_config.model_copy(deep=True)
    rig.safety.join = "ramp"
    _, col2, _ = _play(rig, d, LagRig(rig, start_position=[0.01, 0.0]))
    np.testing.assert_array_equal(col2.sp, sp)


def fast_drive(duration_s=4.0):
    """0.9 m/s peaks, within 60 m/s^2, faded to rest over 0.5 s at each end."""
    t = np.arange(round(duration_s * FS)) / FS
    x = fade_ends((0.016 * np.sin(56.0 * t))[:, None], 500)[:, 0]
    return TimeHistory(FS, NAMES, np.c_[x, -0.5 * x])


class AbortAt(LagRig):
    """Requests an abort from inside the exchange of a chosen rig cycle."""

    def __init__(self, rig, at_n, **kw):
        super().__init__(rig, **kw)
        self.at_n, self.supervisor = at_n, None

    def _exchange(self, setpoints, frame, active):
        if self.n == self.at_n:
            self.supervisor.request_abort("test abort", "test")
        return super()._exchange(setpoints, frame, active)


# drive sample 2020 is a zero crossing of sin(56 t): the setpoint moves at ~0.9 m/s
FAST_SAMPLE = 2020


@pytest.mark.parametrize("how", ["fault", "abort"])
def test_trip_while_moving_fast_stops_within_the_acceleration_limit(rig_config, how):
    from rigctl.runtime.safety import Supervisor

    d = fast_drive()
    n_pre = 50  # pre-motion reads; then a 1 s ramp in (1000 cycles) from home to drive[0]
    at_n = n_pre + 1000 + FAST_SAMPLE
    sup = Supervisor(rig_config)
    if how == "fault":
        drv = LagRig(rig_config)
        drv.inject("status", at_n / FS, value=Status.PRESSURE_LOW)
    else:
        drv = AbortAt(rig_config, at_n)
        drv.supervisor = sup
    res, col, _ = _play(rig_config, d, drv, supervisor=sup)
    assert res.tripped and res.trip.kind == ("trip" if how == "fault" else "abort")
    sp = col.sp
    c = res.trip.cycle
    assert abs(c - (1000 + FAST_SAMPLE)) <= 2
    assert np.abs(velocity(sp)[c - 1]).max() > 0.85  # moving fast when it tripped
    assert_within_limits(sp)  # through the trip and the ramp home (was ~900 m/s^2)
    np.testing.assert_array_equal(sp[-1], [0.0, 0.0])
    assert col.phases[-1] == "trip_ramp"


def test_sim_trip_while_moving_fast_speculative_path(rig_config, tmp_path):
    """The simulated rig (speculative blocks, replayed cycle by cycle up to
    the trip) with a fault of its own: the same stop within the limits."""
    from drivers.base import create_driver
    from rigctl.io.mcap import read_time_history

    drv = create_driver(rig_config)
    drv.configure()
    drv.inject_fault("nan", "rear_lvdt", at_s=(50 + 1000 + FAST_SAMPLE) / FS)
    out = tmp_path / "trip.mcap"
    try:
        res = play_drive(
            rig_config, fast_drive(), driver=drv, clock="virtual", output=out, handle_signals=False
        )
    finally:
        drv.close()
    assert res.tripped and res.trip.reason == "nan"
    rec = read_time_history(out, "/samples")
    sp = rec.samples[:, [rec.index(n) for n in NAMES]]
    assert np.abs(velocity(sp)[res.trip.cycle - 1]).max() > 0.85
    assert_within_limits(sp)
    np.testing.assert_array_equal(sp[-1], [0.0, 0.0])
