"""Target loading and checking, drive-limit enforcement, session files."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.config import RigConfig
from rigctl.errors import DriveLimitError, InputError, IterationError
from rigctl.io.mcap import write_mcap
from rigctl.iteration import session as ses
from rigctl.iteration.identify import IdentifySettings, plan_excitation
from rigctl.iteration.limits import enforce_drive_limits
from rigctl.iteration.target import check_target_length, load_target
from rigctl.runtime.safety import validate_drive
from rigctl.signals import Channel, TimeHistory

RIG = RigConfig()


def _target(names=("middle_lvdt", "rear_lvdt"), fs=1000.0, seconds=20.0):
    t = np.arange(round(fs * seconds)) / fs
    x = np.stack([0.01 * np.sin(2 * np.pi * (1.5 + j) * t) for j in range(len(names))], axis=1)
    return TimeHistory(fs, [Channel(n, "m", "lvdt") for n in names], x, allow_nonfinite=True)


def _write(tmp_path, th, name="t.mcap", drive=None):
    p = tmp_path / name
    hist = {"/target": th}
    if drive is not None:
        hist["/drive"] = drive
    write_mcap(p, hist)
    return p


def test_a_good_target_loads_with_its_model_drive(tmp_path):
    t = _target()
    drive = TimeHistory(1000.0, ["middle_drive", "rear_drive"], 0.5 * t.samples)
    got = load_target(_write(tmp_path, t, drive=drive), RIG)
    assert got.channels == ("middle_lvdt", "rear_lvdt")
    assert np.array_equal(got.target.samples, t.samples)
    assert np.array_equal(got.model_drive.samples, drive.samples)


def test_unknown_channel_names_are_refused(tmp_path):
    p = _write(tmp_path, _target(names=("middle_lvdt", "rear_deflection")))
    with pytest.raises(
        InputError,
        match=r"'rear_deflection' is not a measured channel of rig "
        r"'sim-rig'.*middle_lvdt",
    ):
        load_target(p, RIG)


def test_a_wrong_sample_rate_is_refused_naming_both_rates(tmp_path):
    p = _write(tmp_path, _target(fs=512.0))
    with pytest.raises(InputError, match="sampled at 512 Hz but the rig runs at 1000 Hz"):
        load_target(p, RIG)


def test_nan_is_refused_with_channel_and_time(tmp_path):
    t = _target()
    x = t.samples.copy()
    x[2500:2510, 1] = np.nan
    p = _write(tmp_path, t.replace(samples=x))
    with pytest.raises(
        InputError,
        match=r"'rear_lvdt' has a non-finite sample \(nan\) at "
        r"t = 2\.5 s \(10 in all\)",
    ):
        load_target(p, RIG)


def test_too_short_for_the_frf_resolution(tmp_path):
    t = _target(seconds=5.0)
    with pytest.raises(
        InputError,
        match=r"5 s long, too short for the FRF's resolution "
        r"0\.125 Hz \(8 s segments\)",
    ):
        check_target_length(t, segment_s=8.0)
    check_target_length(_target(seconds=8.0), segment_s=8.0)


def test_missing_file_and_ambiguous_mcap(tmp_path):
    with pytest.raises(InputError, match="no such target file"):
        load_target(tmp_path / "none.mcap", RIG)
    p = tmp_path / "two.mcap"
    write_mcap(p, {"/a": _target(), "/b": _target()})
    with pytest.raises(InputError, match="no /target topic and 2 time-history topics"):
        load_target(p, RIG)


# ---------------------------------------------------------------- drive limits


def _drive(peak_m: float, f_hz: float = 1.0, seconds: float = 10.0) -> TimeHistory:
    t = np.arange(round(1000 * seconds)) / 1000
    x = peak_m * np.sin(2 * np.pi * f_hz * t) * np.sin(np.pi * t / seconds) ** 2
    return TimeHistory(
        1000.0,
        [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")],
        np.stack([x, 0.2 * x], axis=1),
    )


def test_a_drive_within_the_limits_is_left_alone():
    d = _drive(0.05)
    out, reports = enforce_drive_limits(d, RIG, "clip")
    assert reports == []
    assert out is d


def test_clipping_warns_with_channel_and_amount_and_fits_the_limits():
    d = _drive(0.13)  # 130 mm against a 100 mm stroke
    out, reports = enforce_drive_limits(d, RIG, "clip")
    assert [r.channel for r in reports] == ["middle_drive"]
    r = reports[0]
    assert r.quantity == "displacement"
    assert r.peak == pytest.approx(np.abs(d["middle_drive"]).max())
    # 0.97 * 100 mm of 130 mm: at least 25% reduction at the peak.
    assert r.max_reduction_pct == pytest.approx(100 * (1 - 0.097 / r.peak), abs=1.0)
    assert r.message().startswith(
        f"drive channel 'middle_drive': peak displacement {r.peak:.4g} "
        f"m at t = {r.time_s:.3f} s exceeds the limit 0.1 m; clipped "
        f"by up to {r.max_reduction_pct:.1f}%"
    )
    validate_drive(RIG, out)  # nothing left over any limit
    assert np.array_equal(out["rear_drive"], d["rear_drive"])
    # Only around the peaks: the quiet start is untouched.
    assert np.array_equal(out["middle_drive"][:500], d["middle_drive"][:500])


def test_velocity_over_the_limit_is_clipped_too():
    d = _drive(0.02, f_hz=10.0)  # 2 pi 10 Hz * 20 mm = 1.26 m/s > 1 m/s
    out, reports = enforce_drive_limits(d, RIG, "clip")
    assert reports[0].quantity in ("velocity", "acceleration")
    validate_drive(RIG, out)


def test_an_acceleration_excess_is_taken_from_the_fast_content_only():
    # 50 mm of body motion at 0.5 Hz plus 8 mm at 15 Hz: (2 pi 15)^2 * 8 mm =
    # 71 m/s^2 > 60 m/s^2. Scaling the whole drive would cut the slow motion
    # too; the clip leaves it alone.
    t = np.arange(20_000) / 1000
    env = np.sin(np.pi * t / 20.0) ** 2
    slow = 0.05 * np.sin(2 * np.pi * 0.5 * t) * env
    fast = 0.008 * np.sin(2 * np.pi * 15.0 * t) * env
    d = TimeHistory(
        1000.0,
        [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")],
        np.stack([slow + fast, slow], axis=1),
    )
    out, reports = enforce_drive_limits(d, RIG, "clip")
    # 15 Hz lies in the crossover of the 16 Hz split (11.3-22.6 Hz), whose
    # part above 16 Hz is enough to reduce.
    assert [(r.channel, r.quantity, r.scope) for r in reports] == [
        ("middle_drive", "acceleration", "its content above 16 Hz")
    ]
    assert "(its content above 16 Hz)" in reports[0].message()
    validate_drive(RIG, out)
    spec = np.fft.rfft(out["middle_drive"])
    f = np.fft.rfftfreq(t.size, 1e-3)
    i = int(np.argmin(abs(f - 0.5)))
    kept = np.abs(spec[i]) / np.abs(np.fft.rfft(slow)[i])
    assert kept == pytest.approx(1.0, abs=0.01)  # the body motion is untouched
    assert np.abs(out["middle_drive"] - slow).max() < 0.008  # the fast part was reduced


def _slow_plus(f_fast: float, amp_fast: float, f_mid: float = 0.0, amp_mid: float = 0.0):
    t = np.arange(20_000) / 1000
    env = np.sin(np.pi * t / 20.0) ** 2
    slow = 0.05 * np.sin(2 * np.pi * 0.5 * t) * env
    mid = amp_mid * np.sin(2 * np.pi * f_mid * t) * env
    fast = amp_fast * np.sin(2 * np.pi * f_fast * t) * env
    d = TimeHistory(
        1000.0,
        [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")],
        np.stack([slow + mid + fast, slow], axis=1),
    )
    return t, slow, mid, d


def _amplitude(x: np.ndarray, t: np.ndarray, f_hz: float) -> float:
    f = np.fft.rfftfreq(t.size, t[1] - t[0])
    return float(np.abs(np.fft.rfft(x)[int(np.argmin(abs(f - f_hz)))]))


def test_an_acceleration_excess_above_the_wheel_hop_leaves_the_content_below_16_hz():
    # 6 mm at 6 Hz (8.5 m/s^2) plus 4 mm at 22 Hz ((2 pi 22)^2 * 4 mm = 76 m/s^2):
    # the excess is taken from the 22 Hz part, the 6 Hz part (what an LVDT
    # target needs) and the 0.5 Hz body motion stay as they were.
    t, slow, mid, d = _slow_plus(22.0, 0.004, 6.0, 0.006)
    out, reports = enforce_drive_limits(d, RIG, "clip")
    assert [(r.quantity, r.scope) for r in reports] == [("acceleration", "its content above 16 Hz")]
    validate_drive(RIG, out)
    x = out["middle_drive"]
    for f_hz, ref in ((0.5, slow), (6.0, mid)):
        assert _amplitude(x, t, f_hz) == pytest.approx(_amplitude(ref, t, f_hz), rel=0.01)
    assert _amplitude(x, t, 22.0) < 0.85 * _amplitude(d["middle_drive"], t, 22.0)


def test_the_next_lower_split_is_used_when_the_content_above_16_hz_is_not_enough():
    # 11 mm at 12 Hz: (2 pi 12)^2 * 11 mm = 62.5 m/s^2, all of it below the
    # 16 Hz split's crossover: the 8 Hz split takes it.
    t, slow, _, d = _slow_plus(12.0, 0.011)
    out, reports = enforce_drive_limits(d, RIG, "clip")
    assert [(r.quantity, r.scope) for r in reports] == [("acceleration", "its content above 8 Hz")]
    validate_drive(RIG, out)
    assert _amplitude(out["middle_drive"], t, 0.5) == pytest.approx(
        _amplitude(slow, t, 0.5), rel=0.01
    )


def test_stop_action_refuses_naming_channel_and_limit():
    with pytest.raises(
        IterationError,
        match=r"'middle_drive' needs a peak displacement of "
        r"0\.129. m .* over the limit 0\.1 m; stopped",
    ):
        enforce_drive_limits(_drive(0.13), RIG, "stop")


# ---------------------------------------------------------------- identification plan


def test_an_explicit_level_over_the_limits_is_refused_before_motion():
    s = IdentifySettings.from_config(RIG.iteration.identify, level_rms_m=0.004, duration_s=30.0)
    with pytest.raises(DriveLimitError, match="would fit"):
        plan_excitation(RIG, s)


def test_the_default_level_fits_the_default_rig():
    ex, notices = plan_excitation(RIG, IdentifySettings.from_config(RIG.iteration.identify))
    assert notices == []
    validate_drive(RIG, ex.drive)


def test_a_configured_level_over_the_limits_is_fitted_with_a_notice():
    s = IdentifySettings.from_config(
        RIG.iteration.identify, level_rms_m=0.004, duration_s=30.0, fit_level=True
    )
    ex, notices = plan_excitation(RIG, s)
    assert len(notices) == 1
    assert "scaled down to" in notices[0] and "80% of the tightest limit" in notices[0]
    validate_drive(RIG, ex.drive)
    assert ex.rms_m[0] < 0.004


def test_segment_longer_than_half_the_excitation_is_refused():
    s = IdentifySettings(level_rms_m=0.0005, duration_s=10.0, segment_s=8.0)
    with pytest.raises(InputError, match="at most half the excitation"):
        plan_excitation(RIG, s)


# ---------------------------------------------------------------- session files


def test_atomic_write_leaves_no_temporary_and_partial_iterations_do_not_count(tmp_path):
    ses.write_json_atomic(tmp_path / "a.json", {"x": float("nan"), "y": 1})
    assert ses.read_json(tmp_path / "a.json") == {"x": None, "y": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["a.json"]
    for k in (1, 2):
        part = ses.begin_iteration(tmp_path, k)
        (part / ses.METRICS_FILE).write_text("{}")
        ses.commit_iteration(tmp_path, k)
    part = ses.begin_iteration(tmp_path, 3)  # killed before its commit
    (part / ses.METRICS_FILE).write_text("{}")
    (tmp_path / "iter-005").mkdir()  # a gap: not trusted
    (tmp_path / "iter-005" / ses.METRICS_FILE).write_text("{}")
    assert ses.completed_iterations(tmp_path) == [1, 2]


def test_a_failed_atomic_write_keeps_the_old_file(tmp_path):
    p = tmp_path / "s.json"
    ses.write_json_atomic(p, {"v": 1})
    with pytest.raises(RuntimeError), ses.atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert ses.read_json(p) == {"v": 1}
    assert sorted(x.name for x in tmp_path.iterdir()) == ["s.json"]
