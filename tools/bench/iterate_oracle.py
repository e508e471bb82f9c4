"""Benchmark: how far could a drive update go with the simulated rig's exact model?

The goal is 3% RMS error on both LVDTs within 5 iterations on the
default simulated rig and the shipped target. rigctl's updates only know
what they measure: a low-level FRF and the iterations' own pairs. This
script asks what exact knowledge of the sim would buy. It replaces the
update of ``rigctl iterate`` with a Newton-like step on the sim's own
equations (:mod:`drivers.sim.linear`): the rig's exact linear FRF ``H``
(post commands to the three LVDTs, actuator loop and command delay
included), and the exact FRF ``G`` from the nonlinear suspension tensions
``n_i`` (the inputs the plant adds to its linear part) to the LVDTs. With

    r = H d + G n(r),

a response that equals the target needs ``H d = T - G n(T)``, so each step is

    d_{k+1} = d_k + g H^-1 [w (T - r_k) - G (n(T*) - n(r_k))]

on the middle and rear LVDTs, where ``T*`` is the target deflection of the
middle and rear suspensions together with the front deflection the step
itself predicts (two fixed-point passes), and ``w`` the tyre lift-off weight
of :mod:`rigctl.iteration.liftoff`. The first drive, the fades, the drive
limits, the divergence guard and the session are rigctl's own
(``rigctl.iteration.run``), so the rows differ only in the update.

Rows: the default update (``newton``: two steps on rigctl's calibrated
vehicle model, then Anderson) for reference; the exact linear model alone;
the exact model with the exact spring law (cubic progression); the same with
the asymmetric dampers too; and the spring-law row without the lift-off
weight. Model steps alone stall at ~3.5% from the third on even with exact
knowledge: what they leave (the tyre lift-offs and what follows them, the
damper sag below the correction band, the valve-flow limit, the noise) is
not in the model, which is why ``newton`` hands over to the data-driven
Anderson step after two.

This uses the simulator's internals on purpose and is a benchmark only:
nothing in ``rigctl/`` may know the simulator's equations. Usage::

    python tools/bench/iterate_oracle.py [--iterations 6] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import tempfile
import time
from pathlib import Path
from typing import ClassVar

import numpy as np
from scipy.fft import next_fast_len

import rigctl.iteration.run as run_module
from drivers.sim.plant import SimulatedRig
from rigctl.config import load_rig_config
from rigctl.iteration import IterationSettings, identify_rig, run_session, save_identification
from rigctl.iteration.identify import IdentifySettings
from rigctl.iteration.update import DriveIterator

ROOT = Path(__file__).resolve().parents[2]
TARGET = ROOT / "config" / "examples" / "iso8608-c-85kmh.mcap"
LVDTS = ("front_lvdt", "middle_lvdt", "rear_lvdt")
#: Columns of the sim's linear input vector (drivers/sim/linear.py):
#: post commands r2, r3, then the suspension tension corrections n1..n3.
POST_INPUTS = slice(0, 2)
TENSION_INPUTS = slice(2, 5)
#: Fixed-point passes for the front deflection the step predicts.
FRONT_PASSES = 2
#: Frequencies (Hz) where the exact and the identified FRF are compared.
CHECK_HZ = np.array([0.5, 2.5, 3.0, 5.0])


class ExactModel:
    """The sim's linear part as frequency responses, and its suspension law.

    Parameters
    ----------
    rig : RigConfig
        The rig whose ``driver.settings`` the sim is built from.
    """

    def __init__(self, rig) -> None:
        sim = SimulatedRig(rig)
        names = [c.name for c in rig.channels]
        rows = [names.index(n) for n in LVDTS]
        n_in = sim.b_cont.shape[1]
        readings = sim.linear.readings[rows]
        self._c, self._d = readings[:, n_in:], readings[:, :n_in]
        self._eig, vec = np.linalg.eig(sim.a_cont)
        self._cv = self._c @ vec
        self._vib = np.linalg.solve(vec, sim.b_cont)
        self.delay_s = sim.settings.actuator.delay_s
        self.trailer = sim.trailer
        self.suspension = sim.settings.suspension

    def frf(self, f_hz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``H`` (3 LVDTs x 2 post commands) and ``G`` (3 LVDTs x 3 tensions), (o, i, f)."""
        s = 2j * np.pi * np.asarray(f_hz)
        full = (
            np.einsum("ok,kf,ki->oif", self._cv, 1.0 / (s[None, :] - self._eig[:, None]), self._vib)
            + self._d[:, :, None]
        )
        h = full[:, POST_INPUTS] * np.exp(-s * self.delay_s)
        return h, full[:, TENSION_INPUTS]

    def tension(self, deflection: np.ndarray, fs: float, *, dampers: bool) -> np.ndarray:
        """The nonlinear suspension tension (N) for deflections (m), (n, 3)."""
        tp, sus = self.trailer, self.suspension
        out = tp.spring_n_m * sus.progression * deflection**3 / sus.reference_m**2
        if dampers:
            v = np.gradient(deflection, 1.0 / fs, axis=0)
            r = sus.rebound_ratio
            side = np.where(v > 0, 2.0 * r / (1.0 + r), 2.0 / (1.0 + r))
            out = out + (side - 1.0) * tp.damper_n_s_m * v
        return out


