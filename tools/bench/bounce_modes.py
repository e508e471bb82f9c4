"""The bounce test (``rigctl test bounce``) against the simulated rig's own
linearised suspension mode, on a matrix of sim variants.

For each variant the sim's linear model (the eigenvalues of its continuous
state matrix, posts position-controlled) gives the lowest body mode, the
bounce mode the drop excites most; the bounce test is then run in virtual
time and its Annex estimate (cycle timing, same-direction peaks, exact
ratio) and its fit are printed as errors against that mode, per axle,
with the median time of a run. Also the platen-inertia correction of
``rigctl assess``: on a road drive, the RMS error of the wheel force from
the load cell against the true tyre force (a sim sensor measuring it), raw
and corrected.

    python tools/bench/bounce_modes.py [--repeats 2] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers.sim.plant import SimulatedRig
from rigctl.assess import wheel_forces
from rigctl.assess.bounce import run_bounce_test
from rigctl.config import RigConfig

VARIANTS = {
    "linear model": {"nonlinear": False},
    "linear springs, symmetric dampers": {
        "suspension": {"spring_law": "linear", "rebound_ratio": 1.0}
    },
    "linear springs, rebound 2:1": {"suspension": {"spring_law": "linear"}},
    "linear model, dampers x5": {"nonlinear": False, "suspension": {"damping_scale": 5.0}},
    "linear model, mass 0.7, k 1.2": {
        "nonlinear": False,
        "vehicle": {"mass_scale": 0.7, "stiffness_scale": 1.2},
    },
    "default (cubic springs)": {},
    "air springs": {"suspension": {"spring_law": "air"}},
    "cubic springs, dampers x5": {"suspension": {"damping_scale": 5.0}},
    "linear springs, friction 1.5 kN": {
        "suspension": {"spring_law": "linear", "rebound_ratio": 1.0, "friction_n": 1500.0}
    },
}


def _rig(sim: dict, extra: dict | None = None) -> RigConfig:
    return RigConfig.model_validate(
        {"monitoring": {"enabled": False}, "driver": {"settings": sim}, **(extra or {})}
    )


def _mode(rig: RigConfig) -> tuple[float, float]:
    ev = np.linalg.eigvals(SimulatedRig(rig).a_cont)
    lam = min((e for e in ev if 0 < e.imag / (2 * np.pi) < 4.0), key=lambda e: e.imag)
    return float(lam.imag / (2 * np.pi)), float(-lam.real / abs(lam))


def bounce_rows(repeats: int) -> list[dict]:
    rows = []
    for name, sim in VARIANTS.items():
        rig = _rig(sim)
        fd, zeta = _mode(rig)
        t0 = time.perf_counter()
        d = run_bounce_test(rig, repeats=repeats, play_options={"handle_signals": False}).to_dict()
        wall = time.perf_counter() - t0
        for axle, s in d["axles"].items():
            rows.append({
                "variant": name, "axle": axle, "mode_hz": fd, "mode_zeta": zeta,
                "annex_f_err_pct": 100 * (s["frequency_hz"] / fd - 1),
                "annex_zeta_err_pct": 100 * (s["damping_ratio"] / zeta - 1),
                "annex_D": s["damping_annex"], "exact_zeta": s["damping_ratio"],
                "fit_f_err_pct": 100 * (s["fit"]["frequency_hz"] / fd - 1),
                "fit_zeta_err_pct": 100 * (s["fit"]["damping_ratio"] / zeta - 1),
                "friction_fraction": s["friction_fraction"], "run_s": wall,
            })  # fmt: skip
    return rows


def platen_rows() -> list[dict]:
    from rigctl.cli import main
    from rigctl.io.mcap import read_time_history
    from rigctl.runtime.play import play_drive

    with tempfile.TemporaryDirectory() as tmp:
        target = Path(tmp) / "road.mcap"
        with contextlib.redirect_stdout(io.StringIO()):  # its JSON is not ours
            rc = main(
                [
                    "target",
                    "from-road",
                    "iso8608:C",
                    "--speed-kmh",
                    "85",
                    "--length-m",
                    "500",
                    "--seed",
                    "2",
                    "--settle-s",
                    "3",
                    "--wavelength-m",
                    "1.5,100",
                    "-o",
                    str(target),
                    "--json",
                ]
            )
        assert rc == 0
        drive = read_time_history(target, "/drive")
    rows = []
    chans = [c.model_dump() for c in RigConfig().channels]
    chans += [
        {"name": f"{a}_tyre", "unit": "N", "kind": "other", "range": [-5e5, 5e5]}
        for a in ("middle", "rear")
    ]
    sensors = {
        f"{a}_tyre": {"measures": "tyre_force", "noise_std": 1.0, "bits": 0}
        for a in ("middle", "rear")
    }
    for platen in (50.0, 100.0, 200.0):
        acts = [a.model_dump() | {"platen_mass_kg": platen} for a in RigConfig().actuators]
        rig = _rig(
            {"sensors": sensors, "actuator": {"platen_mass_kg": platen}},
            {"channels": chans, "actuators": acts},
        )
        r = play_drive(rig, drive, handle_signals=False)
        st = dict(zip(("middle", "rear"), r.static_load_n, strict=True))
        wf = wheel_forces(r.response, rig, static_n=st)
        for j, a in enumerate(("middle", "rear")):
            truth = r.response[f"{a}_tyre"]
            rows.append(
                {
                    "platen_kg": platen,
                    "axle": a,
                    "raw_err_n": float(np.std(r.response[f"{a}_load"] - truth)),
                    "corrected_err_n": float(np.std(wf.force_n[:, j] - truth)),
                    "dynamic_rms_n": float(np.std(truth)),
                }
            )
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows, platen = bounce_rows(args.repeats), platen_rows()
    if args.json:
        print(json.dumps({"bounce": rows, "platen": platen}))
        return 0
    print(f"bounce test vs the sim's linearised body mode ({args.repeats} drops per run)")
    print(
        f"{'variant':36s} {'axle':6s} {'mode Hz':>8s} {'zeta':>7s} {'Annex f':>8s} "
        f"{'zeta':>7s} {'fit f':>7s} {'zeta':>7s} {'D':>7s} {'fric':>5s} {'run s':>6s}"
    )
    for r in rows:
        fr = "-" if r["friction_fraction"] is None else f"{r['friction_fraction']:.2f}"
        print(
            f"{r['variant']:36s} {r['axle']:6s} {r['mode_hz']:8.4f} {r['mode_zeta']:7.4f} "
            f"{r['annex_f_err_pct']:+7.2f}% {r['annex_zeta_err_pct']:+6.1f}% "
            f"{r['fit_f_err_pct']:+6.2f}% {r['fit_zeta_err_pct']:+6.1f}% "
            f"{r['annex_D']:7.4f} {fr:>5s} {r['run_s']:6.1f}"
        )
    print("\nplaten inertia: wheel-force error against the true tyre force (RMS, N)")
    print(f"{'platen kg':>9s} {'axle':6s} {'raw':>8s} {'corrected':>10s} {'dynamic RMS':>12s}")
    for r in platen:
        print(
            f"{r['platen_kg']:9.0f} {r['axle']:6s} {r['raw_err_n']:8.1f} "
            f"{r['corrected_err_n']:10.1f} {r['dynamic_rms_n']:12.0f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
