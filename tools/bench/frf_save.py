"""Saving and loading an identification's FRF: as float64 array messages
(``/frf/arrays``, the current format) against the first format's JSON lists
inside the ``/frf`` record, side by side in one run.

The FRF has every measured channel of the rig (9) against both drives, with
ordinary and partial coherence, at the line counts of 4-s and 8-s segments
at 1 kHz; the excitation and response (60 s at 1 kHz) are written in both
cases, so the difference is the FRF's. Medians of interleaved repetitions.

Usage::

    python tools/bench/frf_save.py [--repeats 5] [--dir DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rigctl.dsp.frf import FrequencyResponse
from rigctl.io.mcap import write_mcap
from rigctl.iteration.identify import (
    EXCITATION_TOPIC,
    FRF_TOPIC,
    RESPONSE_TOPIC,
    SETTINGS_TOPIC,
    Identification,
    load_frf,
    save_identification,
)
from rigctl.signals import TimeHistory


def _identification(n_f: int) -> Identification:
    rng = np.random.default_rng(0)
    n_out, n_in = 9, 2
    shape = (n_out, n_in, n_f)
    frf = FrequencyResponse(
        np.linspace(0.0, 500.0, n_f), rng.standard_normal(shape) + 1j * rng.standard_normal(shape),
        rng.random((n_out, n_f)), ("middle_drive", "rear_drive"),
        tuple(f"out{i}" for i in range(n_out)), "H1", {"sample_rate_hz": 1000.0}, 14,
        rng.random(shape), rng.random(shape),
    )  # fmt: skip
    ex = TimeHistory(1000.0, ["middle_drive", "rear_drive"], rng.standard_normal((60_000, n_in)))
    resp = TimeHistory(1000.0, list(frf.output_names), rng.standard_normal((60_000, n_out)))
    return Identification(frf, ex, resp, {"seed": 0}, [])


def save_json_format(path: Path, ident: Identification) -> None:
    """The first format: the whole FRF as one JSON record."""
    write_mcap(
        path,
        {EXCITATION_TOPIC: ident.excitation, RESPONSE_TOPIC: ident.response},
        records={FRF_TOPIC: [ident.frf.to_dict()], SETTINGS_TOPIC: [dict(ident.settings)]},
        metadata={"created_by": "rigctl identify", "kind": "frf"},
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--dir", default="/dev/shm" if os.path.isdir("/dev/shm") else None)
    args = p.parse_args(argv)
    print(f"FRF files: 9 outputs x 2 inputs, median of {args.repeats} repetitions (s)")
    print(f"{'lines':>6} {'save json':>10} {'save arrays':>12} {'ratio':>6} "
          f"{'load json':>10} {'load arrays':>12} {'ratio':>6}")  # fmt: skip
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        for n_f in (2001, 4001):
            ident = _identification(n_f)
            paths = {"json": Path(tmp) / "json.mcap", "arrays": Path(tmp) / "arrays.mcap"}
            savers = {"json": save_json_format, "arrays": save_identification}
            t: dict[str, list[float]] = {k: [] for k in ("save json", "save arrays",
                                                          "load json", "load arrays")}  # fmt: skip
            for rep in range(args.repeats + 1):  # the first round warms up
                for k, save in savers.items():
                    t0 = time.perf_counter()
                    save(paths[k], ident)
                    t1 = time.perf_counter()
                    back = load_frf(paths[k])
                    t2 = time.perf_counter()
                    if rep:
                        t[f"save {k}"].append(t1 - t0)
                        t[f"load {k}"].append(t2 - t1)
                    if back.H.tobytes() != ident.frf.H.tobytes():
                        raise SystemExit(f"{k}: the FRF did not round-trip bit-exact")
            m = {k: statistics.median(v) for k, v in t.items()}
            save_ratio = m["save json"] / m["save arrays"]
            load_ratio = m["load json"] / m["load arrays"]
            print(f"{n_f:>6} {m['save json']:>10.4f} {m['save arrays']:>12.4f} "
                  f"{save_ratio:>6.1f} {m['load json']:>10.4f} "
                  f"{m['load arrays']:>12.4f} {load_ratio:>6.1f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
