"""Benchmark: the example test programme on the simulated rig (the goal: under
10 minutes of CPU time on this machine), and its resumption after a kill.

1. ``rigctl programme run config/examples/programme-tanker.toml`` (3 roads x 3
   speeds, then the bounce test) in a subprocess, ``--repeats`` times: the CPU
   time (user + system of the subprocess and its children,
   ``resource.getrusage(RUSAGE_CHILDREN)``) and the wall time, median and
   range;
2. resumption: the same programme started again in a fresh directory,
   killed (SIGKILL) while its third case runs, then run again on that
   directory: the cases finished before the kill are not run again
   (``attempts`` 1 in the state file), the one in progress is (2), and every
   case's DLC and fourth-power force equal those of the uninterrupted run;
3. ``rigctl programme report`` of the first run: its figures counted and
   each PNG decoded.

Usage::

    python tools/bench/programme.py [--repeats 1] [--keep DIR] [--json]
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import re
import resource
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PROGRAMME = ROOT / "config" / "examples" / "programme-tanker.toml"
STATE = "programme.json"


def _cmd(out: Path) -> list[str]:
    return [
        sys.executable, "-m", "rigctl", "programme", "run", str(PROGRAMME),
        "-o", str(out), "--no-monitor", "--virtual", "--json",
    ]  # fmt: skip


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("RIGCTL_CONFIG", None)  # the built-in simulated rig
    env.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="rigctl-bench-"))
    return env


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed_run(out: Path) -> tuple[float, float, dict]:
    """(CPU s, wall s, the run's JSON) of one whole programme."""
    cpu0, t0 = _children_cpu(), time.perf_counter()
    done = subprocess.run(
        _cmd(out), env=_env(), cwd=ROOT, capture_output=True, text=True, check=False
    )
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    if done.returncode not in (0, 1):
        raise SystemExit(f"programme run failed ({done.returncode}):\n{done.stderr}")
    return cpu, wall, json.loads(done.stdout)


def _steps(out: Path) -> dict:
    try:
        return json.loads((out / STATE).read_text())["steps"]
    except (FileNotFoundError, ValueError):
        return {}


def resumption(out: Path, reference: dict) -> dict:
    """Kill a run while its third case runs, run it again, compare."""
    cases = [k for k, s in reference["steps"].items() if s["kind"] == "case"]
    victim = cases[2]
    proc = subprocess.Popen(
        _cmd(out), env=_env(), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    while _steps(out).get(victim, {}).get("status") != "running":
        if proc.poll() is not None:
            raise SystemExit(f"the run ended before it was killed:\n{proc.stderr.read()}")  # type: ignore[union-attr]
        time.sleep(0.02)
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    at_kill = {k: s["status"] for k, s in _steps(out).items()}
    t0 = time.perf_counter()
    cpu0 = _children_cpu()
    done = subprocess.run(
        _cmd(out), env=_env(), cwd=ROOT, capture_output=True, text=True, check=False
    )
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    after = json.loads(done.stdout)["steps"]
    worst = 0.0
    for k in cases:
        a = reference["steps"][k]["result"]["assessment"]["axles"]
        b = after[k]["result"]["assessment"]["axles"]
        for axle in a:
            for m in ("dlc", "fourth_power"):
                worst = max(worst, abs(b[axle][m] - a[axle][m]) / abs(a[axle][m]))
    return {
        # the step running when the kill landed (the victim may have finished
        # in the second waited, and the next one begun)
        "killed_in": ", ".join(k for k, st in at_kill.items() if st == "running") or "-",
        "done_at_kill": [k for k, s in at_kill.items() if s == "done"],
        "attempts": {k: after[k]["attempts"] for k in after},
        "redone": [k for k in after if after[k]["attempts"] > 1],
        "resume_cpu_s": cpu,
        "resume_wall_s": wall,
        "worst_relative_difference": worst,
        "exit": done.returncode,
    }


def report(out: Path, html: Path) -> dict:
    done = subprocess.run(
        [sys.executable, "-m", "rigctl", "programme", "report", str(out), "-o", str(html)],
        env=_env(), cwd=ROOT, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if done.returncode != 0:
        raise SystemExit(f"programme report failed:\n{done.stderr}")
    page = html.read_text()
    pngs = [base64.b64decode(b) for b in re.findall(r'src="data:image/png;base64,([^"]+)"', page)]
    return {
        "figures": len(pngs),
        "png_ok": all(p.startswith(b"\x89PNG\r\n\x1a\n") and len(p) > 10_000 for p in pngs),
        "bytes": html.stat().st_size,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1, help="whole runs timed (median printed)")
    ap.add_argument("--keep", metavar="DIR", help="work in DIR (kept) instead of a temporary one")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="programme-bench-"))
    base.mkdir(parents=True, exist_ok=True)
    runs = [timed_run(base / f"whole-{k}") for k in range(args.repeats)]
    cpu = [r[0] for r in runs]
    wall = [r[1] for r in runs]
    reference = runs[0][2]
    res = resumption(base / "resumed", reference)
    rep = report(base / "whole-0", base / "report.html")
    out = {
        "programme": str(PROGRAMME.relative_to(ROOT)),
        "cases": sum(1 for s in reference["steps"].values() if s["kind"] == "case"),
        "ok": reference["ok"],
        "bounce_pass": reference["bounce_pass"],
        "cpu_s": {"median": statistics.median(cpu), "min": min(cpu), "max": max(cpu)},
        "wall_s": {"median": statistics.median(wall), "min": min(wall), "max": max(wall)},
        "resumption": res,
        "report": rep,
        "directory": str(base),
    }
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"example programme {out['programme']}: {out['cases']} cases + bounce test")
    print(
        f"  whole run x{args.repeats}: CPU {out['cpu_s']['median']:.1f} s median "
        f"({out['cpu_s']['min']:.1f}-{out['cpu_s']['max']:.1f}; goal < 600 s), wall "
        f"{out['wall_s']['median']:.1f} s median; every case converged: {out['ok']}; "
        f"bounce test pass: {out['bounce_pass']}"
    )
    print(
        f"  resumption: killed in {res['killed_in']} with {len(res['done_at_kill'])} steps done; "
        f"rerun redid {res['redone']} only; CPU {res['resume_cpu_s']:.1f} s, wall "
        f"{res['resume_wall_s']:.1f} s; worst relative difference of DLC / fourth power "
        f"against the uninterrupted run {res['worst_relative_difference']:.2e}; exit {res['exit']}"
    )
    print(
        f"  report: {rep['figures']} figures, every PNG decoded: {rep['png_ok']}, "
        f"{rep['bytes'] / 1e3:.0f} kB"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
