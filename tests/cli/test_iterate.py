"""``rigctl iterate`` end to end against the simulated rig."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.io.mcap import read_time_history, write_mcap
from rigctl.signals import Channel, TimeHistory
from tests.iteration_support import EXAMPLE_TARGET, make_short_target, quick_rig_file

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(autouse=True)
def _no_env_config(monkeypatch):
    monkeypatch.delenv("RIGCTL_CONFIG", raising=False)


@pytest.fixture(scope="module")
def short_target(tmp_path_factory):
    return make_short_target(tmp_path_factory.mktemp("target") / "short.mcap")


def _bad(tmp_path, **change):
    t = read_time_history(EXAMPLE_TARGET, "/target")
    names = change.get("names", t.names)
    fs = change.get("fs", t.sample_rate)
    x = t.samples[: change.get("n", t.n_samples)].copy()
    if change.get("nan"):
        x[30_000, 0] = np.nan
    th = TimeHistory(fs, [Channel(n, "m", "lvdt") for n in names], x, allow_nonfinite=True)
    p = tmp_path / "bad.mcap"
    write_mcap(p, {"/target": th})
    return p


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (
            {"names": ("middle_lvdt", "rear_deflection")},
            "target channel 'rear_deflection' is not a measured channel of rig 'sim-rig'",
        ),
        ({"fs": 512.0}, "sampled at 512 Hz but the rig runs at 1000 Hz"),
        ({"nan": True}, r"'middle_lvdt' has a non-finite sample \(nan\) at t = 30 s"),
        ({"n": 5000}, r"5 s long, too short for the FRF's resolution 0.125 Hz \(8 s segments\)"),
    ],
)
def test_bad_targets_exit_2_with_a_clear_message(tmp_path, capsys, change, match):
    import re

    session = tmp_path / "s"
    code = main(
        ["iterate", str(_bad(tmp_path, **change)), "--session", str(session), "--no-monitor"]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert re.search(match, err), err
    assert "Traceback" not in err
    assert not (session / "iter-001").exists()  # nothing moved


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ([], "give a TARGET file, or --resume SESSION"),
        (["x.mcap", "--resume", "s"], "give a TARGET file, or --resume SESSION"),
        (["x.mcap", "--tolerance-pct", "0"], "--tolerance-pct must be > 0"),
        (["x.mcap", "--max-iterations", "0"], "--max-iterations must be >= 1"),
        (["--resume", "nowhere"], "not found"),
        (
            ["x.mcap", "--error-band", "0.1,10"],
            "--error-band 0.1,10 Hz must lie inside the correction band 0.3-40 Hz",
        ),
        (
            ["x.mcap", "--error-band", "1,50", "--band", "0.5,45"],
            "--error-band 1,50 Hz must lie inside the correction band 0.5-45 Hz",
        ),
        (["x.mcap", "--error-band", "5,2"], "--error-band: need 0 < LO < HI Hz, got '5,2'"),
        (["x.mcap", "--error-band", "low"], "--error-band: expected LO,HI in Hz"),
        (
            ["--resume", "s", "--error-band", "1,2"],
            "drop --frf/--session/--config/--band/--error-band",
        ),
    ],
)
def test_bad_options_exit_2(tmp_path, capsys, monkeypatch, args, match):
    monkeypatch.chdir(tmp_path)
    assert main(["iterate", "--no-monitor", *args]) == 2
    assert match in capsys.readouterr().err


def test_json_output_and_exit_code(tmp_path, capsys, short_target):
    session = tmp_path / "s"
    code = main(
        [
            "iterate",
            str(short_target),
            "--session",
            str(session),
            "--max-iterations",
            "2",
            "--config",
            str(quick_rig_file(tmp_path)),
            "--json",
            "--no-monitor",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {
        "converged",
        "iterations",
        "rms_error_pct",
        "history",
        "session",
        "best_drive",
    }
    assert code == (0 if out["converged"] else 1)
    assert out["iterations"] == len(out["history"]) <= 2
    assert out["session"] == str(session)
    h = out["history"][0]
    assert h["iteration"] == 1 and set(h["rms_error_pct"]) == {"middle_lvdt", "rear_lvdt"}
    # The judged figure is the error band's (the correction band by default),
    # the full-band one beside it: the band's can only be smaller.
    assert out["error_band_hz"] == [0.3, 40.0]
    assert all(h["rms_error_pct"][c] <= h["rms_error_full_pct"][c] for c in h["rms_error_pct"])
    assert (
        out["rms_error_full_pct"] == out["history"][out["best_iteration"] - 1]["rms_error_full_pct"]
    )
    # The zeroing at rest and the budget of the best iteration (repeat played: virtual time).
    assert set(out["zero"]["channels"]) == {
        "front_lvdt",
        "middle_lvdt",
        "rear_lvdt",
        "middle_load",
        "rear_load",
    }
    budget = out["budget"]
    assert budget["iteration"] == out["best_iteration"]
    for c, b in budget["channels"].items():
        assert b["rms_error_full_pct"] == pytest.approx(out["rms_error_full_pct"][c])
        assert b["rms_error_pct"] == pytest.approx(out["rms_error_pct"][c])
        assert sum(p["pct"] ** 2 for p in b["parts"].values()) == pytest.approx(
            b["rms_error_full_pct"] ** 2
        )
        assert b["repeat_measured"] and b["parts"]["repeatability"]["pct"] > 0
    assert json.loads((session / "summary.json").read_text())["budget"] == budget
    from rigctl.config import IterationConfig

    assert h["gain"] == pytest.approx(IterationConfig().gain)
    best = read_time_history(out["best_drive"], "/drive")
    assert best.names == ("middle_drive", "rear_drive")
    assert out["rms_error_pct"] == out["history"][out["best_iteration"] - 1]["rms_error_pct"]


def test_drive_limit_clipping_warns_with_channel_and_amount(tmp_path, capsys, short_target):
    t = read_time_history(short_target, "/target")
    d = read_time_history(short_target, "/drive")
    big = d.replace(samples=d.samples * (0.13 / np.abs(d.samples).max()))  # 130 mm peak
    p = tmp_path / "big.mcap"
    write_mcap(p, {"/target": t, "/drive": big})
    code = main(
        [
            "iterate",
            str(p),
            "--session",
            str(tmp_path / "s"),
            "--max-iterations",
            "1",
            "--initial-drive",
            "model",
            "--config",
            str(quick_rig_file(tmp_path)),
            "--no-monitor",
        ]
    )
    out = capsys.readouterr().out
    assert code == 1
    import re

    assert re.search(
        r"notice: iteration 1: drive channel '(middle|rear)_drive': peak "
        r"(displacement|velocity|acceleration) [0-9.]+ m\S* at t = [0-9.]+ s "
        r"exceeds the limit [0-9.]+ m\S*; clipped by up to [0-9.]+% over",
        out,
    ), out


def test_drive_limit_stop_is_exit_1_and_names_the_channel(tmp_path, capsys, short_target):
    t = read_time_history(short_target, "/target")
    d = read_time_history(short_target, "/drive")
    big = d.replace(samples=d.samples * (0.13 / np.abs(d.samples).max()))
    p = tmp_path / "big.mcap"
    write_mcap(p, {"/target": t, "/drive": big})
    rig = quick_rig_file(tmp_path)
    rig.write_text(
        rig.read_text().replace(
            "max_iterations = 3", 'max_iterations = 3\ndrive_limit_action = "stop"'
        )
    )
    code = main(
        [
            "iterate",
            str(p),
            "--session",
            str(tmp_path / "s"),
            "--initial-drive",
            "model",
            "--config",
            str(rig),
            "--no-monitor",
        ]
    )
    err = capsys.readouterr().err
    assert code == 1
    assert "drive channel 'middle_drive' needs a peak" in err
    assert "stopped (drive_limit_action = 'stop'" in err


@pytest.mark.slow
def test_the_shipped_example_converges_to_3_percent_within_5_iterations(tmp_path, capsys):
    # The goal, on the default sim (nonlinear, sensor noise) with the
    # default update (newton: two steps on the calibrated vehicle model, then
    # Anderson); tools/bench/iterate.py prints the figures.
    code = main(
        [
            "iterate",
            str(EXAMPLE_TARGET),
            "--session",
            str(tmp_path / "s"),
            "--max-iterations",
            "5",
            "--json",
            "--no-monitor",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert out["iterations"] <= 5
    assert all(v <= 3.0 for v in out["rms_error_pct"].values()), out["rms_error_pct"]
    assert out["converged"] and code == 0
    # The full-band figures too (the slow sag below 0.3 Hz counts there).
    assert all(v <= 3.0 for v in out["rms_error_full_pct"].values()), out["rms_error_full_pct"]
    # The budget: the repeat floor is the sensor noise's share of the band, not
    # zero (the sim's noise stream goes on between plays): 20 um of white noise
    # over 500 Hz, 40 of them in the band, against the LVDTs' 15/21 mm RMS.
    for c, rms_mm in (("middle_lvdt", 14.9), ("rear_lvdt", 21.1)):
        floor = out["budget"]["channels"][c]["parts"]["repeatability"]["pct"]
        noise = 100 * 0.02 * ((40 - 0.3) / 500) ** 0.5 / rms_mm
        assert 0.7 * noise < floor < 2 * noise, (c, floor, noise)
    assert out["budget"]["channels"]["rear_lvdt"]["parts"]["liftoff"]["share"] > 0.1


@pytest.mark.slow
def test_the_shipped_example_converges_within_the_default_iterations(tmp_path, capsys):
    # The README's first command: on the default sim it converges (exit 0) at
    # iteration 5 of the default 8 (tools/bench/iterate.py).
    code = main(
        ["iterate", str(EXAMPLE_TARGET), "--session", str(tmp_path / "s"), "--json", "--no-monitor"]
    )
    out = json.loads(capsys.readouterr().out)
    assert out["converged"] and code == 0, out["rms_error_pct"]
    assert out["iterations"] <= 8
    assert all(v <= 3.0 for v in out["rms_error_pct"].values()), out["rms_error_pct"]
    assert len(out["history"]) == out["iterations"]


def test_update_anderson_is_taken_from_the_command_line(tmp_path, capsys, short_target):
    session = tmp_path / "s"
    code = main(
        [
            "iterate",
            str(short_target),
            "--session",
            str(session),
            "--max-iterations",
            "2",
            "--update",
            "anderson",
            "--initial-drive",
            "frf",
            "--config",
            str(quick_rig_file(tmp_path)),
            "--json",
            "--no-monitor",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == (0 if out["converged"] else 1)
    assert json.loads((session / "session.json").read_text())["settings"]["update"] == "anderson"
    errors = [max(h["rms_error_pct"].values()) for h in out["history"]]
    assert len(errors) == 2 and errors[1] < errors[0]


def test_newton_and_its_model_steps_are_taken_from_the_command_line(tmp_path, capsys, short_target):
    session = tmp_path / "s"
    code = main(
        [
            "iterate",
            str(short_target),
            "--session",
            str(session),
            "--max-iterations",
            "3",
            "--update",
            "newton",
            "--model-steps",
            "1",
            "--tolerance-pct",
            "0.5",
            "--initial-drive",
            "frf",
            "--config",
            str(quick_rig_file(tmp_path)),
            "--json",
            "--no-monitor",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code == (0 if out["converged"] else 1)
    settings = json.loads((session / "session.json").read_text())["settings"]
    assert settings["update"] == "newton" and settings["model_steps"] == 1
    notes = [
        json.loads((session / f"iter-{k:03d}" / "metrics.json").read_text())["notices"]
        for k in range(1, out["iterations"] + 1)
    ]
    calibrated = [
        k
        for k, n in enumerate(notes, 1)
        if any("vehicle model calibrated on 1 pair(s)" in m for m in n)
    ]
    assert calibrated == [1]  # one model step, then Anderson
    errors = [max(h["rms_error_pct"].values()) for h in out["history"]]
    assert errors[1] < 0.5 * errors[0]


def test_a_negative_model_step_count_is_refused(tmp_path, capsys, short_target):
    code = main(
        [
            "iterate",
            str(short_target),
            "--session",
            str(tmp_path / "s"),
            "--model-steps",
            "-1",
            "--config",
            str(quick_rig_file(tmp_path)),
            "--no-monitor",
        ]
    )
    assert code == 2
    assert "model_steps must be >= 0, got -1" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_an_error_band_is_judged_and_stored(tmp_path, capsys, short_target):
    session = tmp_path / "s"
    code = main(
        [
            "iterate",
            str(short_target),
            "--session",
            str(session),
            "--max-iterations",
            "1",
            "--error-band",
            "1,8",
            "--repeat-best",
            "never",
            "--config",
            str(quick_rig_file(tmp_path)),
            "--no-monitor",
        ]
    )
    out = capsys.readouterr().out
    assert code == 1  # one iteration does not reach 3%
    assert "RMS error in the error band 1-8 Hz (judged) and over the full band:" in out
    assert "full%" in out and "error budget of iteration 1" in out
    assert "repeatability not measured" in out
    rec = json.loads((session / "session.json").read_text())
    assert rec["settings"]["error_band_hz"] == [1.0, 8.0]
    assert rec["settings"]["repeat_best"] == "never"
    m = json.loads((session / "iter-001" / "metrics.json").read_text())
    for c, v in m["rms_error_pct"].items():
        parts = m["metrics"][c]
        assert v**2 + parts["below_band_pct"] ** 2 + parts["above_band_pct"] ** 2 == pytest.approx(
            m["rms_error_full_pct"][c] ** 2
        )
    assert not (session / "repeat-response.mcap").exists()


def test_an_error_band_outside_the_correction_band_in_the_config_exits_2(
    tmp_path, capsys, short_target
):
    rig = quick_rig_file(tmp_path)
    rig.write_text(
        rig.read_text().replace(
            "max_iterations = 3\n", "max_iterations = 3\nerror_band_hz = [0.1, 10.0]\n"
        )
    )
    session = tmp_path / "s"
    code = main(
        [
            "iterate",
            str(short_target),
            "--session",
            str(session),
            "--config",
            str(rig),
            "--no-monitor",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert (
        "iteration: error_band_hz [0.1, 10.0] must lie inside the correction band band_hz "
        "[0.3, 40.0]" in err
    ), err
    # A config band that a narrower --band leaves outside: named with both bands.
    rig.write_text(
        rig.read_text().replace("error_band_hz = [0.1, 10.0]", "error_band_hz = [0.5, 30.0]")
    )
    code = main(
        [
            "iterate",
            str(short_target),
            "--session",
            str(session),
            "--config",
            str(rig),
            "--band",
            "1,20",
            "--no-monitor",
        ]
    )
    assert code == 2
    assert (
        "the error band 0.5-30 Hz must lie inside the correction band 1-20 Hz"
        in capsys.readouterr().err
    )
    assert not (session / "iter-001").exists()


def test_a_channel_that_reads_nan_at_rest_exits_2_before_anything_moves(
    tmp_path, capsys, short_target
):
    rig = quick_rig_file(
        tmp_path, '[[driver.settings.faults]]\nkind = "nan"\nchannel = "middle_lvdt"\nat_s = 0.5\n'
    )
    session = tmp_path / "s"
    code = main(
        [
            "iterate",
            str(short_target),
            "--session",
            str(session),
            "--config",
            str(rig),
            "--no-monitor",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert "channel 'middle_lvdt' read a non-finite value at rest" in err, err
    assert "nothing moved" in err and "Traceback" not in err
    assert not (session / "frf.mcap").exists() and not (session / "iter-001").exists()
