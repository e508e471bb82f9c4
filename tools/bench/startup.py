"""Start-up time of the ``rigctl`` command.

Each case is a fresh interpreter, run ``--repeats`` times; the figure is the
median wall time (s). Cases:

- ``import numpy``: ``python -c "import numpy"``, the baseline;
- ``rigctl --help``;
- ``rigctl info <example mcap>`` (``config/examples/iso8608-c-85kmh.mcap``);
- ``rigctl model transfer`` of the tanker at 20 speeds (10-105 km/h).

The ratio is median / baseline median. Goals: ``--help`` within
1.5x the baseline, ``info`` within 3x. The command runs ``rigctl.cli.main``
from the source tree given by ``--root`` (default: this checkout), so the same
script measures another checkout (an older commit in a ``git worktree``)
with the same interpreter and packages.

Usage::

    python tools/bench/startup.py [--repeats 9] [--root PATH] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

GOALS = {"rigctl --help": 1.5, "rigctl info": 3.0}

# Runs main() of the rigctl package found first on sys.path: the checkout in
# the working directory ('' is sys.path[0] for python -c).
_MAIN = "import sys; from rigctl.cli import main; sys.exit(main(sys.argv[1:]))"


def _cases(root: Path) -> dict[str, list[str]]:
    mcap = root / "config" / "examples" / "iso8608-c-85kmh.mcap"
    vehicle = root / "config" / "vehicles" / "tanker-optimised.toml"
    speeds = ",".join(str(v) for v in range(10, 110, 5))  # 20 speeds
    py = sys.executable
    return {
        "import numpy": [py, "-c", "import numpy"],
        "rigctl --help": [py, "-c", _MAIN, "--help"],
        "rigctl info": [py, "-c", _MAIN, "info", str(mcap)],
        "rigctl model transfer (20 speeds)": [
            py,
            "-c",
            _MAIN,
            "model",
            "transfer",
            str(vehicle),
            "--speed-kmh",
            speeds,
            "--json",
        ],
    }


def _time(cmd: list[str], root: Path) -> tuple[float, int]:
    t0 = time.perf_counter()
    proc = subprocess.run(
        cmd, cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False
    )
    return time.perf_counter() - t0, proc.returncode


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=9, help="runs per case (default 9)")
    ap.add_argument(
        "--root",
        type=Path,
        default=Path(__file__).resolve().parents[2],
        help="the checkout whose rigctl is measured (default: this one)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    root = args.root.resolve()
    check = subprocess.run(
        [sys.executable, "-c", "import rigctl; print(rigctl.__file__)"],
        cwd=root,
        capture_output=True,
        text=True,
        check=True,
    )
    cases = _cases(root)
    times: dict[str, list[float]] = {name: [] for name in cases}
    codes: dict[str, set[int]] = {name: set() for name in cases}
    # Interleaved rounds: a load spike on the shared machine hits every case alike.
    for _ in range(args.repeats):
        for name, cmd in cases.items():
            t, rc = _time(cmd, root)
            times[name].append(t)
            codes[name].add(rc)
    base = statistics.median(times["import numpy"])
    rows = []
    for name in cases:
        med = statistics.median(times[name])
        rows.append(
            {
                "case": name,
                "median_s": med,
                "min_s": min(times[name]),
                "ratio": med / base,
                "goal_ratio": GOALS.get(name),
                "exit_codes": sorted(codes[name]),
            }
        )
    if args.json:
        print(json.dumps({"rigctl": check.stdout.strip(), "repeats": args.repeats, "cases": rows}))
        return 0
    print(f"rigctl from {check.stdout.strip()}; median of {args.repeats} runs")
    print(f"{'case':<36} {'median s':>9} {'min s':>7} {'ratio':>7} {'goal':>6}  exit")
    for r in rows:
        goal = "" if r["goal_ratio"] is None else f"{r['goal_ratio']:.1f}x"
        print(
            f"{r['case']:<36} {r['median_s']:>9.3f} {r['min_s']:>7.3f} "
            f"{r['ratio']:>6.2f}x {goal:>6}  {','.join(map(str, r['exit_codes']))}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
