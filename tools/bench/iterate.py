"""Benchmark: drive iteration on the default simulated rig (the 3%-in-5-iterations goal).

Everything runs on the default simulated rig (nonlinear, sensor noise) and
the shipped target ``config/examples/iso8608-c-85kmh.mcap``, in one run:

1. one identification (the rig's defaults), shared by every session below;
2. the classic constant-gain update against the improved ones, side by side
   (``anderson``: the describing step, the model re-fitted at the test
   level, :mod:`rigctl.iteration.updates.describing`, from the
   Anderson-mixed pair of the last two iterations,
   :mod:`rigctl.iteration.updates.anderson`, at the config gain (1.0) and at 0.8, and
   without the end fades and the tyre lift-off weight,
   :mod:`rigctl.iteration.liftoff`; ``newton``, the default: Newton steps on
   the vehicle model calibrated from the iterations, then Anderson,
   :mod:`rigctl.iteration.updates.newton`, with 2 (the default), 1 and 3 model
   steps, and with rigctl's vehicle data 15-20% off): RMS error per
   iteration, iterations to reach the tolerance, final (best) error; the
   same with the correction band narrowed to 0.3-16 Hz;
3. the same (config band) on the target scaled by 0.5 (a milder excursion of the
   progressive springs), to show where the linear update's reach ends, and
   the classic, anderson and newton updates on two other class C roads made
   the same way (:data:`OTHER_ROADS`), to show how far the shipped target's
   figures carry; and anderson and newton on the sim with one nonlinearity
   taken away at a time (:data:`SIM_VARIANTS`), to show which one limits
   them;
4. the noise floor: the best drive played twice more, the RMS of the two
   responses' difference / sqrt(2), and the sensor-noise estimate
   ``noise_std / rms(target)`` (:func:`rigctl.dsp.metrics.noise_floor_pct`);
5. the first-iteration error of the model-based drive (``/drive`` of the
   target file) against the FRF-inverse drive;
6. with ``--accel-rsp FILE.rsp`` (a measured RPC III file of wheel
   accelerations in g, such as a Belgian pave recording at 256 Hz), the
   acceleration target: the middle and rear axle vertical accelerations
   (mean of left and right wheel of axles 2 and 3, g -> m/s^2, resampled to
   the rig rate, band-limited), iterated on the sim's
   ``middle_accel``/``rear_accel``;
7. the compute time and peak memory of identify + update on a 1 hour,
   1 kHz record, by calling ``tools/bench/iterate_dsp.py``,
   and of one step of each of rigctl iterate's updates on such a record.

Prints a table (``--json``: one JSON object). Usage::

    python tools/bench/iterate.py [--iterations 5] [--skip-dsp] [--accel-rsp FILE.rsp] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rigctl.config import load_rig_config
from rigctl.dsp.metrics import noise_floor_pct
from rigctl.io import read_time_history
from rigctl.io.mcap import write_mcap
from rigctl.iteration import IterationSettings, identify_rig, run_session, save_identification
from rigctl.iteration.identify import IdentifySettings
from rigctl.iteration.update import UPDATES
from rigctl.signals import Channel, TimeHistory

ROOT = Path(__file__).resolve().parents[2]
TARGET = ROOT / "config" / "examples" / "iso8608-c-85kmh.mcap"
G = 9.80665
LVDT_NOISE_STD_M = 2e-5  # the sim's default LVDT noise (drivers/sim/sensors.py)
ACCEL_BAND_HZ = (2.0, 25.0)
NARROW_BAND_HZ = (0.3, 16.0)
ACCEL_SECONDS = (60.0, 120.0)
#: Sim variants (driver.settings.suspension) that take one nonlinearity away,
#: each identified afresh: which of them limits the iteration.
SIM_VARIANTS = (
    ("linear springs (progression 0)", {"progression": 0.0}),
    ("symmetric dampers (rebound 1)", {"rebound_ratio": 1.0}),
)
#: Other roads made like the shipped target (seed, speed km/h, length m): how
#: far its figures carry to roads the defaults were not chosen on.
OTHER_ROADS = ((5, 85, 1280), (7, 70, 1100))


def _session(rig, target, frf, tmp, name, **changes):
    s = IterationSettings.from_config(rig.iteration, **changes)
    t0 = time.perf_counter()
    res = run_session(
        rig, target, tmp / name, settings=s, frf_path=frf, play_options={"handle_signals": False}
    )
    return res, time.perf_counter() - t0


def _reached(res, tol):
    for h in res.history:
        if max(h["rms_error_pct"].values()) <= tol:
            return h["iteration"]
    return None


def _row(label, res, tol, wall):
    worst = [max(h["rms_error_pct"].values()) for h in res.history]
    return {
        "case": label,
        "iterations_to_tolerance": _reached(res, tol),
        "best_rms_error_pct": res.rms_error_pct,
        "worst_per_iteration": worst,
        "converged": res.converged,
        "wall_s": wall,
        "notices": [n for n in res.notices if "grew" in n or "clipped" in n],
    }


def _noise_floor(rig, res):
    from drivers.base import create_driver
    from rigctl.runtime.play import play_drive

    drive = read_time_history(res.best_drive, "/drive")
    target = read_time_history(res.session / "target.mcap", "/target")
    drv = create_driver(rig)
    try:
        drv.configure()
        r = [
            play_drive(rig, drive, driver=drv, handle_signals=False)
            .response.select(target.names)
            .samples
            for _ in range(2)
        ]
    finally:
        drv.close()
    t = target.samples - target.samples.mean(axis=0)
    diff = (r[0] - r[0].mean(axis=0)) - (r[1] - r[1].mean(axis=0))
    repeat = 100 * np.sqrt(np.mean(diff**2, axis=0)) / np.sqrt(2) / np.sqrt(np.mean(t**2, axis=0))
    sensor = noise_floor_pct(target, LVDT_NOISE_STD_M)
    return {
        "repeat_pct": dict(zip(target.names, repeat.tolist(), strict=True)),
        "sensor_noise_pct": dict(zip(target.names, sensor.tolist(), strict=True)),
    }


@contextlib.contextmanager
def _vehicle_data_off():
    """rigctl's vehicle model built from data 15-20% off (the sim keeps the
    true vehicle): stiffnesses +15%, I_r -15%, lambda -30%, tyres +20%,
    unsprung masses +20% (the one factor the calibration does not fit)."""
    from rigctl.iteration import run as run_module

    real = run_module._iterator

    def off(rig, frf, target, settings, **kw):
        v = rig.vehicle
        wrong = v.model_copy(
            update={
                "stiffness_per_mass": [1.15 * k for k in v.stiffness_per_mass],
                "inertia_ratio": 0.85 * v.inertia_ratio,
                "damping_lambda_s": 0.7 * v.damping_lambda_s,
                "tyre_stiffness_n_m": [1.2 * k for k in v.tyre_stiffness_n_m],
                "unsprung_mass_kg": [1.2 * m for m in v.unsprung_mass_kg],
            }
        )
        return real(rig.model_copy(update={"vehicle": wrong}), frf, target, settings, **kw)

    run_module._iterator = off
    try:
        yield
    finally:
        run_module._iterator = real


def _accel_target(rig, tmp: Path, source: Path) -> Path:
    """Middle/rear axle vertical acceleration (m/s^2) at the rig rate, band-limited,
    from an RPC III file of wheel accelerations in g (``source``)."""
    from rigctl.dsp.bands import band_weight

    rec = read_time_history(source)
    names = rec.names

    def mean_of(tag_l: str, tag_r: str) -> np.ndarray:
        cols = [i for i, n in enumerate(names) if tag_l in n or tag_r in n]
        assert len(cols) == 2, (tag_l, names)
        return rec.samples[:, cols].mean(axis=1) * G

    x = np.stack([mean_of("@LM_", "@RM_"), mean_of("@LR_", "@RR_")], axis=1)
    th = TimeHistory(rec.sample_rate, ["middle_accel", "rear_accel"], x)
    th = th.slice(*ACCEL_SECONDS).resample(rig.sample_rate_hz)
    n = th.n_samples
    f = np.fft.rfftfreq(n, 1 / th.sample_rate)
    spec = np.fft.rfft(th.samples - th.samples.mean(axis=0), axis=0)
    spec *= band_weight(f, ACCEL_BAND_HZ, edge_octaves=0.5)[:, None]
    y = np.fft.irfft(spec, n=n, axis=0)
    k = round(2.0 * th.sample_rate)  # 2 s fades: the rig starts and ends at rest
    env = np.ones(n)
    env[:k] = np.sin(np.linspace(0, np.pi / 2, k)) ** 2
    env[-k:] = env[:k][::-1]
    chans = [Channel(c, "m/s^2", "accel", f"{c} from {source.name}") for c in th.names]
    out = TimeHistory(
        th.sample_rate,
        chans,
        y * env[:, None],
        {"source": str(source), "band_hz": list(ACCEL_BAND_HZ)},
    )
    p = tmp / "pave-accel.mcap"
    write_mcap(p, {"/target": out})
    return p


def _other_road(tmp: Path, seed: int, speed_kmh: float, length_m: float) -> Path:
    """A target made as the shipped one, from another ISO 8608 class C road."""
    from rigctl.cli import main as cli

    p = tmp / f"road-{seed}-{speed_kmh:g}kmh.mcap"
    with contextlib.redirect_stdout(io.StringIO()):  # its --json summary is not ours
        rc = cli(
            [
                "target",
                "from-road",
                "iso8608:C",
                "--speed-kmh",
                str(speed_kmh),
                "--length-m",
                str(length_m),
                "--seed",
                str(seed),
                "--settle-s",
                "3",
                "--wavelength-m",
                "1.2,100",
                "-o",
                str(p),
                "--json",
            ]
        )
    if rc != 0:
        raise RuntimeError(f"target from-road failed for seed {seed}")
    return p


def _h_record(hours: float, fs: float):
    """H's synthetic 2x2 record (tools/bench/iterate_dsp.py) and its FRF."""
    import importlib.util

    from rigctl.dsp.frf import estimate_frf

    spec = importlib.util.spec_from_file_location(
        "iterate_dsp", ROOT / "tools" / "bench" / "iterate_dsp.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    x, y = mod._record(2, 2, hours * 3600.0, fs)
    return x, y, estimate_frf(x, y, fs, segment_length=round(8 * fs))


def _timed(step, hours: float, repeat: int) -> dict:
    """Median wall time of ``repeat`` calls, and the peak traced allocation of one more."""
    import tracemalloc

    walls = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        step()
        walls.append(time.perf_counter() - t0)
    tracemalloc.start()
    step()
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    return {"median_s": float(np.median(walls)), "peak_alloc_mb": peak, "hours": hours}


def _step_timing(kind: str, hours: float = 1.0, fs: float = 1000.0, repeat: int = 3) -> dict:
    """Time one ``describing`` or ``anderson`` step (re-fit on the fine grid,
    mixing, inverse, filtering) on H's synthetic 1 h 2x2 record."""
    from rigctl.iteration.updates.anderson import anderson_update
    from rigctl.iteration.updates.describing import describing_update

    x, y, frf = _h_record(hours, fs)
    opts = {
        "method": "tikhonov",
        "regularisation": 1e-3,
        "condition_limit": 1e3,
        "band_hz": (0.3, 40.0),
    }
    weight = np.ones(x.shape[0])

    def step():
        if kind == "anderson":
            return anderson_update(
                frf,
                x,
                1.1 * y,
                y,
                fs,
                previous=(0.9 * x, 0.95 * y),
                gain=1.0,
                inverse_options=opts,
                error_weight=weight,
            )
        return describing_update(
            frf, x, 1.1 * y, y, fs, gain=1.0, inverse_options=opts, error_weight=weight
        )

    return _timed(step, hours, repeat)


def _newton_timing(hours: float = 1.0, fs: float = 1000.0, repeat: int = 2) -> dict:
    """Time one model step of the ``newton`` update (the model built, the pair's
    spectra, the calibration with its grid start, the step) on a 1 h record:
    H's synthetic drives, and the default vehicle's linear deflections for them
    through a 30 Hz servo (what the calibration fits)."""
    from rigctl.dsp.filtering import apply_frequency_response
    from rigctl.dsp.frf import FrequencyResponse
    from rigctl.iteration.updates.newton import NewtonModel
    from rigctl.vehicle.onrig import RigVehicleModel

    rig = load_rig_config(env={})
    vehicle = RigVehicleModel.from_config(rig.vehicle)
    x, _, _ = _h_record(hours, fs)
    x = 0.01 * x / x.std(axis=0)
    f = np.arange(0.0, fs / 2 + 1e-9, 0.125)
    a = np.zeros((2, 2, f.size), dtype=complex)
    a[0, 0] = a[1, 1] = np.exp(-2j * np.pi * f * 0.002) / (1 + 1j * f / 30.0)
    h = np.einsum("oaf,aif->oif", vehicle.post_response(f), a)
    lvdts = ("front_lvdt", "middle_lvdt", "rear_lvdt")
    posts = ("middle_actuator", "rear_actuator")
    frf = FrequencyResponse(
        f,
        np.concatenate([h, a]),
        np.ones((5, f.size)),
        ("middle_drive", "rear_drive"),
        (*lvdts, *posts),
    )
    r3 = apply_frequency_response(x, fs, h, freq_hz=f)
    opts = {
        "method": "tikhonov",
        "regularisation": 1e-3,
        "condition_limit": 1e3,
        "band_hz": (0.3, 40.0),
    }

    def step():
        model = NewtonModel(
            vehicle,
            frf,
            drive_channels=("middle_drive", "rear_drive"),
            actuator_channels=posts,
            lvdts=lvdts,
            target_channels=lvdts[1:],
            fs_hz=fs,
            inverse_options=opts,
        )
        model.add_pair(x, r3)
        model.calibrate()
        return model.step(x, r3, 1.1 * r3[:, 1:], r3[:, 1:], gain=1.0)

    return _timed(step, hours, repeat)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=5)
    ap.add_argument("--skip-dsp", action="store_true", help="skip the 1 h DSP benchmark")
    ap.add_argument(
        "--accel-rsp",
        type=Path,
        default=None,
        metavar="FILE.rsp",
        help="an RPC III file of wheel accelerations in g with channels named "
        "@LM_/@RM_/@LR_/@RR_ (middle and rear, left and right) for step 6",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rig = load_rig_config(env={})
    tol = rig.iteration.tolerance_pct
    out: dict = {"rig": rig.name, "target": str(TARGET.relative_to(ROOT)), "tolerance_pct": tol}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        t0 = time.perf_counter()
        ident = identify_rig(
            rig, IdentifySettings.from_config(rig.iteration.identify), handle_signals=False
        )
        frf = tmp / "frf.mcap"
        save_identification(frf, ident)
        out["identify"] = {**ident.settings, "wall_s": time.perf_counter() - t0}
        rows = []
        n = args.iterations
        res_c, w = _session(rig, TARGET, frf, tmp, "classic", update="classic", max_iterations=n)
        rows.append(_row("shipped target, classic", res_c, tol, w))
        res_n, w = _session(rig, TARGET, frf, tmp, "anderson", update="anderson", max_iterations=n)
        rows.append(_row("shipped target, anderson", res_n, tol, w))
        res_m, w = _session(rig, TARGET, frf, tmp, "newton", update="newton", max_iterations=n)
        rows.append(_row("shipped target, newton (default)", res_m, tol, w))
        res_m1, w = _session(
            rig, TARGET, frf, tmp, "newton-1", update="newton", max_iterations=n, model_steps=1
        )
        rows.append(_row("newton, 1 model step", res_m1, tol, w))
        res_m3, w = _session(
            rig, TARGET, frf, tmp, "newton-3", update="newton", max_iterations=n, model_steps=3
        )
        rows.append(_row("newton, 3 model steps", res_m3, tol, w))
        with _vehicle_data_off():
            res_mo, w = _session(
                rig, TARGET, frf, tmp, "newton-off", update="newton", max_iterations=n
            )
        rows.append(_row("newton, vehicle data 15-20% off", res_mo, tol, w))
        res_n1, w = _session(
            rig, TARGET, frf, tmp, "anderson-g08", update="anderson", max_iterations=n, gain=0.8
        )
        rows.append(_row("shipped target, anderson g=0.8", res_n1, tol, w))
        # The same without the end fades and the lift-off weight (before they were added).
        res_n0, w = _session(
            rig,
            TARGET,
            frf,
            tmp,
            "anderson-bare",
            update="anderson",
            max_iterations=n,
            fade_s=0.0,
            liftoff_fraction=0.0,
        )
        rows.append(_row("anderson, no fade/lift-off", res_n0, tol, w))
        for upd in UPDATES:
            res, w = _session(
                rig,
                TARGET,
                frf,
                tmp,
                f"band16-{upd}",
                update=upd,
                max_iterations=n,
                band_hz=NARROW_BAND_HZ,
            )
            rows.append(_row(f"band 0.3-16 Hz, {upd}", res, tol, w))
        half = tmp / "half.mcap"
        t = read_time_history(TARGET, "/target")
        dr = read_time_history(TARGET, "/drive")
        write_mcap(
            half,
            {
                "/target": t.replace(samples=0.5 * t.samples),
                "/drive": dr.replace(samples=0.5 * dr.samples),
            },
        )
        for upd in UPDATES:
            res, w = _session(rig, half, frf, tmp, f"half-{upd}", update=upd, max_iterations=n)
            rows.append(_row(f"target x 0.5, {upd}", res, tol, w))
        for seed, v, length in OTHER_ROADS:
            road = _other_road(tmp, seed, v, length)
            for upd in ("classic", "anderson", "newton"):
                res, w = _session(
                    rig, road, frf, tmp, f"road{seed}-{upd}", update=upd, max_iterations=n
                )
                rows.append(_row(f"road seed {seed} {v} km/h, {upd}", res, tol, w))
        for label, sus in SIM_VARIANTS:
            variant = rig.model_validate(
                {
                    **rig.model_dump(),
                    "driver": {
                        "name": rig.driver.name,
                        "settings": {**rig.driver.settings, "suspension": sus},
                    },
                }
            )
            for upd in ("anderson", "newton"):
                s_v = IterationSettings.from_config(variant.iteration, max_iterations=n, update=upd)
                t0 = time.perf_counter()
                res = run_session(
                    variant,
                    TARGET,
                    tmp / f"sim-{len(rows)}",
                    settings=s_v,
                    play_options={"handle_signals": False},
                )
                rows.append(_row(f"sim {label}, {upd}", res, tol, time.perf_counter() - t0))
        out["updates"] = rows
        out["initial_drive"] = res_n.initial_drive
        best = min((res_c, res_n, res_n1, res_m), key=lambda r: max(r.rms_error_pct.values()))
        out["noise_floor"] = _noise_floor(rig, best)
        if args.accel_rsp is not None:
            acc = _accel_target(rig, tmp, args.accel_rsp)
            res, w = _session(
                rig, acc, frf, tmp, "accel", update="classic", initial_drive="frf", max_iterations=n
            )
            out["acceleration"] = {
                **_row("pave accelerations, classic", res, tol, w),
                "band_hz": list(ACCEL_BAND_HZ),
                "seconds": list(ACCEL_SECONDS),
                "clip_notices": [x for x in res.notices if "clipped" in x],
            }
    if not args.skip_dsp:
        out["describing_update_1h"] = _step_timing("describing")
        out["anderson_update_1h"] = _step_timing("anderson")
        out["newton_update_1h"] = _newton_timing()
        p = subprocess.run(
            [
                sys.executable,
                str(ROOT / "tools" / "bench" / "iterate_dsp.py"),
                "--hours",
                "1",
                "--configs",
                "2x2,2x4",
                "--repeat",
                "1",
                "--json",
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
            check=False,
        )
        out["dsp_1h"] = json.loads(p.stdout) if p.returncode == 0 else {"error": p.stderr[-500:]}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"rig {out['rig']}, target {out['target']}, tolerance {tol:g}% RMS")
    print(
        f"identification: {1e3 * out['identify']['level_used_rms_m']:.2g} mm RMS, "
        f"{out['identify']['band_hz']} Hz, {out['identify']['duration_s']:g} s "
        f"({out['identify']['wall_s']:.1f} s wall)"
    )
    print(f"{'case':<46}{'to tol':>7}  {'worst RMS error % per iteration':<40}{'best %':>16}")
    for r in [*out["updates"], *([out["acceleration"]] if "acceleration" in out else [])]:
        per = " ".join(f"{v:.1f}" for v in r["worst_per_iteration"])
        best_s = "/".join(f"{v:.2f}" for v in r["best_rms_error_pct"].values())
        reach = "-" if r["iterations_to_tolerance"] is None else str(r["iterations_to_tolerance"])
        print(f"{r['case']:<46}{reach:>7}  {per:<40}{best_s:>16}")
    first = out["initial_drive"]["first_iteration_rms_error_pct"]
    for k, v in first.items():
        print(
            f"first-iteration RMS error, {k} initial drive: "
            + ", ".join(f"{c} {e:.1f}%" for c, e in v.items())
        )
    nf = out["noise_floor"]
    print(
        "noise floor (repeat/sqrt2): "
        + ", ".join(f"{c} {v:.2f}%" for c, v in nf["repeat_pct"].items())
        + "; sensor noise alone: "
        + ", ".join(f"{c} {v:.3f}%" for c, v in nf["sensor_noise_pct"].items())
    )
    if "dsp_1h" in out:
        print(
            "DSP on a 1 h record at 1 kHz (tools/bench/iterate_dsp.py --hours 1 --configs "
            "2x2,2x4 --repeat 1): median s / peak MB per stage"
        )
        for r in out["dsp_1h"].get("results", []):
            st = r["stages"]
            print(
                f"  {r['config']:<5} "
                + "  ".join(
                    f"{k} {v['median_s']:.2f} s/{v['peak_alloc_mb']:.0f} MB" for k, v in st.items()
                )
                + f"  | identify+invert+update {r['total_s']:.2f} s"
            )
        if "process_max_rss_mb" in out["dsp_1h"]:
            print(f"  process max RSS {out['dsp_1h']['process_max_rss_mb']:.0f} MB")
        for kind, what in (
            ("describing", "re-fit + inverse + update"),
            ("anderson", "mixing + re-fit + inverse + update"),
            ("newton", "model + calibration + step"),
        ):
            st = out[f"{kind}_update_1h"]
            print(
                f"  2x2 rigctl iterate {kind} step ({what}): "
                f"{st['median_s']:.2f} s, peak {st['peak_alloc_mb']:.0f} MB"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
