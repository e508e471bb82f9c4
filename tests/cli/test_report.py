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
    res = run_session(quick_rig(tmp), target, tmp / "session",
                      play_options={"handle_signals": False})
    return res.session


def test_html_report_is_self_contained(session, tmp_path, capsys):
    out = tmp_path / "report.html"
    assert main(["report", str(session), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["figures"] == ["overlay", "error-history", "error-spectra", "drive", "frf",
                                  "error-budget"]
    text = out.read_text()
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) == 6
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
    assert (f"<tr><td>rear_lvdt</td><td>{b['rms_error_full_pct']:.2f}</td>"
            f"<td>{b['rms_error_pct']:.2f}</td>") in text
    assert "<th>repeatability</th>" in text and "<th>drive-limit clipping</th>" in text
    zero = json.loads((session / "session.json").read_text())["zero"]
    assert f"<tr><td>middle_load</td><td>{zero['channels']['middle_load']['mean']:.6g}</td>" \
        in text


def test_png_directory_report(session, tmp_path, capsys):
    out = tmp_path / "figs"
    assert main(["report", str(session), "-o", f"{out}/"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["drive.png", "error-budget.png", "error-history.png", "error-spectra.png",
                     "frf.png", "overlay.png"]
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
