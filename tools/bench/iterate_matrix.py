"""Benchmark: drive iteration on a matrix of rig variants and road targets.

The claim that ``rigctl iterate`` converges is tested here on rigs and roads
it was not tuned on, not on the shipped example alone:

* **rigs**: a seeded sample of :func:`drivers.sim.variants.sample_cases`
  (spring law, actuator bandwidth and delay, friction, damper asymmetry,
  sensor noise and offsets, the sim's vehicle off the configured one), that
  covers every level of every dimension; the sample is fixed by ``--seed``,
  so runs compare;
* **targets**: one ISO 8608 road per case, class B, C or D and 50, 70 or
  85 km/h (each combination as evenly as the number of cases allows, in a
  seeded order), its own road seed, made as the shipped example is
  (``rigctl target from-road``: wavelengths 1.2-100 m, ``--road-s`` seconds
  of road);
* **updates**: every update of ``--updates`` (default: all of
  :data:`rigctl.iteration.settings.UPDATES`), each from the same
  identification of its case (the first update's session identifies, the
  others reuse its FRF).

Each case runs in a process of its own (``--jobs``, default the number of
CPUs), in virtual time. Printed per case and update: iterations to the
tolerance (judged in the error band), the judged (band) and full-band error
at iterations 1-5, the best error against the repeatability floor of the
budget, trips and clipping notices; then, per update, the share of cases
within the tolerance in at most 5 iterations, the median iterations and the
worst final error. ``--json`` prints everything as one object; ``--out FILE``
also writes it.

    python tools/bench/iterate_matrix.py [--cases 40] [--seed 0] [--updates newton,anderson]
                                         [--only 0,5,7] [--iterations 5] [--road-s 40]
                                         [--jobs N] [--json] [--out matrix.json]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import random
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from drivers.sim.variants import Case, sample_cases
from rigctl.config import load_rig_config

ROAD_CLASSES = ("B", "C", "D")
SPEEDS_KMH = (50.0, 70.0, 85.0)
#: The example's wavelength band and lead-in (config/examples/README.md).
WAVELENGTH_M = "1.2,100"
SETTLE_S = 3.0


def targets_for(n: int, seed: int) -> list[tuple[str, float, int]]:
    """``(road class, speed km/h, road seed)`` per case: every class and
    speed as evenly as ``n`` allows, in a seeded order (independent of the
    rig sample's order, so a road does not follow a rig level)."""
    rng = random.Random(seed + 7919)
    combos = [(c, v) for c in ROAD_CLASSES for v in SPEEDS_KMH]
    column = [combos[i % len(combos)] for i in range(n)]
    rng.shuffle(column)
    return [(c, v, 1000 + seed * 100 + i) for i, (c, v) in enumerate(column)]


def make_target(
    path: Path, road_class: str, speed_kmh: float, road_seed: int, road_s: float
) -> Path:
    """A target from an ISO 8608 road, made as the shipped example."""
    from rigctl.cli import main as cli

    length_m = speed_kmh / 3.6 * road_s
    with contextlib.redirect_stdout(io.StringIO()):
        rc = cli(["target", "from-road", f"iso8608:{road_class}", "--speed-kmh",
                  f"{speed_kmh:g}", "--length-m", f"{length_m:.0f}", "--seed", str(road_seed),
                  "--settle-s", f"{SETTLE_S:g}", "--wavelength-m", WAVELENGTH_M, "-o",
                  str(path), "--json"])  # fmt: skip
    if rc != 0:
        raise RuntimeError(f"target from-road failed for {road_class} {speed_kmh} km/h")
    return path


def _worst(d: dict[str, float] | None) -> float | None:
    return None if not d else max(d.values())


def _summary(res: Any, tol: float, wall_s: float) -> dict[str, Any]:
    """What the matrix keeps of one session."""
    hist = res.history
    band = [_worst(h.get("rms_error_pct")) for h in hist]
    full = [_worst(h.get("rms_error_full_pct", h.get("rms_error_pct"))) for h in hist]
    reached = next(
        (h["iteration"] for h, b in zip(hist, band, strict=True) if b is not None and b <= tol),
        None,
    )
    budget = getattr(res, "budget", None) or {}
    floor = None
    channels = budget.get("channels", {}) if isinstance(budget, dict) else {}
    if channels:
        rep = [
            c.get("parts", {}).get("repeatability", {}).get("pct")
            for c in channels.values()
            if c.get("repeat_measured", True)
        ]
        rep = [r for r in rep if r is not None]
        floor = max(rep) if rep else None
    best = _worst(res.rms_error_pct)
    return {
        "iterations_to_tolerance": reached, "band_pct": band, "full_pct": full,
        "best_band_pct": best, "best_full_pct": _worst(getattr(res, "rms_error_full_pct", None)),
        "repeatability_pct": floor,
        "best_over_floor": None if not floor or best is None else best / floor,
        "tripped": bool(res.tripped), "stopped": res.stopped,
        "clipped": sum("clip" in n for n in res.notices),
        "diverged": sum("grew" in n for n in res.notices),
        # Which step made each next drive, and the model steps not played.
        "steps": [h.get("next_step") for h in res.history],
        "model_refused": [n for n in res.notices if "the model step (" in n],
        "budget": budget, "wall_s": wall_s,
    }  # fmt: skip


def run_case(job: dict[str, Any]) -> dict[str, Any]:
    """One case: its target, then every update (runs in a worker process)."""
    from rigctl.iteration import IterationSettings, run_session

    case = Case(tuple(tuple(x) for x in job["levels"]))
    base = load_rig_config(env={})
    rig = case.rig(base)
    out: dict[str, Any] = {"index": job["index"], "case": case.name, "road": job["road"],
                           "updates": {}}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="rigctl-matrix-") as d:
        tmp = Path(d)
        # Each case is a simulated rig of its own: its own rig lock, so that the
        # cases run side by side (one lock per rig name would serialise them).
        rig = rig.model_validate(
            {
                **rig.model_dump(),
                "monitoring": {"enabled": False},
                "service": {**rig.service.model_dump(), "lock_dir": str(tmp)},
            }
        )
        tol = rig.iteration.tolerance_pct
        road_class, speed, road_seed = job["road"]
        try:
            target = make_target(tmp / "target.mcap", road_class, speed, road_seed, job["road_s"])
        except Exception as exc:  # a case that cannot be built is reported, not hidden
            out["error"] = f"target: {type(exc).__name__}: {exc}"
            return out
        frf = None
        for upd in job["updates"]:
            settings = IterationSettings.from_config(
                rig.iteration, update=upd, max_iterations=job["iterations"]
            )
            t0 = time.perf_counter()
            try:
                res = run_session(
                    rig,
                    target,
                    tmp / upd,
                    settings=settings,
                    frf_path=frf,
                    play_options={"handle_signals": False},
                )
            except Exception as exc:
                out["updates"][upd] = {"error": f"{type(exc).__name__}: {exc}"}
                continue
            out["updates"][upd] = _summary(res, tol, time.perf_counter() - t0)
            if frf is None and (tmp / upd / "frf.mcap").exists():
                frf = tmp / upd / "frf.mcap"
    return out


