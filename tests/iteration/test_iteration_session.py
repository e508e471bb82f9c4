"""Iteration sessions on the simulated rig: the session directory, one driver
for the whole session, and resume after a SIGKILL giving the same result as
an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rigctl.io.mcap import read_time_history
from rigctl.iteration import resume_session, run_session
from rigctl.iteration import session as ses
from tests.iteration_support import REPO, make_short_target, quick_rig, quick_rig_file

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def short_target(tmp_path_factory) -> Path:
    return make_short_target(tmp_path_factory.mktemp("target") / "short.mcap")


def _iterate_cmd(target: Path, session: Path, rig_file: Path) -> list[str]:
    return [
        sys.executable,
        "-c",
        "import sys; from rigctl.cli import main; sys.exit(main())",
        "iterate",
        str(target),
        "--session",
        str(session),
        "--config",
        str(rig_file),
        "--no-monitor",
        "--json",
        "--update",
        "classic",
    ]


def _drives_and_errors(session: Path) -> tuple[list[np.ndarray], list[dict]]:
    drives, errors = [], []
    for k in ses.completed_iterations(session):
        d = ses.iteration_dir(session, k)
        drives.append(read_time_history(d / ses.DRIVE_FILE, "/drive").samples)
        errors.append(json.loads((d / ses.METRICS_FILE).read_text())["rms_error_pct"])
    return drives, errors


def test_a_session_holds_every_iteration_the_frf_and_a_summary(tmp_path, short_target):
    rig = quick_rig(tmp_path)
    events: list[tuple[str, dict]] = []
    res = run_session(
        rig,
        short_target,
        tmp_path / "s",
        on_event=lambda k, d: events.append((k, d)),
        play_options={"handle_signals": False},
    )
    s = tmp_path / "s"
    assert (s / ses.FRF_FILE).exists() and (s / ses.TARGET_FILE).exists()
    summary = json.loads((s / ses.SUMMARY_FILE).read_text())
    assert summary["finished"] is True
    assert summary["iterations"] == res.iterations == len(ses.completed_iterations(s))
    assert summary["best_drive"] == str(res.best_drive)
    assert res.best_drive.exists()
    for k in ses.completed_iterations(s):
        d = ses.iteration_dir(s, k)
        assert {p.name for p in d.iterdir()} >= {
            ses.DRIVE_FILE,
            ses.RESPONSE_FILE,
            ses.METRICS_FILE,
            ses.STATE_FILE,
        }
        resp = read_time_history(d / ses.RESPONSE_FILE, "/response")
        assert "middle_lvdt" in resp.names and "rear_load" in resp.names
    # auto: both initial drives were played and both first errors reported
    first = res.history[0]["initial_drive"]
    assert set(first["first_iteration_rms_error_pct"]) == {"frf", "model"}
    assert [k for k, _ in events].count("identify") == 1
    # the linear quick rig converges from the FRF drive: the error falls
    worst = [h["worst_rms_error_pct"] for h in res.history]
    assert worst[-1] < worst[0]
    assert not list(s.glob("*.partial")) and not list(s.glob(".*.tmp-*"))


def test_a_finished_session_resumes_to_the_same_result(tmp_path, short_target):
    rig = quick_rig(tmp_path)
    a = run_session(rig, short_target, tmp_path / "s", play_options={"handle_signals": False})
    b = resume_session(tmp_path / "s", play_options={"handle_signals": False})
    assert b.iterations == a.iterations
    assert b.history == json.loads(json.dumps(a.history))
    with pytest.raises(Exception, match="already holds a session; resume it"):
        run_session(rig, short_target, tmp_path / "s")


def test_resume_after_sigkill_gives_the_same_drives_and_errors(tmp_path, short_target):
    rig_file = quick_rig_file(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    whole = tmp_path / "whole"
    done = subprocess.run(
        _iterate_cmd(short_target, whole, rig_file),
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert done.returncode in (0, 1), done.stderr
    assert json.loads(done.stdout)["iterations"] == 3

    cut = tmp_path / "cut"
    proc = subprocess.Popen(
        _iterate_cmd(short_target, cut, rig_file),
        env=env,
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 240
        while not (cut / "iter-001").is_dir():  # killed right after iteration 1 is committed
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert ses.completed_iterations(cut)[:1] == [1]
    assert len(ses.completed_iterations(cut)) < 3
    resumed = subprocess.run(
        [
            *_iterate_cmd(short_target, cut, rig_file)[:3],
            "iterate",
            "--resume",
            str(cut),
            "--no-monitor",
            "--json",
        ],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=240,
        check=False,
    )
    assert resumed.returncode in (0, 1), resumed.stderr
    out = json.loads(resumed.stdout)
    assert out["iterations"] == 3
    d_whole, e_whole = _drives_and_errors(whole)
    d_cut, e_cut = _drives_and_errors(cut)
    assert e_cut == e_whole
    assert len(d_cut) == len(d_whole) == 3
    for x, y in zip(d_cut, d_whole, strict=True):
        assert np.array_equal(x, y)


@pytest.mark.parametrize("update", ["classic", "anderson", "newton"])
def test_a_session_extended_by_resume_equals_an_uninterrupted_one(tmp_path, short_target, update):
    # anderson: the mixing needs the previous pair, rebuilt by the replay;
    # newton: the calibrations too (a model step from iteration 2's pair).
    from rigctl.iteration import IterationSettings

    rig = quick_rig(tmp_path)

    def settings(n):
        # A tight tolerance: newton reaches 3% at iteration 2 on this rig.
        return IterationSettings.from_config(
            rig.iteration, update=update, tolerance_pct=0.5, max_iterations=n, initial_drive="frf"
        )

    opts = {"handle_signals": False}
    whole = run_session(
        rig, short_target, tmp_path / "whole", settings=settings(3), play_options=opts
    )
    run_session(rig, short_target, tmp_path / "cut", settings=settings(2), play_options=opts)
    resumed = resume_session(tmp_path / "cut", max_iterations=3, play_options=opts)
    assert whole.iterations == resumed.iterations == 3
    d_whole, e_whole = _drives_and_errors(tmp_path / "whole")
    d_cut, e_cut = _drives_and_errors(tmp_path / "cut")
    assert e_cut == e_whole
    for x, y in zip(d_cut, d_whole, strict=True):
        assert np.array_equal(x, y)
    assert e_whole[2]["middle_lvdt"] < e_whole[0]["middle_lvdt"]


def test_resume_of_something_that_is_not_a_session(tmp_path):
    from rigctl.errors import InputError

    with pytest.raises(InputError, match="no such session directory"):
        resume_session(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"session\.json: not found"):
        resume_session(tmp_path / "empty")


def test_an_abort_between_plays_stops_the_session(tmp_path, short_target):
    from rigctl.runtime.safety import Supervisor

    rig = quick_rig(tmp_path)
    sup = Supervisor(rig)

    def on_event(kind, data):
        if kind == "iteration":  # e.g. a remote abort over Zenoh after iteration 1
            sup.request_abort("remote abort", "test")

    res = run_session(
        rig,
        short_target,
        tmp_path / "s",
        on_event=on_event,
        play_options={"handle_signals": False, "supervisor": sup},
    )
    assert res.stopped == "aborted" and res.tripped and not res.converged
    assert res.iterations == 1
    assert "aborted before iteration 2" in res.notices
    assert not (tmp_path / "s" / "iter-002").exists()


def test_resume_on_a_driver_without_state_snapshot_continues_from_the_stored_drives(
    tmp_path, short_target
):
    """The rig state goes through the declared capability only: a driver
    without state_snapshot saves none, and one resumed over a saved state
    continues from the stored drives (as hardware does) and says so."""
    import dataclasses

    from drivers.sim import SimDriver

    class NoState(SimDriver):  # the same physics, declaring no saved state
        capabilities = dataclasses.replace(SimDriver.capabilities, state_snapshot=False)

    from rigctl.iteration import IterationSettings

    rig = quick_rig(tmp_path)
    opts = {"handle_signals": False}
    first = run_session(
        rig,
        short_target,
        tmp_path / "s",
        play_options=dict(opts),
        settings=IterationSettings.from_config(rig.iteration, max_iterations=1),
    )
    assert first.iterations == 1 and first.clock == "virtual"
    assert (ses.iteration_dir(tmp_path / "s", 1) / ses.STATE_FILE).exists()  # the sim saved it
    drv = NoState(rig)
    resumed = resume_session(tmp_path / "s", driver=drv, play_options=dict(opts), max_iterations=2)
    drv.close()
    assert resumed.iterations == 2
    assert any(
        "cannot restore the saved rig state (no state_snapshot capability): "
        "continuing from the stored drives" in n
        for n in resumed.notices
    )
    # nothing saved for the iteration played by the driver without the capability
    assert not (ses.iteration_dir(tmp_path / "s", 2) / ses.STATE_FILE).exists()
    assert ses.snapshot_driver_state(NoState(rig)) is None
