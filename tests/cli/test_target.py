"""Tests of ``rigctl target from-road`` (rigctl/cli/target.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from rigctl.cli import main
from rigctl.config import VehicleConfig
from rigctl.road import iso8608_profile, target_from_road

SHORT = ["--length-m", "300", "--rate", "200"]


def _run(capsys, *argv):
    code = main(["target", "from-road", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_iso_profile_to_target_file(tmp_path, capsys):
    from rigctl.io import mcap

    out = tmp_path / "t.mcap"
    code, stdout, _ = _run(
        capsys, "iso8608:C", "--speed-kmh", "85", "-o", str(out), "--seed", "4", *SHORT, "--json"
    )
    assert code == 0
    summary = json.loads(stdout)
    assert sorted(mcap.list_topics(out)) == ["/drive", "/metadata", "/target"]
    target = mcap.read_time_history(out, "/target")
    drive = mcap.read_time_history(out, "/drive")
    # the file holds exactly what the library computes for the same inputs
    ref_t, ref_d = target_from_road(
        iso8608_profile("C", 300.0, seed=4), VehicleConfig(), 85 / 3.6, 200.0
    )
    assert_allclose(target.samples, ref_t.samples, rtol=0, atol=1e-15)
    assert_allclose(drive.samples, ref_d.samples, rtol=0, atol=1e-15)
    assert target.names == ("middle_lvdt", "rear_lvdt")
    assert drive.names == ("middle_drive", "rear_drive")
    (record,) = mcap.read_records(out, "/metadata")
    assert record["speed_kmh"] == 85.0 and record["seed"] == 4 and record["road_class"] == "C"
    assert record["sample_rate_hz"] == 200.0 and record["lead_in_s"] == summary["lead_in_s"]
    assert record["vehicle_parameters"]["inertia_ratio"] == 0.140
    assert record["profile"] == "iso8608:C"
    assert summary["samples"] == drive.n_samples
    assert summary["duration_s"] == pytest.approx(drive.duration)
    assert summary["channels"] == ["middle_lvdt", "rear_lvdt", "middle_drive", "rear_drive"]
    assert summary["rms"]["middle_drive"] == pytest.approx(
        np.sqrt(np.mean(drive["middle_drive"] ** 2))
    )
    assert summary["drive_peak_m"]["rear_drive"] == pytest.approx(np.abs(drive["rear_drive"]).max())


def test_drive_limits_are_reported(tmp_path, capsys):
    out = tmp_path / "t.mcap"
    # the full ISO band at 85 km/h reaches 67 Hz: far beyond 1 m/s and 60 m/s^2
    code, stdout, _ = _run(capsys, "iso8608:C", "--speed-kmh", "85", "-o", str(out), *SHORT)
    assert code == 0
    assert "warning: middle_drive exceeds the middle actuator's limits" in stdout
    code, stdout, _ = _run(
        capsys,
        "iso8608:A",
        "--speed-kmh",
        "50",
        "-o",
        str(out),
        *SHORT,
        "--wavelength-m",
        "4,",
        "--json",
    )
    assert code == 0
    summary = json.loads(stdout)
    assert summary["within_limits"] is True
    lim = summary["drive_limits"]["middle_drive"]
    assert lim["peak_m"] <= lim["stroke_m"] and lim["peak_velocity_m_s"] <= lim["velocity_m_s"]


def test_profile_file_and_vehicle_file(tmp_path, capsys):
    from rigctl.io import mcap, write_time_history

    s = np.arange(0, 300.0, 0.05)
    base = iso8608_profile("B", 300.0, seed=2)
    parabola = 0.2 - 1e-3 * s + 1e-5 * s**2  # the profilometer's parabola
    profile = base.replace(samples=base.samples[:, 0] + parabola)
    path = tmp_path / "road.erd"
    write_time_history(path, profile)
    vehicle = tmp_path / "light.toml"
    vehicle.write_text('name = "light"\ninertia_ratio = 0.2\n')
    out = tmp_path / "t.mcap"
    code, stdout, _ = _run(
        capsys,
        str(path),
        "--speed-kmh",
        "60",
        "-o",
        str(out),
        "--rate",
        "200",
        "--vehicle",
        str(vehicle),
        "--json",
    )
    assert code == 0, stdout
    summary = json.loads(stdout)
    assert summary["vehicle"] == "light"
    (record,) = mcap.read_records(out, "/metadata")
    assert record["detrend"] == "parabola" and record["source"] == str(path)
    assert record["vehicle_parameters"]["inertia_ratio"] == 0.2
    drive = mcap.read_time_history(out, "/drive")
    _, ref = target_from_road(
        base, VehicleConfig(name="light", inertia_ratio=0.2), 60 / 3.6, 200.0, detrend="parabola"
    )
    # ERD stores text: the parabola and the rounding leave ~1e-6 of the drive
    assert_allclose(drive.samples, ref.samples, atol=1e-5 * np.abs(ref.samples).max())


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["iso8608:Z", "--speed-kmh", "85"], "road_class must be one of"),
        (["iso8608:C", "--speed-kmh", "0"], "--speed-kmh must be finite and > 0"),
        (["iso8608:C", "--speed-kmh", "85", "--rate", "-5"], "--rate must be"),
        (["iso8608:C", "--speed-kmh", "85", "--length-m", "-1"], "length_m must be"),
        (["iso8608:C", "--speed-kmh", "85", "--wavelength-m", "1"], "--wavelength-m: expected"),
        (["iso8608:C", "--speed-kmh", "85", "--wavelength-m", "9,3"], "wavelength band must be"),
        (["iso8608:C", "--speed-kmh", "85", "--vehicle", "nope.toml"], "not found"),
    ],
)
def test_bad_input_exits_2(tmp_path, capsys, argv, match):
    code, _, err = _run(capsys, *argv, "-o", str(tmp_path / "t.mcap"))
    assert code == 2
    assert match in err
    assert "Traceback" not in err


def test_bad_files_exit_2(tmp_path, capsys):
    from rigctl.io import write_time_history
    from rigctl.signals import TimeHistory

    timed = tmp_path / "timed.csv"
    write_time_history(timed, TimeHistory(100.0, ["x"], np.zeros(50)))
    out = str(tmp_path / "t.mcap")
    code, _, err = _run(capsys, str(timed), "--speed-kmh", "60", "-o", out)
    assert code == 2 and "not a road profile" in err
    road = tmp_path / "road.erd"
    write_time_history(road, iso8608_profile("A", 50.0, seed=0))
    code, _, err = _run(capsys, str(road), "--speed-kmh", "60", "-o", out, "--seed", "3")
    assert code == 2 and "--seed applies to iso8608 profiles only" in err
    code, _, err = _run(capsys, str(road), "--speed-kmh", "60", "-o", out, "--length-m", "80")
    assert code == 2 and "at most the profile's" in err
    code, _, err = _run(capsys, "iso8608:A", "--speed-kmh", "60", "-o", str(tmp_path / "t.csv"))
    assert code == 2 and "ending in .mcap" in err
    bad = tmp_path / "bad.toml"
    bad.write_text("alpha = 0.7\n")  # alpha + gamma != 1
    code, _, err = _run(capsys, "iso8608:A", "--speed-kmh", "60", "-o", out, "--vehicle", str(bad))
    assert code == 2 and "alpha + gamma must equal 1" in err


def test_compressed_target_reads_back_identically(tmp_path, capsys):
    from rigctl.io import mcap

    plain, packed = tmp_path / "plain.mcap", tmp_path / "zstd.mcap"
    for out, extra in ((plain, []), (packed, ["--compression", "zstd"])):
        code, _, _ = _run(
            capsys, "iso8608:C", "--speed-kmh", "85", "-o", str(out), "--seed", "4", *SHORT, *extra
        )
        assert code == 0
    for topic in ("/target", "/drive"):
        a, b = mcap.read_time_history(plain, topic), mcap.read_time_history(packed, topic)
        np.testing.assert_array_equal(a.samples, b.samples)
    assert packed.stat().st_size < plain.stat().st_size
