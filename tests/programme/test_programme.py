"""``rigctl programme run/report`` on the simulated rig: a short programme run
whole, killed mid-programme and resumed, bad programmes refused, the report's
tables and figures."""

from __future__ import annotations

import base64
import io
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.config import load_rig_config
from rigctl.errors import InputError
from rigctl.programme import load_programme, run_programme
from rigctl.programme.cases import assess_session, rig_for_load
from rigctl.programme.config import LoadCase
from rigctl.programme.state import STATE_FILE

pytestmark = pytest.mark.timeout(600)

REPO = Path(__file__).resolve().parents[2]

RIG = """
[driver.settings]
nonlinear = false
[monitoring]
enabled = false
[iteration.identify]
duration_s = 40.0
segment_s = 8.0
"""

PROGRAMME = """
name = "{name}"
rig = "rig.toml"
speeds_kmh = {speeds}
[[roads]]
name = "C-1"
iso_class = "C"
seed = 1
length_m = 160
{extra}
[target]
settle_s = 3
[iteration]
max_iterations = 2
[bounce]
repeats = 1
settle_s = 8
"""


def write_programme(d: Path, *, name="short", speeds="[60, 80, 100]", extra="") -> Path:
    d.mkdir(parents=True, exist_ok=True)
    (d / "rig.toml").write_text(RIG)
    p = d / "programme.toml"
    p.write_text(PROGRAMME.format(name=name, speeds=speeds, extra=extra))
    return p


class RecordingMonitor:
    """What the programme publishes on Zenoh, recorded (the Monitor's methods)."""

    consumers = ()

    def __init__(self):
        self.activities, self.events, self.iterations = [], [], []

    def set_activity(self, activity):
        self.activities.append(activity)

    def publish_event(self, event):
        self.events.append(dict(event))

    def publish_iteration(self, metrics):
        self.iterations.append(dict(metrics))


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """The short programme run from start to end in one go."""
    d = tmp_path_factory.mktemp("whole")
    prog_file = write_programme(d)
    prog = load_programme(prog_file)
    monitor = RecordingMonitor()
    events = []
    result = run_programme(
        prog,
        load_rig_config(prog.rig),
        d / "out",
        monitor=monitor,
        on_event=lambda k, data: events.append((k, data)),
        play_options={"handle_signals": False},
    )
    return {"dir": d / "out", "file": prog_file, "result": result, "monitor": monitor}


def _cases(out: Path) -> dict[str, dict]:
    rec = json.loads((out / STATE_FILE).read_text())
    return {k: s for k, s in rec["steps"].items() if s["kind"] == "case"}


def test_every_case_is_iterated_and_assessed_then_the_bounce_test(whole):
    r = whole["result"]
    assert r.complete and r.ok
    assert list(r.steps) == [
        "as-configured/identify",
        "as-configured/C-1/60kmh",
        "as-configured/C-1/80kmh",
        "as-configured/C-1/100kmh",
        "as-configured/bounce",
    ]
    dlc = {}
    for s in _cases(whole["dir"]).values():
        res = s["result"]
        assert res["converged"] and not res["tripped"]
        case_dir = whole["dir"] / "cases" / "as-configured" / f"C-1-{res['speed_kmh']:g}kmh"
        assert (case_dir / "target.mcap").is_file()
        assert json.loads((case_dir / "result.json").read_text()) == res
        # the measures are those `rigctl assess` gives on the case's session
        assert main(["assess", str(case_dir / "session"), "--json"]) == 0
        dlc[res["speed_kmh"]] = res["assessment"]["axles"]["rear"]["dlc"]
    # the same road faster: a higher dynamic load (the body's input rises with speed)
    assert dlc[60] < dlc[80] < dlc[100]
    bounce = r.steps["as-configured/bounce"]["result"]
    assert set(bounce["axles"]) == {"middle", "rear"}
    assert r.bounce_pass is bounce["pass"]


def test_progress_is_published_per_step_and_iteration(whole):
    m = whole["monitor"]
    starts = [e["step"] for e in m.events if e["type"] == "programme" and e["status"] == "start"]
    assert starts == list(whole["result"].steps)
    assert all(e["steps"] == 5 for e in m.events)
    assert m.activities[1] == "programme 2/5 as-configured/C-1/60kmh"
    cases = {i["case"] for i in m.iterations}
    assert cases == set(_cases(whole["dir"]))
    assert all(set(i["rms_error_pct"]) == {"middle_lvdt", "rear_lvdt"} for i in m.iterations)


