"""Shared pieces of the iteration tests: a short target, a quick rig, a
synthetic linear plant with an analytic FRF."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rigctl.config import load_rig_config
from rigctl.dsp.filtering import apply_frequency_response
from rigctl.dsp.frf import FrequencyResponse
from rigctl.signals import Channel, TimeHistory

REPO = Path(__file__).resolve().parent.parent
EXAMPLE_TARGET = REPO / "config" / "examples" / "iso8608-c-85kmh.mcap"
LVDTS = ("middle_lvdt", "rear_lvdt")
DRIVES = ("middle_drive", "rear_drive")

#: A quick identification for tests that are not about the shipped target.
QUICK_TOML = """
[driver.settings]
nonlinear = false
[monitoring]
enabled = false
[iteration]
max_iterations = 3
[iteration.identify]
duration_s = 40.0
segment_s = 8.0
"""


def quick_rig_file(tmp: Path, extra: str = "") -> Path:
    p = tmp / "quick-rig.toml"
    p.write_text(QUICK_TOML + extra)
    return p


def quick_rig(tmp: Path, extra: str = ""):
    return load_rig_config(quick_rig_file(tmp, extra))


def make_short_target(path: Path, *, length_m: float = 500.0, seed: int = 2) -> Path:
    """A ~27 s class C target at 85 km/h from `rigctl target from-road`."""
    from rigctl.cli import main

    rc = main(
        [
            "target",
            "from-road",
            "iso8608:C",
            "--speed-kmh",
            "85",
            "--length-m",
            str(length_m),
            "--seed",
            str(seed),
            "--settle-s",
            "3",
            "--wavelength-m",
            "1.5,100",
            "-o",
            str(path),
            "--json",
        ]
    )
    assert rc == 0
    return path


def second_order_frf(fs: float = 200.0, seconds: float = 8.0) -> FrequencyResponse:
    """A 2x2 plant: two lightly coupled second-order modes (2 Hz, 5 Hz, 10% damping)."""
    n = round(fs * seconds)
    f = np.fft.rfftfreq(n, 1 / fs)
    s = 2j * np.pi * f

    def mode(fn: float) -> np.ndarray:
        w = 2 * np.pi * fn
        return w * w / (s * s + 2 * 0.1 * w * s + w * w)

    H = np.empty((2, 2, f.size), dtype=complex)
    H[0, 0], H[1, 1] = mode(2.0), mode(5.0)
    H[0, 1], H[1, 0] = 0.2 * mode(2.0), 0.2 * mode(5.0)
    return FrequencyResponse(
        f,
        H,
        np.ones((2, f.size)),
        DRIVES,
        LVDTS,
        "model",
        {"segment_length": n, "sample_rate_hz": fs},
    )


def plant(frf: FrequencyResponse, gain: float = 1.0):
    """``play(drive) -> response`` of the linear plant ``gain * H``."""

    def play(drive: TimeHistory) -> TimeHistory:
        y = apply_frequency_response(
            drive.samples, drive.sample_rate, gain * frf.H, freq_hz=frf.freq_hz
        )
        return TimeHistory(
            drive.sample_rate,
            [Channel(n, "m", "lvdt") for n in LVDTS],
            y,
            start_time=drive.start_time,
        )

    return play


def band_limited_noise(
    fs: float, seconds: float, band_hz: tuple[float, float], seed: int
) -> np.ndarray:
    """Two columns of seeded Gaussian noise with only ``band_hz`` content (unscaled)."""
    rng = np.random.default_rng(seed)
    n = round(fs * seconds)
    spec = np.fft.rfft(rng.standard_normal((n, 2)), axis=0)
    f = np.fft.rfftfreq(n, 1 / fs)
    spec[(f < band_hz[0]) | (f > band_hz[1])] = 0
    return np.fft.irfft(spec, n=n, axis=0)


def band_limited_target(fs: float = 200.0, seconds: float = 40.0, seed: int = 1) -> TimeHistory:
    """Smooth random deflections (0.5-8 Hz) with quiet ends, in m: 1.5 s at rest
    (a real target's lead-in, where a drive faded to rest loses nothing), then
    a 2 s rise; the same at the end."""
    x = band_limited_noise(fs, seconds, (0.5, 8.0), seed)
    n = x.shape[0]
    env = np.ones(n)
    q, k = round(1.5 * fs), round(2 * fs)
    env[:q] = 0.0
    env[q : q + k] = np.sin(np.linspace(0, np.pi / 2, k)) ** 2
    env[-(q + k) :] = env[: q + k][::-1]
    x = 0.01 * x * env[:, None] / x.std()
    return TimeHistory(fs, [Channel(n, "m", "lvdt") for n in LVDTS], x)