def aggregate(
    rows: list[dict[str, Any]], updates: list[str], tol: float, within: int = 5
) -> dict[str, Any]:
    """Per update: share within ``tol`` in at most ``within`` iterations, and more."""
    agg = {}
    for upd in updates:
        res = [r["updates"].get(upd) for r in rows]
        ok = [r for r in res if r and "error" not in r]
        hit = [
            r
            for r in ok
            if r["iterations_to_tolerance"] is not None and r["iterations_to_tolerance"] <= within
        ]
        its = [r["iterations_to_tolerance"] for r in hit]
        best = [r["best_band_pct"] for r in ok if r["best_band_pct"] is not None]
        agg[upd] = {
            "cases": len(res), "ran": len(ok),
            "within_tolerance_pct": 100.0 * len(hit) / len(res) if res else 0.0,
            "median_iterations": statistics.median(its) if its else None,
            "worst_best_band_pct": max(best, default=None),
            "median_best_band_pct": statistics.median(best) if best else None,
            "no_best": sum(r["best_band_pct"] is None for r in ok),
            "trips": sum(r["tripped"] for r in ok), "errors": len(res) - len(ok),
            "missed": [rows[i]["index"] for i, r in enumerate(res)
                       if r and "error" not in r and r not in hit],
        }  # fmt: skip
    return agg


