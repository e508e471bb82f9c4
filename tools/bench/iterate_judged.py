"""Benchmark: what ``rigctl iterate`` judges and when it refuses a step.

On the default simulated rig and the shipped target
``config/examples/iso8608-c-85kmh.mcap`` (``newton``, the default update):

1. the judged RMS error (in the error band, default the correction band)
   beside the full-band one, per iteration and channel, and the error budget
   of the best iteration (repeat played: virtual time);
2. LVDT offsets of 0, 10 and 20 mm (sim sensor ``offset``): the
   per-iteration errors with the zeroing at rest, their largest difference
   from the 0 mm run, and the 20 mm run without the zeroing (``zero_s = 0``);
3. the sim's vehicle truth scaled against the configured vehicle
   (``[driver.settings.vehicle] stiffness_scale``, x0.5 and x1.8; each rig
   identified afresh), and the configured vehicle's stiffnesses scaled
   x0.5 and x1.8 with the sim's truth the default: the worst error per
   iteration, which update made each next drive, whether any played
   iteration was worse than the one before, and the refusal notices.

Prints a table (``--json``: one JSON object). Usage::

    python tools/bench/iterate_judged.py [--iterations 5] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
from itertools import pairwise
from pathlib import Path
from typing import Any

from rigctl.config import load_rig_config
from rigctl.iteration import IterationSettings, identify_rig, run_session, save_identification
from rigctl.iteration.identify import IdentifySettings

ROOT = Path(__file__).resolve().parents[2]
TARGET = ROOT / "config" / "examples" / "iso8608-c-85kmh.mcap"
LVDTS = ("front_lvdt", "middle_lvdt", "rear_lvdt")


def _with_sim(rig, **settings: Any):
    """``rig`` with the sim driver's settings changed (merged one level deep)."""
    base = dict(rig.driver.settings)
    for k, v in settings.items():
        base[k] = {**base.get(k, {}), **v} if isinstance(v, dict) else v
    return rig.model_validate({**rig.model_dump(), "driver": {"name": "sim", "settings": base}})


def _identify(rig, tmp: Path, name: str) -> Path:
    ident = identify_rig(
        rig, IdentifySettings.from_config(rig.iteration.identify), handle_signals=False
    )
    p = tmp / f"{name}-frf.mcap"
    save_identification(p, ident)
    return p


def _run(rig, frf: Path, tmp: Path, name: str, iterations: int, **changes):
    s = IterationSettings.from_config(rig.iteration, **{"max_iterations": iterations, **changes})
    return run_session(
        rig, TARGET, tmp / name, settings=s, frf_path=frf, play_options={"handle_signals": False}
    )


@contextlib.contextmanager
def _configured_stiffness(scale: float):
    """rigctl's vehicle model told stiffnesses x ``scale`` (the sim keeps its truth)."""
    from rigctl.iteration import run as run_module

    real = run_module._iterator

    def iterator(rig, frf, target, settings, **kw):
        v = rig.vehicle
        off = v.model_copy(update={"stiffness_per_mass": [scale * k for k in v.stiffness_per_mass]})
        return real(rig.model_copy(update={"vehicle": off}), frf, target, settings, **kw)

    run_module._iterator = iterator
    try:
        yield
    finally:
        run_module._iterator = real


def _worst(res) -> list[float]:
    return [max(h["rms_error_pct"].values()) for h in res.history]


