"""A fixed subset of the iteration matrix (``tools/bench/iterate_matrix.py``)
as tests: six cases of the seeded sample of 40 rig variants x ISO 8608 roads,
across spring laws, actuators, friction, dampers, sensors and vehicle data,
each iterated with the default update (``newton``) and judged in the error
band at the tolerance (3 %) within 5 iterations, without a trip.

The cases are those the matrix measured converging (its figures are in
``docs/notes/iterate-matrix.md``); the sim is seeded and runs in virtual time,
so a case's result does not depend on the machine's load. A regression in
the update, the guard, the zeroing or the sim shows here as a case that no
longer converges."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from drivers.sim.variants import sample_cases

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location(
    "iterate_matrix", ROOT / "tools" / "bench" / "iterate_matrix.py"
)
matrix = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(matrix)

N_CASES, SEED, ROAD_S, TOLERANCE_PCT = 40, 0, 30.0, 3.0
#: Indices into sample_cases(40, 0): between them every spring law (cubic, air,
#: stops), four actuators (15-40 Hz, 1-5 ms), friction 0 and 300 N, damper
#: ratios 1-3, noise x1 and x3 with and without offsets, vehicle data exact to
#: 30 % off, and all three road classes and speeds.
SUBSET = (1, 2, 5, 7, 10, 14)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def test_the_subset_spans_the_variants():
    cases = sample_cases(N_CASES, SEED)
    roads = matrix.targets_for(N_CASES, SEED)
    levels = {d: {dict(cases[i].levels)[d] for i in SUBSET} for d in dict(cases[0].levels)}
    assert len(levels["spring"]) >= 2 and len(levels["actuator"]) >= 3
    assert len(levels["sensors"]) >= 2 and len(levels["vehicle"]) >= 3
    assert {roads[i][0] for i in SUBSET} == {"B", "C", "D"}
    assert {roads[i][1] for i in SUBSET} == {50.0, 70.0, 85.0}


@pytest.mark.parametrize("index", SUBSET)
def test_a_matrix_case_converges_with_the_default_update(index):
    case = sample_cases(N_CASES, SEED)[index]
    job = {"index": index, "levels": [list(x) for x in case.levels],
           "road": matrix.targets_for(N_CASES, SEED)[index], "updates": ["newton"],
           "iterations": 5, "road_s": ROAD_S}  # fmt: skip
    row = matrix.run_case(job)
    assert "error" not in row, row.get("error")
    res = row["updates"]["newton"]
    assert "error" not in res, res.get("error")
    assert not res["tripped"], f"{case.name}: tripped"
    assert res["iterations_to_tolerance"] is not None, (
        f"{case.name} {row['road']}: not within {TOLERANCE_PCT} % in 5 iterations "
        f"(band errors {res['band_pct']})"
    )
    assert res["best_band_pct"] <= TOLERANCE_PCT
    # the judged figure is the band's; the full band can only hold more error
    assert all(f >= b - 1e-9 for b, f in zip(res["band_pct"], res["full_pct"], strict=True))


def test_a_trip_on_an_initial_drive_candidate_ends_the_session_as_tripped():
    """Case 29 (class D road at 85 km/h): the model-based candidate of the
    first iteration trips the force limit. The session must end as tripped,
    not play on with the driver in FAULT (it raised DriverStateError)."""
    index = 29
    case = sample_cases(N_CASES, SEED)[index]
    job = {"index": index, "levels": [list(x) for x in case.levels],
           "road": matrix.targets_for(N_CASES, SEED)[index], "updates": ["newton"],
           "iterations": 2, "road_s": ROAD_S}  # fmt: skip
    res = matrix.run_case(job)["updates"]["newton"]
    assert "error" not in res, res.get("error")
    assert res["tripped"] and res["stopped"] == "tripped"