def _run_cmd(prog_file: Path, out: Path) -> list[str]:
    return [
        sys.executable, "-m", "rigctl", "programme", "run", str(prog_file), "-o", str(out),
        "--no-monitor", "--json",
    ]  # fmt: skip


def _state(out: Path) -> dict:
    try:
        return json.loads((out / STATE_FILE).read_text())["steps"]
    except (FileNotFoundError, ValueError):
        return {}


def test_killed_mid_programme_resumes_without_redoing_finished_cases(whole, tmp_path):
    prog_file = write_programme(tmp_path)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        _run_cmd(prog_file, out), env=env, cwd=REPO,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    second = "as-configured/C-1/80kmh"
    try:
        deadline = time.monotonic() + 300
        # killed while the second case iterates, the first one finished: as
        # soon as its session has begun its first iteration (a fixed wait
        # after "running" let a fast machine finish the case before the kill)
        first_iteration = out / "cases/as-configured/C-1-80kmh/session/iter-001"
        while not (
            _state(out).get(second, {}).get("status") == "running" and first_iteration.exists()
        ):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.005)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    before = _state(out)
    assert before["as-configured/C-1/60kmh"]["status"] == "done"
    assert before[second]["status"] == "running"
    first_result = out / "cases/as-configured/C-1-60kmh/result.json"
    mtime = first_result.stat().st_mtime_ns

    resumed = subprocess.run(
        _run_cmd(prog_file, out), env=env, cwd=REPO,
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    after = json.loads(resumed.stdout)["steps"]
    assert after["as-configured/identify"]["attempts"] == 1
    assert after["as-configured/C-1/60kmh"]["attempts"] == 1  # not redone
    assert first_result.stat().st_mtime_ns == mtime
    assert after[second]["attempts"] == 2  # the one in progress: lost, run again
    assert all(s["status"] == "done" for s in after.values())
    # and the results equal the uninterrupted run's
    ref = whole["result"].steps
    for sid in ref:
        if ref[sid]["kind"] == "case":
            a, b = ref[sid]["result"], after[sid]["result"]
            assert b["rms_error_pct"] == pytest.approx(a["rms_error_pct"], rel=1e-9)
            for axle, m in a["assessment"]["axles"].items():
                for key in ("dlc", "fourth_power", "peak", "static_n"):
                    assert b["assessment"]["axles"][axle][key] == pytest.approx(m[key], rel=1e-9)
        elif ref[sid]["kind"] == "bounce":
            assert after[sid]["result"]["axles"]["rear"]["frequency_hz"] == pytest.approx(
                ref[sid]["result"]["axles"]["rear"]["frequency_hz"], rel=1e-9
            )


def _snapshot(d: Path) -> dict[str, tuple[int, int]]:
    return {
        str(f.relative_to(d)): (f.stat().st_size, f.stat().st_mtime_ns)
        for f in sorted(d.rglob("*"))
        if f.is_file()
    }


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"extra": '[[roads]]\nname = "X"\niso_class = "J"'}, r"unknown ISO 8608 road class 'J'"),
        ({"speeds": "[]"}, r"speeds_kmh: speeds_kmh is empty: give at least one speed"),
        (
            {"extra": '[[roads]]\nname = "measured"\nprofile = "no-such-road.erd"'},
            r"roads\[1\] 'measured' profile: file 'no-such-road.erd' not found",
        ),
        ({"speeds": "[60, -5]"}, r"every speed must be 0 < speed <= 200 km/h, got \[-5"),
        ({"name": "../elsewhere"}, r"programme name '../elsewhere' must be 1-64 letters"),
        (
            {"extra": '[[roads]]\nname = "short"\niso_class = "C"\nlength_m = 5'},
            r"case as-configured/short/60kmh.*too short for the FRF's resolution",
        ),
        (
            {"extra": '[[roads]]\nname = "both"\niso_class = "B"\nprofile = "x.erd"'},
            r"give exactly one of profile \(a file\) or iso_class",
        ),
    ],
)
def test_bad_programmes_exit_2_naming_the_fault_and_lose_nothing(
    whole, tmp_path, capsys, change, match
):
    out = tmp_path / "kept"
    shutil.copytree(whole["dir"], out)
    before = _snapshot(out)
    bad = write_programme(tmp_path / "bad", **change)
    assert main(["programme", "run", str(bad), "-o", str(out), "--no-monitor"]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err), err
    assert _snapshot(out) == before