def _guard_row(label: str, res) -> dict[str, Any]:
    worst = _worst(res)
    return {
        "case": label,
        "worst_per_iteration": worst,
        "next_step": [h.get("next_step") for h in res.history],
        "worse_than_before": [k + 2 for k, (a, b) in enumerate(pairwise(worst)) if b > a],
        "best_rms_error_pct": res.rms_error_pct,
        "stopped": res.stopped,
        "refusals": [n for n in res.notices if "not played" in n],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    n = args.iterations
    rig = load_rig_config(env={})
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        frf = _identify(rig, tmp, "default")
        # 1. band vs full, budget
        res = _run(rig, frf, tmp, "default", n)
        out["band_vs_full"] = {
            "error_band_hz": list(res.error_band_hz),
            "per_iteration": [
                {
                    "iteration": h["iteration"],
                    "band": h["rms_error_pct"],
                    "full": h["rms_error_full_pct"],
                }
                for h in res.history
            ],
            "converged": res.converged,
            "best_iteration": res.best_iteration,
            "budget": res.budget,
        }
        # 2. offsets
        runs = {}
        for mm in (0, 10, 20):
            r = _with_sim(rig, sensors={c: {"offset": mm / 1e3} for c in LVDTS})
            runs[mm] = _run(r, frf, tmp, f"off{mm}", n)
        raw = _run(
            _with_sim(rig, sensors={c: {"offset": 0.02} for c in LVDTS}),
            frf,
            tmp,
            "off20-raw",
            n,
            zero_s=0.0,
        )

        def errs(x):
            return [list(h["rms_error_pct"].values()) for h in x.history]

        ref = errs(runs[0])
        out["offsets"] = {
            "per_iteration_worst": {f"{mm} mm": _worst(x) for mm, x in runs.items()},
            "max_abs_diff_pct": {
                f"{mm} mm": max(
                    abs(a - b)
                    for ra, rb in zip(errs(x), ref, strict=False)
                    for a, b in zip(ra, rb, strict=True)
                )
                for mm, x in runs.items()
                if mm
            },
            "measured_offset_mm": {
                f"{mm} mm": {c: 1e3 * x.zero["channels"][c]["mean"] for c in LVDTS}
                for mm, x in runs.items()
            },
            "20 mm without zeroing": _worst(raw),
        }
        # 3. the model guard
        rows = []
        for scale in (0.5, 1.8):
            r = _with_sim(rig, vehicle={"stiffness_scale": scale})
            f = _identify(r, tmp, f"truth{scale}")
            rows.append(
                _guard_row(f"sim truth stiffness x{scale}", _run(r, f, tmp, f"truth{scale}", n))
            )
        for scale in (0.5, 1.8):
            with _configured_stiffness(scale):
                rows.append(
                    _guard_row(
                        f"configured stiffness x{scale}", _run(rig, frf, tmp, f"conf{scale}", n)
                    )
                )
        out["guard"] = rows
    if args.json:
        print(json.dumps(out, indent=1))
        return 0
    b = out["band_vs_full"]
    print(
        f"1. default sim, shipped target, error band {b['error_band_hz']} Hz "
        f"(judged / full band, %)"
    )
    for h in b["per_iteration"]:
        print(
            f"   iter {h['iteration']}: "
            + ", ".join(f"{c} {h['band'][c]:.2f} / {h['full'][c]:.2f}" for c in h["band"])
        )
    from rigctl.iteration.budget import budget_message

    if b["budget"]:
        print(f"   budget of iteration {b['budget']['iteration']}:")
        for line in budget_message(b["budget"]["channels"], b["budget"]["error_band_hz"]):
            print("     " + line)
    o = out["offsets"]
    print("2. LVDT offsets (worst judged error per iteration, %)")
    for k, v in o["per_iteration_worst"].items():
        print(f"   {k}: " + " ".join(f"{x:.2f}" for x in v))
    for k, v in o["max_abs_diff_pct"].items():
        print(
            f"   {k}: largest difference from 0 mm {v:.4f} %-points; measured offsets "
            + ", ".join(f"{c} {m:.3f} mm" for c, m in o["measured_offset_mm"][k].items())
        )
    print("   20 mm without zeroing: " + " ".join(f"{x:.2f}" for x in o["20 mm without zeroing"]))
    print("3. model guard (worst judged error per iteration, %; next step)")
    for r in out["guard"]:
        print(
            f"   {r['case']}: "
            + " ".join(f"{x:.2f}" for x in r["worst_per_iteration"])
            + f"; steps {r['next_step']}; worse than before at {r['worse_than_before'] or '-'}"
            + f"; stopped {r['stopped']}"
        )
        for msg in r["refusals"]:
            print(f"     {msg}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
