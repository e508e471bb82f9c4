"""An iteration session with the rig in a real-time process of its own
(``play_options["runner"]``, no driver object in the session's process):
every play goes to the process, the zeroing reads the process's supervised
hold, no rig state is snapshot (the session says so), and on the same
simulated rig it iterates as a session with the driver in process does."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from drivers.base import create_driver
from rigctl.errors import InputError
from rigctl.iteration import resume_session, run_session
from rigctl.iteration import session as ses
from rigctl.iteration.update import IterationSettings
from rigctl.runtime.rtprocess import RealtimeRunner
from rigctl.runtime.zeroing import RestSource
from tests.iteration_support import make_short_target, quick_rig

pytestmark = pytest.mark.timeout(300)

HOLD_S = 0.01


@pytest.fixture(scope="module")
def short_target(tmp_path_factory) -> Path:
    return make_short_target(tmp_path_factory.mktemp("target") / "short.mcap", length_m=200.0)


def _settings(rig, **changes) -> IterationSettings:
    return IterationSettings.from_config(rig.iteration, **{"max_iterations": 2, **changes})


def test_a_session_on_a_real_time_process_matches_one_with_the_driver_in_process(
    tmp_path, short_target
):
    rig = quick_rig(tmp_path)
    events: list[tuple[str, dict]] = []
    with RealtimeRunner(rig, clock="virtual", hold_period_s=HOLD_S) as rt:
        played = []
        rows = RestSource(lambda n: played.append(n) or rt.rest_rows(n), HOLD_S)
        remote = run_session(
            rig,
            short_target,
            tmp_path / "rt",
            settings=_settings(rig),
            on_event=lambda k, d: events.append((k, d)),
            play_options={"runner": rt, "handle_signals": False},
            rest=rows,
        )
        held = rt.status()
    inline = run_session(
        rig,
        short_target,
        tmp_path / "in",
        settings=_settings(rig),
        play_options={"handle_signals": False},
    )
    s = tmp_path / "rt"
    assert played == [round(_settings(rig).zero_s / HOLD_S)]  # the zeroing read the hold
    assert remote.iterations == inline.iterations == 2
    assert remote.clock == "virtual"
    # every iteration's files, but no rig state (a real rig has none to take)
    for k in ses.completed_iterations(s):
        names = {p.name for p in ses.iteration_dir(s, k).iterdir()}
        assert {ses.DRIVE_FILE, ses.RESPONSE_FILE, ses.METRICS_FILE} <= names
        assert ses.STATE_FILE not in names
    assert not (s / "rig-state-0.pkl").exists() and (s / ses.FRF_FILE).exists()
    assert any("no rig state snapshots" in n for n in remote.notices)
    # the zeroing came from the hold's rows and sits where the in-process one does
    zr = json.loads((s / ses.SESSION_FILE).read_text())["zero"]
    zi = json.loads((tmp_path / "in" / ses.SESSION_FILE).read_text())["zero"]
    assert zr["n_samples"] == 200 and set(zr["channels"]) == set(zi["channels"])
    for name, c in zr["channels"].items():
        ref = zi["channels"][name]
        tol = 5 * max(c["noise_std"], ref["noise_std"]) + 1e-9 * max(1.0, abs(ref["mean"]))
        assert c["mean"] == pytest.approx(ref["mean"], abs=tol), name
    # the same rig iterates the same: the errors agree and fall alike (within
    # the sensor noise, drawn differently since the zeroings read differently)
    for hr, hi in zip(remote.history, inline.history, strict=True):
        for ch, e in hi["rms_error_pct"].items():
            assert hr["rms_error_pct"][ch] == pytest.approx(e, rel=0.1), ch
    worst = [h["worst_rms_error_pct"] for h in remote.history]
    assert worst[-1] < worst[0]
    # virtual time in the process: repeat_best auto played the best drive again
    assert remote.budget is not None and (s / "repeat-response.mcap").exists() == (
        (tmp_path / "in" / "repeat-response.mcap").exists()
    )
    assert [k for k, _ in events].count("iteration") == 2
    # and the process holds the rig at rest after the session
    assert held["driver_state"] == "INACTIVE" and held["hold"]["armed"] is True


def test_a_remote_session_is_refused_with_a_driver_a_clock_or_no_rest_readings(
    tmp_path, short_target
):
    rig = quick_rig(tmp_path)
    rt = RealtimeRunner(rig, clock="virtual", hold_period_s=HOLD_S)  # not started
    rest = RestSource(lambda n: np.zeros((n, len(rig.channels))), HOLD_S)
    drv = create_driver(rig)
    try:
        with pytest.raises(InputError, match="pass no driver"):
            run_session(rig, short_target, tmp_path / "a", driver=drv,
                        play_options={"runner": rt}, rest=rest)  # fmt: skip
        with pytest.raises(InputError, match="no clock"):
            run_session(rig, short_target, tmp_path / "b",
                        play_options={"runner": rt, "clock": "virtual"}, rest=rest)  # fmt: skip
        with pytest.raises(InputError, match="pass rest="):
            run_session(rig, short_target, tmp_path / "c", play_options={"runner": rt})
    finally:
        drv.close()
    # refused before anything was written, and the process never started
    assert not any((tmp_path / n).exists() for n in "abc")
    assert rt.pid is None


def test_a_remote_session_resumes_from_its_stored_drives(tmp_path, short_target):
    rig = quick_rig(tmp_path)
    with RealtimeRunner(rig, clock="virtual", hold_period_s=HOLD_S) as rt:
        opts = {"runner": rt, "handle_signals": False}
        rest = RestSource(rt.rest_rows, HOLD_S)
        first = run_session(
            rig, short_target, tmp_path / "s", settings=_settings(rig, max_iterations=1),
            play_options=opts, rest=rest,
        )  # fmt: skip
        more = resume_session(tmp_path / "s", play_options=opts, max_iterations=2)
    assert first.iterations == 1 and more.iterations == 2
    assert more.history[0] == json.loads(json.dumps(first.history[0]))
    assert ses.completed_iterations(tmp_path / "s") == [1, 2]