class ExactModelIterator(DriveIterator):
    """:class:`DriveIterator` whose step is the exact-model Newton step above."""

    #: Set by :func:`exact_update` (run_session builds the iterator itself).
    model_options: ClassVar[dict] = {}

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.exact: ExactModel = self.model_options["model"]
        self._lvdts: dict[int, np.ndarray] = {}
        self._k = 0
        self._cache: dict[int, tuple] = {}

    def step(self, k, drive, response):
        self._k = k
        self._lvdts[k] = response.select(list(LVDTS)).samples
        result = super().step(k, drive, response)
        keep = {k, self.best[0]}
        self._lvdts = {j: v for j, v in self._lvdts.items() if j in keep}
        return result

    def _responses(self, n_fft: int, fs: float) -> tuple:
        if n_fft not in self._cache:
            f = np.fft.rfftfreq(n_fft, 1.0 / fs)
            h, g = self.exact.frf(f)
            lo, hi = self.settings.band_hz
            band = (f >= lo) & (f <= hi)
            h_inv = np.zeros((2, 2, f.size), complex)
            h_inv[:, :, band] = np.linalg.inv(h[1:, :, band].transpose(2, 0, 1)).transpose(1, 2, 0)
            self._cache = {n_fft: (h, g, h_inv)}
        return self._cache[n_fft]

    def _next(self, drive, resp, base_d, base_r, *, diverged, weight):
        opts = self.model_options
        t, fs = self.target, self.target.sample_rate
        names = list(self.inverse.input_names)
        base_k = self.best[0] if diverged else self._k
        d = base_d.select(names).samples
        lvdt = self._lvdts[base_k]
        n = d.shape[0]
        n_fft = next_fast_len(2 * n, real=True)
        h, g, h_inv = self._responses(n_fft, fs)

        def spectrum(x):
            return np.fft.rfft(x - x.mean(axis=0), n_fft, axis=0).T

        tgt = t.samples - t.samples.mean(axis=0)
        e = tgt - (base_r.samples - base_r.samples.mean(axis=0))
        if weight is not None and opts["liftoff_weight"]:
            e = e * weight[:, None]
        err = spectrum(e)
        n_now = self.exact.tension(lvdt, fs, dampers=opts["dampers"])
        front = lvdt[:, 0]
        step = np.einsum("oif,if->of", h_inv, err)
        for _ in range(FRONT_PASSES if opts["nonlinear"] else 0):
            want = np.column_stack([front, tgt + lvdt[:, 1:].mean(axis=0)])
            dn = spectrum(self.exact.tension(want, fs, dampers=opts["dampers"]) - n_now)
            change = np.einsum("oif,if->of", g, dn)
            step = np.einsum("oif,if->of", h_inv, err - change[1:])
            front_change = np.einsum("if,if->f", h[0], step) + change[0]
            front = lvdt[:, 0] + np.fft.irfft(front_change, n_fft)[:n]
        new = d + self.settings.gain * self.scale * np.fft.irfft(step.T, n_fft, axis=0)[:n]
        return base_d.select(names).replace(samples=new)


