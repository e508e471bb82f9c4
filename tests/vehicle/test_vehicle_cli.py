"""``rigctl model ...``: human and --json output, plots, exit codes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.config import load_vehicle_config
from rigctl.vehicle import PitchPlaneModel
from rigctl.vehicle.response import shaker_transfer

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "config" / "modal-test-example.toml"

TABLE3 = """name = "t3"
inertia_ratio = 0.140
stiffness_per_mass = [44.32, 43.37, 43.37]
damping_lambda_s = 0.010
"""
TABLE2 = """name = "t2"
inertia_ratio = 0.182
stiffness_per_mass = [39.95, 39.09, 39.09]
damping_lambda_s = 0.011
"""


def test_full_command_line_has_model():
    from rigctl.cli import build_parser

    args = build_parser("model").parse_args(["model", "modes", "x.toml"])
    assert args.model_command == "modes"


@pytest.fixture
def t3_file(tmp_path) -> Path:
    p = tmp_path / "t3.toml"
    p.write_text(TABLE3)
    return p


@pytest.fixture
def t2_file(tmp_path) -> Path:
    p = tmp_path / "t2.toml"
    p.write_text(TABLE2)
    return p


def _json(capsys, argv):
    code = main(argv)
    out = capsys.readouterr().out
    assert code == 0, out
    lines = out.strip().splitlines()
    assert len(lines) == 1
    return json.loads(lines[0])


def test_modes_json(capsys, t3_file, t2_file):
    d = _json(capsys, ["model", "modes", str(t3_file), "--json"])
    assert np.allclose(d["frequencies_hz"], [1.822, 2.078], atol=5e-4)
    assert d["frequencies_hz"] == sorted(d["frequencies_hz"])
    assert len(d["damping_ratios"]) == 2 and len(d["mode_shapes"]) == 2
    assert len(d["p"]) == 2 and d["p_undefined_reason"] is None
    assert len(d["K"]) == 3
    d2 = _json(capsys, ["model", "modes", str(t2_file), "--json"])
    assert d2["p"] is None and "coincident" in d2["p_undefined_reason"]
    assert np.allclose(d2["frequencies_hz"], 1.730, atol=5e-4)


def test_modes_human(capsys, t2_file):
    assert main(["model", "modes", str(t2_file)]) == 0
    out = capsys.readouterr().out
    assert "1.7297" in out and "undefined (coincident modes)" in out


def test_transfer_json_matches_the_library(capsys, t3_file):
    d = _json(
        capsys,
        ["model", "transfer", str(t3_file), "--speed-kmh", "85", "--freq", "0.5,1.8,5", "--json"],
    )
    model = PitchPlaneModel.from_config(load_vehicle_config(t3_file))
    expected = shaker_transfer(model, [0.5, 1.8, 5.0], 85 / 3.6)
    assert d["frequency_hz"] == [0.5, 1.8, 5.0]
    got = np.array(d["middle"])[:, 0] + 1j * np.array(d["middle"])[:, 1]
    assert np.allclose(got, expected[0])
    got = np.array(d["rear"])[:, 0] + 1j * np.array(d["rear"])[:, 1]
    assert np.allclose(got, expected[1])
    assert d["match"] == "x2x3"


def test_transfer_two_speeds_with_plot(capsys, t3_file, tmp_path):
    png = tmp_path / "tf.png"
    d = _json(
        capsys,
        [
            "model",
            "transfer",
            str(t3_file),
            "--speed-kmh",
            "85,55",
            "--freq",
            "0.1:20:50",
            "--match",
            "x2",
            "--plot",
            str(png),
            "--json",
        ],
    )
    assert [s["speed_kmh"] for s in d["by_speed"]] == [85.0, 55.0]
    assert len(d["frequency_hz"]) == 50
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # x2 match: one delayed excitation, equal magnitudes on both shakers
    mid, rear = np.array(d["middle"]), np.array(d["rear"])
    assert np.allclose(np.hypot(*mid.T), np.hypot(*rear.T))


def test_transfer_human_table(capsys, t3_file):
    assert main(["model", "transfer", str(t3_file), "--speed-kmh", "55", "--freq", "1,2"]) == 0
    out = capsys.readouterr().out
    assert "speed 55 km/h" in out and "|middle|" in out


def test_sweep_cg_plot_table_and_json(capsys, t3_file, tmp_path):
    png = tmp_path / "sweep.png"
    assert main(["model", "sweep-cg", str(t3_file), "-o", str(png), "--points", "11"]) == 0
    out = capsys.readouterr().out
    assert "critical alpha" in out and len(out.strip().splitlines()) == 2 + 11 + 1
    assert png.stat().st_size > 1000
    d = _json(
        capsys,
        ["model", "sweep-cg", str(t3_file), "--json", "--points", "5", "--alpha-range", "0.4,0.7"],
    )
    assert [r["alpha"] for r in d["rows"]] == pytest.approx([0.4, 0.475, 0.55, 0.625, 0.7])
    assert d["critical_alpha"] == pytest.approx(0.5801, abs=1e-4)


def test_estimate_writes_vehicle_file(capsys, tmp_path):
    out_file = tmp_path / "estimated.toml"
    d = _json(capsys, ["model", "estimate", str(EXAMPLE), "-o", str(out_file), "--json"])
    assert d["method"] == "two-mode"
    assert np.allclose(d["vehicle"]["stiffness_per_mass"], [44.32, 43.37, 43.37], rtol=1e-3)
    assert d["error_gain"] > 1000 and d["warnings"]
    cfg = load_vehicle_config(out_file)
    assert cfg.inertia_ratio == pytest.approx(0.140, rel=1e-3)
    # the written file is itself a valid input of the other subcommands
    d = _json(capsys, ["model", "modes", str(out_file), "--json"])
    assert np.allclose(d["frequencies_hz"], [1.822, 2.078], atol=5e-4)


def test_estimate_human(capsys):
    assert main(["model", "estimate", str(EXAMPLE)]) == 0
    out = capsys.readouterr().out
    assert "two-mode estimate" in out and "warning: ill-conditioned" in out


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (["transfer", "{t3}", "--speed-kmh", "0"], r"--speed-kmh must be > 0 km/h, got 0"),
        (["transfer", "{t3}", "--speed-kmh", "fast"], r"--speed-kmh: expected comma-separated"),
        (
            ["transfer", "{t3}", "--speed-kmh", "85", "--freq", "1,-2"],
            r"frequencies must be >= 0 Hz, got -2",
        ),
        (["transfer", "{t3}", "--speed-kmh", "85", "--freq", "5:1:10"], r"START < STOP"),
        (["transfer", "{t3}", "--speed-kmh", "85", "--freq", "a:b"], r"START:STOP:N"),
        (
            ["transfer", "{t3}", "--speed-kmh", "85", "--plot", "/nonexistent/dir/x.png"],
            r"cannot write plot /nonexistent/dir/x.png",
        ),
        (["sweep-cg", "{t3}", "--alpha-range", "0.8,0.3"], r"--alpha-range must be LOW,HIGH"),
        (["sweep-cg", "{t3}", "--points", "1"], r"--points must be >= 2"),
        (["modes", "{bad}"], r"alpha \+ gamma must equal 1"),
        (["modes", "{missing}"], r"configuration file not found"),
        (["estimate", "{t3}"], r"weighing: Field required"),
        (["estimate", str(EXAMPLE), "-o", "/nonexistent/dir/v.toml"], r"cannot write vehicle file"),
    ],
)
def test_bad_input_exits_2_with_the_parameter_named(capsys, tmp_path, t3_file, argv, match):
    bad = tmp_path / "bad.toml"
    bad.write_text(TABLE3 + "gamma = 0.5\n")
    argv = [a.format(t3=t3_file, bad=bad, missing=tmp_path / "none.toml") for a in argv]
    code = main(["model", *argv])
    captured = capsys.readouterr()
    assert code == 2
    assert "Traceback" not in captured.err
    import re

    assert re.search(match, captured.err), captured.err


def test_missing_matplotlib_is_a_clear_error(capsys, t3_file, tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_matplotlib(name, *args, **kwargs):
        if name.startswith("matplotlib"):
            raise ImportError("No module named 'matplotlib'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_matplotlib)
    code = main(["model", "sweep-cg", str(t3_file), "-o", str(tmp_path / "x.png")])
    assert code == 2
    assert "needs matplotlib" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("name", "frequencies", "coincident"),
    [("tanker-modal", [1.730, 1.730], True), ("tanker-optimised", [1.822, 2.078], False)],
)
def test_the_repository_vehicle_files(capsys, name, frequencies, coincident):
    path = ROOT / "config" / "vehicles" / f"{name}.toml"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    d = _json(capsys, ["model", "modes", str(path), "--json"])
    assert np.allclose(d["frequencies_hz"], frequencies, atol=5e-4)
    assert d["coincident"] is coincident
    assert (d["p"] is None) is coincident