def test_another_programme_on_a_programme_directory_is_refused(whole, tmp_path, capsys):
    out = tmp_path / "kept"
    shutil.copytree(whole["dir"], out)
    before = _snapshot(out)
    other = write_programme(tmp_path / "other", speeds="[50]")
    assert main(["programme", "run", str(other), "-o", str(out), "--no-monitor"]) == 2
    assert "holds another programme ('short'" in capsys.readouterr().err
    assert _snapshot(out) == before


def test_a_resume_on_another_rig_configuration_is_refused(whole, tmp_path, capsys):
    out = tmp_path / "kept"
    shutil.copytree(whole["dir"], out)
    before = _snapshot(out)
    other_rig = tmp_path / "other-rig.toml"
    other_rig.write_text(RIG.replace("nonlinear = false", "nonlinear = true"))
    args = ["programme", "run", str(whole["file"]), "-o", str(out), "--config", str(other_rig)]
    assert main(args) == 2
    assert "was run on another rig configuration" in capsys.readouterr().err
    assert _snapshot(out) == before


def test_a_response_without_load_cells_is_refused_by_name(whole, tmp_path):
    from rigctl.io.mcap import read_time_history, write_mcap

    session = tmp_path / "session"
    shutil.copytree(whole["dir"] / "cases/as-configured/C-1-60kmh/session", session)
    rig = load_rig_config(whole["file"].parent / "rig.toml")
    for it in session.glob("iter-*"):
        r = read_time_history(it / "response.mcap", "/response")
        keep = [n for n in r.names if not n.endswith("_load")]
        write_mcap(it / "response.mcap", {"/response": r.select(keep)})
    with pytest.raises(InputError, match="no load-cell channel middle_load, rear_load"):
        assess_session(session, rig)


def test_an_assess_failure_stops_the_programme_and_keeps_the_finished_cases(
    tmp_path, capsys, monkeypatch
):
    import rigctl.programme.run as prun

    prog_file = write_programme(tmp_path, speeds="[60, 80]")
    out = tmp_path / "out"
    real = prun.assess_session
    calls = []

    def failing_second(session, rig):
        calls.append(session)
        if len(calls) == 2:
            raise InputError(f"{session}: the response has no load-cell channel middle_load")
        return real(session, rig)

    monkeypatch.setattr(prun, "assess_session", failing_second)
    args = ["programme", "run", str(prog_file), "-o", str(out), "--no-monitor"]
    assert main(args) == 2
    assert "no load-cell channel middle_load" in capsys.readouterr().err
    steps = _state(out)
    assert steps["as-configured/C-1/60kmh"]["status"] == "done"
    assert steps["as-configured/C-1/80kmh"]["status"] == "running"
    monkeypatch.setattr(prun, "assess_session", real)
    assert main([*args, "--json"]) == 0
    steps = json.loads(capsys.readouterr().out)["steps"]
    assert steps["as-configured/C-1/60kmh"]["attempts"] == 1
    assert steps["as-configured/C-1/80kmh"]["attempts"] == 2


def test_a_payload_keeps_the_springs_and_adds_sprung_mass(tmp_path):
    rig = load_rig_config(env={})
    v0 = rig.vehicle
    laden = rig_for_load(rig, LoadCase(name="laden", payload_kg=5000.0), {"max_iterations": 2})
    v1 = laden.vehicle
    assert v1.mass_kg == v0.mass_kg + 5000.0
    k0 = np.array(v0.stiffness_per_mass) * v0.mass_kg
    k1 = np.array(v1.stiffness_per_mass) * v1.mass_kg
    assert k1 == pytest.approx(k0, rel=1e-12)  # the same springs (N/m)
    assert v1.damping_lambda_s == v0.damping_lambda_s  # and dampers (c = lambda k)
    assert laden.iteration.max_iterations == 2
    # the body modes fall by sqrt(m0 / m1): the model's own eigenvalues
    from rigctl.vehicle.model import PitchPlaneModel

    f0 = PitchPlaneModel.from_config(v0).modes().frequencies_hz
    f1 = PitchPlaneModel.from_config(v1).modes().frequencies_hz
    assert f1 == pytest.approx(f0 * math.sqrt(v0.mass_kg / v1.mass_kg), rel=1e-6)


def _images(page: str) -> list[bytes]:
    return [base64.b64decode(b) for b in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]


