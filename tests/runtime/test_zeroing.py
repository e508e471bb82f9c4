"""Zeroing at rest (rigctl/zeroing.py): offsets and noise measured with the
rig held, a drifting or dead channel refused with nothing moved."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.base import State
from rigctl.errors import DriverStateError, InputError, SafetyError
from rigctl.runtime.zeroing import (
    RestReading,
    RestSource,
    ZeroingError,
    read_at_rest,
    read_rest_rows,
    rest_statistics,
)
from rigctl.signals import Channel
from tests.rig_double import LagRig

FS = 1000.0
CHANNELS = [Channel("middle_lvdt", "m", "lvdt"), Channel("middle_load", "N", "load")]


def _readings(n: int = 2000, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [0.012 + 2e-5 * rng.standard_normal(n), 7.2e4 + 50.0 * rng.standard_normal(n)]
    )


def test_rest_statistics_give_the_offset_the_noise_and_a_small_drift():
    x = _readings()
    r = rest_statistics(x, CHANNELS, sample_rate_hz=FS)
    lvdt, load = r.channels["middle_lvdt"], r.channels["middle_load"]
    # The mean of 2000 readings with 20 um noise: within 4 standard errors.
    assert lvdt.mean == pytest.approx(0.012, abs=4 * 2e-5 / np.sqrt(2000))
    assert lvdt.noise_std == pytest.approx(2e-5, rel=0.05)
    assert load.mean == pytest.approx(7.2e4, abs=4 * 50 / np.sqrt(2000))
    assert load.noise_std == pytest.approx(50.0, rel=0.05)
    # White noise: the drift between thirds scatters by sigma * sqrt(6 / n).
    assert lvdt.drift_ratio < 4 * np.sqrt(6 / 2000)
    assert r.offsets() == {"middle_lvdt": lvdt.mean}
    assert r.offsets(("load",)) == {"middle_load": load.mean}
    assert r.n_samples == 2000 and r.duration_s == pytest.approx(2.0)
    # Round trip through the session's JSON.
    assert RestReading.from_dict(r.to_dict()) == r
    with pytest.raises(InputError, match="damaged zeroing record"):
        RestReading.from_dict({"duration_s": 2.0})


def test_a_drift_beyond_the_noise_is_refused_and_named():
    x = _readings()
    # A vehicle still settling: 40 um over the 2 s, twice the noise std.
    x[:, 0] += np.linspace(0.0, 4e-5, x.shape[0])
    with pytest.raises(
        ZeroingError,
        match=r"channel 'middle_lvdt' drifted by 2\.[0-9]+e-05 m "
        r"while the rig was held at rest .* limit 1\)",
    ):
        rest_statistics(x, CHANNELS, sample_rate_hz=FS)
    # The noise std is taken about the drift's line: the drift does not hide in it.
    r = rest_statistics(x, CHANNELS, sample_rate_hz=FS, drift_limit=2.0)
    assert r.channels["middle_lvdt"].noise_std == pytest.approx(2e-5, rel=0.05)
    # The thirds' means are 2/3 of the record apart; noise scatters them by sigma sqrt(6/n).
    assert r.channels["middle_lvdt"].drift == pytest.approx(
        4e-5 * 2 / 3, abs=4 * 2e-5 * np.sqrt(6 / 2000)
    )


def test_nan_too_few_readings_and_a_bad_limit_are_refused():
    x = _readings()
    x[1500:1510, 1] = np.nan
    with pytest.raises(
        ZeroingError,
        match=r"channel 'middle_load' read a non-finite value at "
        r"rest \(10 of 2000 readings, the first at 1\.500 s\)",
    ):
        rest_statistics(x, CHANNELS, sample_rate_hz=FS)
    with pytest.raises(ZeroingError, match="at least 30 readings"):
        rest_statistics(_readings()[:10], CHANNELS, sample_rate_hz=FS)
    with pytest.raises(ZeroingError, match="drift limit must be > 0"):
        rest_statistics(_readings(), CHANNELS, sample_rate_hz=FS, drift_limit=0.0)
    assert issubclass(ZeroingError, InputError)  # exit 2 from the CLI


def test_read_at_rest_holds_the_driver_and_reads_every_lvdt_and_load(rig_config):
    drv = LagRig(rig_config, start_position=[0.004, -0.002], noise=1e-5)
    drv.inject("range", 0.0, "rear_lvdt", 0.015)  # an LVDT 15 mm off at ride height
    r = read_at_rest(rig_config, drv, duration_s=1.0, clock="virtual")
    assert drv.state is State.INACTIVE and drv.activations == 0 and not drv.sent
    assert list(r.channels) == [c.name for c in rig_config.channels if c.kind in ("lvdt", "load")]
    assert r.channels["rear_lvdt"].mean == pytest.approx(0.015, rel=1e-12)
    assert r.channels["rear_lvdt"].noise_std < 1e-15 and r.channels["rear_lvdt"].drift == 0.0
    # LagRig: load = static + 1e6 * position, LVDTs 0.3 * the mean position.
    assert r.channels["middle_load"].mean == pytest.approx(60e3 + 4e3, abs=1e-3)
    assert r.channels["middle_lvdt"].mean == pytest.approx(0.3 * 0.001, abs=2e-6)
    assert r.n_samples == 1000
    only = read_at_rest(rig_config, drv, duration_s=0.1, channels=["front_lvdt"], clock="virtual")
    assert list(only.channels) == ["front_lvdt"]
    drv.close()


class _Settling(LagRig):
    """The middle LVDT creeps by ``rate`` m/s, as a vehicle settling on its springs."""

    def __init__(self, rig, rate):
        super().__init__(rig, noise=1e-5)
        self.rate = rate

    def _exchange(self, setpoints, frame, active):
        status = super()._exchange(setpoints, frame, active)
        frame.values[self.channel_index("middle_lvdt")] += self.rate * self.n * self.period_s
        return status


def test_read_at_rest_refuses_drift_nan_and_a_driver_that_is_not_at_rest(rig_config):
    drv = _Settling(rig_config, rate=1e-4)  # 0.1 mm/s: 0.13 mm between the thirds' means
    with pytest.raises(ZeroingError, match=r"'middle_lvdt' drifted by 0.000133"):
        read_at_rest(rig_config, drv, duration_s=2.0, clock="virtual")
    assert drv.activations == 0 and not drv.sent
    drv.close()
    drv = LagRig(rig_config, noise=1e-5)
    drv.inject("nan", 0.5, "front_lvdt")
    with pytest.raises(ZeroingError, match="'front_lvdt' read a non-finite value"):
        read_at_rest(rig_config, drv, duration_s=1.0, clock="virtual")
    drv.close()
    drv = LagRig(rig_config)
    drv.inject("status", 0.2, value=1 << 2)  # SENSOR_FAULT
    with pytest.raises(ZeroingError, match="reports SENSOR_FAULT while held at rest"):
        read_at_rest(rig_config, drv, duration_s=1.0, clock="virtual")
    drv.close()
    drv = LagRig(rig_config)
    drv.configure()
    drv.activate()
    with pytest.raises(DriverStateError, match="zeroing needs it INACTIVE"):
        read_at_rest(rig_config, drv, clock="virtual")
    drv.close()
    drv = LagRig(rig_config)
    with pytest.raises(ZeroingError, match="cannot zero nowhere_lvdt: not a channel"):
        read_at_rest(rig_config, drv, channels=["nowhere_lvdt"], clock="virtual")
    with pytest.raises(ZeroingError, match="zeroing time must be > 0 s"):
        read_at_rest(rig_config, drv, duration_s=0.0, clock="virtual")
    drv.close()


def test_a_session_on_a_settling_rig_stops_before_identification(rig_config, tmp_path):
    from rigctl.iteration import run_session
    from tests.iteration_support import make_short_target

    target = make_short_target(tmp_path / "short.mcap")
    drv = _Settling(rig_config, rate=1e-4)
    with pytest.raises(
        ZeroingError,
        match=r"'middle_lvdt' drifted by .* Wait and zero again; "
        r"nothing moved",
    ):
        run_session(
            rig_config,
            target,
            tmp_path / "s",
            driver=drv,
            play_options={"handle_signals": False, "clock": "virtual"},
        )
    # Nothing moved, nothing identified or iterated; the session's record is kept.
    assert drv.activations == 0 and not drv.sent
    assert (tmp_path / "s" / "session.json").exists()
    assert not (tmp_path / "s" / "frf.mcap").exists()
    assert not (tmp_path / "s" / "iter-001").exists()
    drv.close()


class _HeldRows:
    """Rows of a rig held elsewhere: every channel, a known mean per channel."""

    def __init__(self, rig, means: dict[str, float], noise: float = 1e-5, drift=None):
        self.rig, self.means, self.noise, self.drift = rig, means, noise, drift or {}
        self.asked: list[int] = []

    def __call__(self, frames: int) -> np.ndarray:
        self.asked.append(frames)
        rng = np.random.default_rng(3)
        ramp = np.linspace(0.0, 1.0, frames)
        cols = [
            self.means.get(c.name, 0.0)
            + self.noise * rng.standard_normal(frames)
            + self.drift.get(c.name, 0.0) * ramp
            for c in self.rig.channels
        ]
        return np.column_stack(cols)


def test_read_rest_rows_judges_the_lvdt_and_load_columns_of_a_rig_held_elsewhere(rig_config):
    means = {c.name: 0.001 * (i + 1) for i, c in enumerate(rig_config.channels)}
    rows = _HeldRows(rig_config, means)
    r = read_rest_rows(rig_config, RestSource(rows, 0.01), duration_s=2.0)
    assert rows.asked == [200]  # 2 s at 10 ms
    judged = [c.name for c in rig_config.channels if c.kind in ("lvdt", "load")]
    assert list(r.channels) == judged
    for name in judged:  # 200 rows with 10 um noise: within 4 standard errors
        assert r.channels[name].mean == pytest.approx(means[name], abs=4e-5 / np.sqrt(200))
    assert r.n_samples == 200 and r.duration_s == pytest.approx(2.0)
    # a short zeroing still reads the fewest rows the judgement accepts
    read_rest_rows(rig_config, RestSource(rows, 0.01), duration_s=0.05)
    assert rows.asked[-1] == 30


def test_read_rest_rows_refuses_drift_nan_a_bad_shape_and_passes_a_hold_trip_on(rig_config):
    lvdt = next(c.name for c in rig_config.channels if c.kind == "lvdt")
    drifting = _HeldRows(rig_config, {}, drift={lvdt: 1e-3})
    with pytest.raises(ZeroingError, match=f"{lvdt}.*drifted"):
        read_rest_rows(rig_config, RestSource(drifting, 0.01))

    def nan_rows(frames):
        x = _HeldRows(rig_config, {})(frames)
        x[5, [c.name for c in rig_config.channels].index(lvdt)] = np.nan
        return x

    with pytest.raises(ZeroingError, match=f"{lvdt}.*non-finite"):
        read_rest_rows(rig_config, RestSource(nan_rows, 0.01))
    with pytest.raises(ZeroingError, match="shape"):
        read_rest_rows(rig_config, RestSource(lambda n: np.zeros((n, 1)), 0.01))
    with pytest.raises(ZeroingError, match="period"):
        read_rest_rows(rig_config, RestSource(drifting, 0.0))
    with pytest.raises(ZeroingError, match="zeroing time"):
        read_rest_rows(rig_config, RestSource(drifting, 0.01), duration_s=0.0)

    def tripping(frames):
        raise SafetyError("hold tripped: middle_lvdt over its limit")

    with pytest.raises(SafetyError, match="hold tripped"):
        read_rest_rows(rig_config, RestSource(tripping, 0.01))