@contextlib.contextmanager
def exact_update(**options):
    """Run ``rigctl.iteration.run`` with :class:`ExactModelIterator` inside."""
    saved = run_module.DriveIterator
    ExactModelIterator.model_options = options
    run_module.DriveIterator = ExactModelIterator
    try:
        yield
    finally:
        run_module.DriveIterator = saved


CASES = (
    ("default update (newton)", None),
    ("exact linear model", {"nonlinear": False, "dampers": False, "liftoff_weight": True}),
    ("exact model + spring law", {"nonlinear": True, "dampers": False, "liftoff_weight": True}),
    (
        "exact model + springs + dampers",
        {"nonlinear": True, "dampers": True, "liftoff_weight": True},
    ),
    (
        "exact model + springs, no lift-off weight",
        {"nonlinear": True, "dampers": False, "liftoff_weight": False},
    ),
)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rig = load_rig_config(env={})
    tol = rig.iteration.tolerance_pct
    model = ExactModel(rig)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        ident = identify_rig(
            rig, IdentifySettings.from_config(rig.iteration.identify), handle_signals=False
        )
        frf = tmp / "frf.mcap"
        save_identification(frf, ident)
        # Sanity check of the exact model against the rig: away from the
        # lightly damped body modes (where the 8 s identification smears) the
        # identified FRF must agree with it to within its random error.
        h_exact, _ = model.frf(CHECK_HZ)
        h_ident = (
            ident.frf.interpolate(CHECK_HZ)
            .select(outputs=list(LVDTS[1:]), inputs=rig.drive_channels)
            .H
        )
        check = np.abs(h_ident - h_exact[1:]).max(axis=(0, 1)) / np.abs(h_exact[1:]).max(
            axis=(0, 1)
        )
        settings = IterationSettings.from_config(rig.iteration, max_iterations=args.iterations)
        for i, (label, options) in enumerate(CASES):
            t0 = time.perf_counter()
            ctx = (
                contextlib.nullcontext()
                if options is None
                else exact_update(model=model, **options)
            )
            with ctx:
                res = run_session(
                    rig,
                    TARGET,
                    tmp / f"case{i}",
                    settings=settings,
                    frf_path=frf,
                    play_options={"handle_signals": False},
                )
            per = [h["rms_error_pct"] for h in res.history]
            reached = next(
                (h["iteration"] for h in res.history if max(h["rms_error_pct"].values()) <= tol),
                None,
            )
            rows.append(
                {
                    "case": label,
                    "per_iteration": per,
                    "iterations_to_tolerance": reached,
                    "stopped": res.stopped,
                    "wall_s": time.perf_counter() - t0,
                }
            )
    frf_check = dict(zip(CHECK_HZ.tolist(), (100 * check).tolist(), strict=True))
    if args.json:
        print(
            json.dumps(
                {
                    "target": str(TARGET.relative_to(ROOT)),
                    "tolerance_pct": tol,
                    "exact_vs_identified_frf_pct": frf_check,
                    "cases": rows,
                }
            )
        )
        return 0
    print(
        f"target {TARGET.relative_to(ROOT)}, tolerance {tol:g}% RMS; "
        f"middle/rear LVDT RMS error % per iteration"
    )
    print(
        "exact vs identified FRF (middle/rear LVDT rows), largest difference / |H|: "
        + ", ".join(f"{f:g} Hz {v:.1f}%" for f, v in frf_check.items())
    )
    for r in rows:
        reach = "-" if r["iterations_to_tolerance"] is None else r["iterations_to_tolerance"]
        per = "  ".join("/".join(f"{v:.2f}" for v in p.values()) for p in r["per_iteration"])
        print(f"{r['case']:<42} tol at {reach!s:>2}  {per}  ({r['stopped']})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
