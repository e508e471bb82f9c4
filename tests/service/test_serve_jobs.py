"""identify and iterate jobs over the API, end to end across processes on the
simulated rig in virtual time: the FRF file of an identify job, then an
iterate job on it whose progress arrives on the `iteration` key (one record
per iteration, with the job's id) and in the job's record, and whose result
is in the status reply. Also: with the rig in the real-time process,
iterate is refused with its reason. Every subprocess is ended by its pid."""

from __future__ import annotations

import json
import threading

import pytest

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


def test_iterate_is_refused_with_the_rig_in_the_real_time_process(service_factory, tmp_path):
    svc = service_factory("--realtime")
    target = make_short_target(tmp_path / "target.mcap", length_m=100.0)
    with svc.client("lab") as c:
        c.acquire()
        assert c.status()["process"] == "separate"
        c.upload(target)
        reply = c.request("iterate", {"target": "target.mcap"})
        assert reply["accepted"] is False
        assert "real-time process" in reply["reason"] and "--virtual" in reply["reason"]
        assert c.status()["state"] == "holding"