def test_the_report_tabulates_every_case_and_draws_every_figure(whole, tmp_path, capsys):
    import matplotlib.image as mpimg

    out = tmp_path / "report.html"
    assert main(["programme", "report", str(whole["dir"]), "-o", str(out), "--json"]) == 0
    written = json.loads(capsys.readouterr().out)
    assert written["figures"] == ["DLC against speed, ISO 8608 class C"]
    assert written["cases"] == 6 and written["incomplete"] == []
    page = out.read_text()
    assert "<script" not in page and "http" not in page  # self-contained
    imgs = _images(page)
    assert len(imgs) == len(written["figures"])
    for png in imgs:
        pixels = mpimg.imread(io.BytesIO(png), format="png")
        assert pixels.shape[0] > 200 and pixels.shape[1] > 400
        assert pixels[..., :3].std() > 0.05  # drawn: not a blank canvas
    for s in _cases(whole["dir"]).values():
        for m in s["result"]["assessment"]["axles"].values():
            assert f"<td>{m['dlc']:.4f}</td>" in page
            assert f"<td>{m['fourth_power']:.4f}</td>" in page
    assert "damping: fail" in page or "damping: pass" in page


def test_the_side_by_side_of_two_programmes(whole, tmp_path, capsys):
    laden_file = write_programme(
        tmp_path, name="laden", extra='[[loads]]\nname = "as-configured"\npayload_kg = 4000'
    )
    laden = run_programme(
        load_programme(laden_file),
        load_rig_config(tmp_path / "rig.toml"),
        tmp_path / "out",
        play_options={"handle_signals": False},
    )
    assert laden.complete
    out = tmp_path / "cmp.html"
    args = ["programme", "report", str(whole["dir"]), "--compare", str(tmp_path / "out")]
    assert main([*args, "-o", str(out)]) == 0
    page = out.read_text()
    assert "side by side: short and laden" in page
    a = whole["result"].steps["as-configured/C-1/80kmh"]["result"]["assessment"]["axles"]
    b = laden.steps["as-configured/C-1/80kmh"]["result"]["assessment"]["axles"]
    for axle in ("middle", "rear"):
        change = 100 * (b[axle]["dlc"] - a[axle]["dlc"]) / a[axle]["dlc"]
        assert (
            f"<td>{a[axle]['dlc']:.4f}</td><td>{b[axle]['dlc']:.4f}</td><td>{change:+.1f}</td>"
        ) in page
        # more static load on the same springs: the static wheel load rises
        assert b[axle]["static_n"] > a[axle]["static_n"] + 1000
    assert len(_images(page)) == 1


def test_report_bad_input(tmp_path, capsys):
    assert main(["programme", "report", str(tmp_path), "-o", str(tmp_path / "r.html")]) == 2
    assert "not a programme directory" in capsys.readouterr().err
    assert main(["programme", "report", str(tmp_path), "-o", str(tmp_path / "r.png")]) == 2
    assert "give a file ending in .html" in capsys.readouterr().err


def test_an_abort_between_steps_stops_the_programme_before_the_next(whole, tmp_path):
    from rigctl.runtime.safety import Supervisor

    out = tmp_path / "kept"
    shutil.copytree(whole["dir"], out)
    state = json.loads((out / STATE_FILE).read_text())
    state["steps"]["as-configured/bounce"] = {"status": "pending", "kind": "bounce"}
    (out / STATE_FILE).write_text(json.dumps(state))
    shutil.rmtree(out / "loads/as-configured/bounce")  # as if the bounce test were next
    prog = load_programme(whole["file"])
    rig = load_rig_config(prog.rig)
    supervisor = Supervisor(rig)
    supervisor.request_abort("remote abort on cmd/abort", "zenoh")
    result = run_programme(prog, rig, out, play_options={"supervisor": supervisor})
    assert result.stopped == "aborted" and not result.ok
    assert result.steps["as-configured/bounce"]["status"] == "pending"  # never started
    assert not (out / "loads/as-configured/bounce").exists()


def test_progress_arrives_on_zenoh_over_loopback(tmp_path, capsys):
    import socket

    import zenoh

    from rigctl.monitoring.session import build_zenoh_config

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    prog_file = write_programme(tmp_path, speeds="[60]")
    # the subscriber listens on loopback, the rig's session connects to it
    (tmp_path / "rig.toml").write_text(
        RIG.replace(
            "enabled = false",
            f'enabled = true\nmode = "peer"\nlisten = []\nconnect = ["{endpoint}"]',
        )
    )
    got: list[tuple[str, dict]] = []
    session = zenoh.open(build_zenoh_config(mode="peer", listen=[endpoint], connect=[]))
    subs = [
        session.declare_subscriber(
            f"rigctl/sim-rig/{key}",
            lambda sample, key=key: got.append((key, json.loads(sample.payload.to_bytes()))),
        )
        for key in ("events", "iteration")
    ]
    try:
        code = main(["programme", "run", str(prog_file), "-o", str(tmp_path / "out")])
        time.sleep(0.5)
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
    assert code == 0, capsys.readouterr().err
    events = [body for key, body in got if key == "events" and body.get("type") == "programme"]
    starts = [e["step"] for e in events if e["status"] == "start"]
    assert starts == ["as-configured/identify", "as-configured/C-1/60kmh", "as-configured/bounce"]
    assert [e["status"] for e in events if e["step"] == "as-configured/bounce"] == [
        "start",
        "done",
    ]
    its = [body for key, body in got if key == "iteration"]
    assert its and all(i["case"] == "as-configured/C-1/60kmh" for i in its)


