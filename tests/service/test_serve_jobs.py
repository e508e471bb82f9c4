"""identify and iterate jobs over the API, end to end across processes on the
simulated rig in virtual time: the FRF file of an identify job, then an
iterate job on it whose progress arrives on the `iteration` key (one record
per iteration, with the job's id) and in the job's record, and whose result
is in the status reply. The same with the rig in the real-time process
(``--realtime``): the session plays through it, zeroes from its hold and
takes no rig state, and the rig is held at rest afterwards. Every
subprocess is ended by its pid."""

from __future__ import annotations

import json
import threading
import time

import pytest

from rigctl.iteration import session as ses
from rigctl.iteration.identify import load_frf
from tests.iteration_support import make_short_target
from tests.service_support import PREFIX

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

QUICK = """[driver.settings]
nonlinear = false
[iteration]
repeat_best = "never"
[iteration.identify]
duration_s = 24.0
segment_s = 4.0
"""


def _subscribe(endpoint: str, key: str):
    import zenoh

    from rigctl.monitoring.session import build_zenoh_config

    got: list[dict] = []
    lock = threading.Lock()
    session = zenoh.open(build_zenoh_config(mode="client", listen=[], connect=[endpoint]))

    def on_sample(sample) -> None:
        with lock:
            got.append(json.loads(sample.payload.to_bytes()))

    sub = session.declare_subscriber(key, on_sample)
    return session, sub, got


def test_identify_then_iterate_over_the_api(service_factory, tmp_path):
    svc = service_factory(extra=QUICK)  # the sim's default: virtual time, in process
    target = make_short_target(tmp_path / "target.mcap", length_m=300.0)
    session, sub, records = _subscribe(svc.endpoint, f"{PREFIX}/iteration")
    try:
        with svc.client("lab", timeout_s=30.0) as c:
            c.acquire()
            assert c.status()["process"] == "inline"
            job = c.identify(duration_s=24.0)
            rec = c.wait(job, timeout_s=300)
            assert rec["status"] == "done", rec
            res = rec["result"]
            assert res["clock"] == "virtual" and res["n_averages"] >= 5
            assert res["frf"].endswith(f"identify/{job}.mcap")
            frf = load_frf(res["frf"])  # the FRF file iterate reads
            assert frf.n_averages == res["n_averages"]
            assert list(frf.input_names) == ["middle_drive", "rear_drive"]
            c.upload(target)
            it = c.iterate("target.mcap", frf_job=job, max_iterations=2)
            rec = c.wait(it, timeout_s=400)
            assert rec["status"] == "done", rec
            assert rec["progress"]["iteration"] == 2 and rec["progress"]["iterations"] == 2
            result = c.results(it)
            assert result["iterations"] == 2 and len(result["history"]) == 2
            assert result["stopped"] in ("max_iterations", "converged")
            # the iteration errors fall: the FRF-based update did its job
            e1, e2 = (sum(h["rms_error_pct"].values()) for h in result["history"])
            assert e2 < e1
    finally:
        sub.undeclare()
        session.close()
    mine = [r for r in records if r.get("job") == it]
    assert [r["iteration"] for r in mine] == [1, 2]
    assert all(r["iterations"] == 2 for r in mine)
    assert (svc.folder / "state" / "sessions" / it).is_dir()


#: The quick rig of QUICK with the default repeat_best ("auto": never on a real-time clock).
QUICK_RT = QUICK.replace('repeat_best = "never"\n', "")
#: The simulated rig advances one sample per exchange, so a hold at 10 ms
#: would run its time at a tenth of the wall clock's, and the vehicle's
#: settling after the identification would last ten times as long in the
#: zeroing (refused as a drift). A hold at the rig's 1 ms keeps the two clocks
#: together, as a real rig's are.
HOLD_RT = "hold_period_s = 0.001\n"


def test_identify_then_iterate_with_the_rig_in_the_real_time_process(service_factory, tmp_path):
    svc = service_factory("--realtime", extra=QUICK_RT, service_extra=HOLD_RT, lease_s=5.0)
    target = make_short_target(tmp_path / "target.mcap", length_m=150.0)
    session, sub, records = _subscribe(svc.endpoint, f"{PREFIX}/iteration")
    try:
        with svc.client("lab", timeout_s=30.0) as c:
            c.acquire()
            st = c.status()
            assert st["process"] == "separate" and st["clock"] == "realtime"
            job = c.identify(duration_s=24.0)
            rec = c.wait(job, timeout_s=300)
            assert rec["status"] == "done", rec
            assert rec["result"]["clock"] == "realtime"
            c.upload(target)
            it = c.iterate("target.mcap", frf_job=job, max_iterations=2)
            rec = c.wait(it, timeout_s=400)
            assert rec["status"] == "done", rec
            assert rec["progress"]["iteration"] == 2 and rec["progress"]["iterations"] == 2
            result = c.results(it)
            assert result["iterations"] == 2 and len(result["history"]) == 2
            assert result["clock"] == "realtime"
            assert any("no rig state snapshots" in n for n in result["notices"])
            e1, e2 = (sum(h["rms_error_pct"].values()) for h in result["history"])
            assert e2 < e1  # the FRF-based update did its job on the real-time clock
            # the result is in the status reply too, and the rig is held at rest
            st = c.status(job=it)
            assert st["job"]["result"]["iterations"] == 2
            assert st["state"] == "holding" and st["lifecycle"] == "INACTIVE"
            cycles = st["hold_cycles"]
            time.sleep(0.3)
            st = c.status()
            assert st["hold_cycles"] > cycles  # the child's hold runs
            assert all(v is not None and abs(v) < 2e-3 for v in st["positions_m"].values())
    finally:
        sub.undeclare()
        session.close()
    mine = [r for r in records if r.get("job") == it]
    assert [r["iteration"] for r in mine] == [1, 2]
    d = svc.folder / "state" / "sessions" / it
    assert ses.completed_iterations(d) == [1, 2]
    for k in (1, 2):  # every iteration's drive and response, no rig state
        names = {p.name for p in ses.iteration_dir(d, k).iterdir()}
        assert {ses.DRIVE_FILE, ses.RESPONSE_FILE, ses.METRICS_FILE} <= names
        assert ses.STATE_FILE not in names
    rec = json.loads((d / ses.SESSION_FILE).read_text())
    # zeroed from the child's hold: 2 s at the hold's 1 ms
    assert rec["zero"]["n_samples"] == 2000
    assert not (d / "repeat-response.mcap").exists()  # auto: no repeat on a real-time clock
    assert json.loads((d / ses.SUMMARY_FILE).read_text())["finished"] is True
