"""``rigctl report`` on a real (short) iteration session."""

from __future__ import annotations

import base64
import builtins
import json
import re

import pytest

from rigctl.cli import main
from rigctl.iteration import run_session
from tests.iteration_support import make_short_target, quick_rig

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    target = make_short_target(tmp / "short.mcap")
    res = run_session(
        quick_rig(tmp), target, tmp / "session", play_options={"handle_signals": False}
    )
    return res.session


def test_html_report_is_self_contained(session, tmp_path, capsys):
    out = tmp_path / "report.html"
    assert main(["report", str(session), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["figures"] == [
        "overlay",
        "error-history",
        "error-spectra",
        "drive",
        "frf",
        "error-budget",
        "wheel-forces",
        "force-spectra",
        "model-vs-iterated-drive",
    ]
    text = out.read_text()
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) == 9
    for img in images:
        assert base64.b64decode(img)[:8] == b"\x89PNG\r\n\x1a\n"
    assert "http" not in text.replace("http-equiv", "")  # nothing fetched from elsewhere
    # the summary table: one row per iteration with the RMS error of each channel
    rows = re.findall(r"<tr(?: class=\"best\")?><td>(\d+)</td>", text)
    assert [int(r) for r in rows] == list(range(1, summary["iterations"] + 1))
    hist = json.loads((session / "iter-001" / "metrics.json").read_text())
    assert f"<td>{hist['rms_error_pct']['middle_lvdt']:.2f}</td>" in text
    assert f"<td>{hist['rms_error_full_pct']['middle_lvdt']:.2f}</td>" in text
    assert "tolerance 3% RMS in the error band 0.3-40 Hz" in text
    # The budget's table: one row per channel, its full and in-band figures and parts.
    budget = json.loads((session / "budget.json").read_text())
    b = budget["channels"]["rear_lvdt"]
    assert (
        f"<tr><td>rear_lvdt</td><td>{b['rms_error_full_pct']:.2f}</td>"
        f"<td>{b['rms_error_pct']:.2f}</td>"
    ) in text
    assert "<th>repeatability</th>" in text and "<th>drive-limit clipping</th>" in text
    zero = json.loads((session / "session.json").read_text())["zero"]
    assert f"<tr><td>middle_load</td><td>{zero['channels']['middle_load']['mean']:.6g}</td>" in text


def test_png_directory_report(session, tmp_path, capsys):
    out = tmp_path / "figs"
    assert main(["report", str(session), "-o", f"{out}/"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "drive.png",
        "error-budget.png",
        "error-history.png",
        "error-spectra.png",
        "force-spectra.png",
        "frf.png",
        "model-vs-iterated-drive.png",
        "overlay.png",
        "wheel-forces.png",
    ]
    assert "wrote" in capsys.readouterr().out


def test_not_a_session_and_bad_output_exit_2(tmp_path, session, capsys):
    assert main(["report", str(tmp_path), "-o", str(tmp_path / "r.html")]) == 2
    assert "not an iteration session" in capsys.readouterr().err
    assert main(["report", str(session), "-o", str(tmp_path / "r.pdf")]) == 2
    assert "ending in .html" in capsys.readouterr().err


def test_missing_matplotlib_is_a_clear_error(session, tmp_path, capsys, monkeypatch):
    real = builtins.__import__

    def no_mpl(name, *a, **k):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("No module named 'matplotlib'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_mpl)
    assert main(["report", str(session), "-o", str(tmp_path / "r.html")]) == 2
    assert "pip install 'rigctl[plot]'" in capsys.readouterr().err


def test_report_has_the_best_iterations_wheel_force_measures(session, tmp_path, capsys):
    # the same numbers as `rigctl assess SESSION`, and the model drive compared
    out = tmp_path / "report.html"
    assert main(["report", str(session), "-o", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert main(["assess", str(session), "--json"]) == 0
    ass = json.loads(capsys.readouterr().out)
    assert rep["road_friendliness"]["axles"] == ass["axles"]
    assert ass["static_load_source"] == "rest"  # the session stored the loads at rest
    best = json.loads((session / f"iter-{rep['best_iteration']:03d}" / "metrics.json").read_text())
    for axle, m in ass["axles"].items():
        assert m["static_n"] == best["static_load_n"][axle]
    text = out.read_text()
    assert f"<td>{ass['axles']['rear']['dlc']:.4f}</td>" in text
    comp = rep["drive_comparison"]
    assert set(comp) == {"middle_drive", "rear_drive"}
    for c in comp.values():
        # the quick rig is the linear sim of the configured vehicle: the model
        # drive is close to what iteration finds, not equal to it
        assert 0.5 < c["correlation"] <= 1.0 and c["difference_pct"] > 0