def test_a_road_with_its_own_speed_table_runs_once_at_it(tmp_path, capsys):
    from rigctl.io.mcap import read_records

    (tmp_path / "speed.csv").write_text("time_s,speed_kmh\n0,50\n8,70\n")
    prog_file = write_programme(
        tmp_path,
        speeds="[60]",
        extra='speed_table = "speed.csv"\n[bounce]\nenabled = false',
    )
    prog_file.write_text(prog_file.read_text().replace("[bounce]\nrepeats = 1\nsettle_s = 8\n", ""))
    prog = load_programme(prog_file)
    result = run_programme(
        prog, load_rig_config(prog.rig), tmp_path / "out", play_options={"handle_signals": False}
    )
    assert list(result.steps) == ["as-configured/identify", "as-configured/C-1/table"]
    res = result.steps["as-configured/C-1/table"]["result"]
    meta = read_records(tmp_path / "out/cases/as-configured/C-1-table/target.mcap", "/metadata")[0]
    assert json.loads(meta["speed_table"])["speed_kmh"] == [50.0, 70.0]
    # ~160 m: 8 s of a ramp from 50 to 70 km/h covers 133.3 m, the rest at 70 km/h
    length = meta["profile_length_m"]
    assert length == pytest.approx(160.0, abs=0.1)
    ramp_m = (50 + 70) / 2 / 3.6 * 8
    road_s = 8 + (length - ramp_m) / (70 / 3.6)
    assert meta["road_duration_s"] == pytest.approx(road_s, abs=2e-3)
    assert res["speed_kmh"] == pytest.approx(3.6 * length / road_s, rel=1e-3)
    out = tmp_path / "r.html"
    assert main(["programme", "report", str(tmp_path / "out"), "-o", str(out)]) == 0
    assert f"<td>{res['speed_kmh']:.1f} (mean of speed.csv)</td>" in out.read_text()
    bad = write_programme(tmp_path / "bad", extra='speed_table = "none.csv"')
    assert main(["programme", "run", str(bad), "-o", str(tmp_path / "x")]) == 2
    assert "speed_table: file 'none.csv' not found" in capsys.readouterr().err


def test_the_example_programme_is_valid_and_plans_nine_cases():
    from rigctl.programme import check_programme
    from rigctl.programme.state import plan_steps

    prog = load_programme(REPO / "config" / "examples" / "programme-tanker.toml")
    steps = plan_steps(prog)
    assert [s.kind for s in steps] == ["identify", *["case"] * 9, "bounce"]
    profiles = check_programme(prog, load_rig_config(env={}))  # roads, bounce pre-flight
    assert set(profiles) == {"B-1", "C-2", "C-3"}


def test_a_programme_through_a_third_party_driver(tmp_path, monkeypatch):
    """A lab's own driver, loaded by its import path: the programme sees only
    its declared capabilities (virtual time here)."""
    monkeypatch.syspath_prepend(str(REPO / "tests"))
    import lab_rig

    lab_rig.INSTANCES.clear()
    prog_file = write_programme(tmp_path, speeds="[70]")
    (tmp_path / "rig.toml").write_text(RIG + '[driver]\nname = "lab_rig:LabSimRig"\n')
    prog = load_programme(prog_file)
    result = run_programme(
        prog, load_rig_config(prog.rig), tmp_path / "out", play_options={"handle_signals": False}
    )
    assert result.complete
    case = result.steps["as-configured/C-1/70kmh"]["result"]
    assert case["assessment"]["axles"]["rear"]["dlc"] > 0
    assert set(result.steps["as-configured/bounce"]["result"]["axles"]) == {"middle", "rear"}
    # identification, the case's session and the bounce test each made the lab's driver
    assert len(lab_rig.INSTANCES) >= 3
    assert all(isinstance(d, lab_rig.LabSimRig) for d in lab_rig.INSTANCES)
    assert sum(d.exchanges for d in lab_rig.INSTANCES) > 0