def _fmt(x: float | None, w: int = 6) -> str:
    return f"{'-':>{w}}" if x is None else f"{x:>{w}.2f}"


def print_table(rows: list[dict[str, Any]], agg: dict[str, Any], tol: float, file=sys.stdout):
    print(f"tolerance {tol:g} % (error band); band / full % at iterations 1-5", file=file)
    for r in rows:
        road = r["road"]
        print(
            f"\n#{r['index']:<3} {road[0]} {road[1]:g} km/h seed {road[2]}  {r['case']}", file=file
        )
        if "error" in r:
            print(f"     ERROR {r['error']}", file=file)
            continue
        for upd, s in r["updates"].items():
            if "error" in s:
                print(f"  {upd:<10} ERROR {s['error']}", file=file)
                continue
            cells = " ".join(
                f"{_fmt(b, 5)}/{_fmt(f, 5).strip():<5}"
                for b, f in list(zip(s["band_pct"], s["full_pct"], strict=True))[:5]
            )
            floor = "" if s["best_over_floor"] is None else f" x{s['best_over_floor']:.1f} floor"
            flags = (
                ("TRIP " if s["tripped"] else "")
                + (f"clip{s['clipped']} " if s["clipped"] else "")
                + (f"grew{s['diverged']}" if s["diverged"] else "")
            )
            print(
                f"  {upd:<10} to-tol {s['iterations_to_tolerance'] or '-':>2}  {cells}"
                f"  best {_fmt(s['best_band_pct'], 5)}{floor} {flags}",
                file=file,
            )
    print(
        "\nupdate      within tol in <=5  median its  median best  worst best  trips  errors",
        file=file,
    )
    for upd, a in agg.items():
        print(
            f"{upd:<11} {a['within_tolerance_pct']:>10.1f} %  {_fmt(a['median_iterations'], 10)}"
            f"  {_fmt(a['median_best_band_pct'], 11)}  {_fmt(a['worst_best_band_pct'], 10)}"
            f"  {a['trips']:>5}  {a['errors']:>6}",
            file=file,
        )


def main(argv: list[str] | None = None) -> int:
    from rigctl.iteration.settings import UPDATES

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=40, help="size of the rig sample (default 40)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sample (default 0)")
    ap.add_argument("--only", help="run only these case indices, e.g. 0,5,7")
    ap.add_argument("--updates", default=",".join(UPDATES), help="comma-separated updates")
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--road-s", type=float, default=40.0, help="seconds of road per target")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--out", help="also write the JSON to this file")
    args = ap.parse_args(argv)
    updates = [u.strip() for u in args.updates.split(",") if u.strip()]
    bad = [u for u in updates if u not in UPDATES]
    if bad:
        ap.error(f"unknown update(s) {bad}; known: {', '.join(UPDATES)}")
    cases = sample_cases(args.cases, args.seed)
    roads = targets_for(args.cases, args.seed)
    indices = range(len(cases)) if not args.only else [int(i) for i in args.only.split(",")]
    jobs = [{"index": i, "levels": [list(x) for x in cases[i].levels], "road": roads[i],
             "updates": updates, "iterations": args.iterations, "road_s": args.road_s}
            for i in indices]  # fmt: skip
    t0 = time.perf_counter()
    partial = Path(args.out).with_suffix(".partial.jsonl") if args.out else None
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        rows = []
        for row in pool.map(run_case, jobs):
            rows.append(row)
            if partial is not None:  # a long run keeps what it has, whatever happens after
                with partial.open("a") as fh:
                    fh.write(json.dumps(row, default=str) + "\n")
            if not args.json:
                print(
                    f"case {row['index']} done ({time.perf_counter() - t0:.0f} s)",
                    file=sys.stderr,
                    flush=True,
                )
    tol = load_rig_config(env={}).iteration.tolerance_pct
    agg = aggregate(rows, updates, tol)
    result = {"cases": args.cases, "seed": args.seed, "updates": updates,
              "iterations": args.iterations, "road_s": args.road_s, "tolerance_pct": tol,
              "wall_s": time.perf_counter() - t0, "rows": rows, "summary": agg}  # fmt: skip
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1, default=str))
    if args.json:
        print(json.dumps(result, default=str))
    else:
        print_table(rows, agg, tol)
        print(f"\n{len(rows)} cases in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
