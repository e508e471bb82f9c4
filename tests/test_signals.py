"""The time-history type: construction errors, access, selection, slicing,
concatenation, anti-aliased resampling, time columns and statistics."""

from __future__ import annotations

import numpy as np
import pytest

from rigctl.errors import SignalError
from rigctl.signals import Channel, TimeHistory, channel_statistics


def _th(n: int = 10, rate: float = 100.0, **kw) -> TimeHistory:
    x = np.column_stack([np.arange(n, dtype=float), -np.arange(n, dtype=float)])
    return TimeHistory(rate, [Channel("a", "m", "lvdt"), Channel("b", "N", "load")], x, **kw)


# --------------------------------------------------------------------------- construction


def test_construction_basics() -> None:
    th = _th(start_time=2.0)
    assert th.n_samples == 10 and th.n_channels == 2
    assert th.dt == 0.01 and th.duration == pytest.approx(0.1)
    np.testing.assert_allclose(th.time, 2.0 + np.arange(10) / 100)
    assert th.samples.dtype == np.float64
    assert not th.samples.flags.writeable
    assert th.metadata["source"] == "" and "created" in th.metadata
    one = TimeHistory(10.0, ["x"], [1, 2, 3])  # 1-D -> one channel, strings -> Channel
    assert one.samples.shape == (3, 1) and one.channels[0] == Channel("x")


def test_input_array_is_copied() -> None:
    x = np.zeros((3, 1))
    th = TimeHistory(1.0, ["x"], x)
    x[0, 0] = 5.0
    assert th.samples[0, 0] == 0.0


@pytest.mark.parametrize(
    ("args", "kw", "match"),
    [
        ((0.0, ["a"], [1.0]), {}, "sample rate must be finite and > 0 Hz, got 0.0"),
        ((-5, ["a"], [1.0]), {}, "sample rate must be finite and > 0 Hz, got -5"),
        ((float("nan"), ["a"], [1.0]), {}, "sample rate must be finite"),
        (("fast", ["a"], [1.0]), {}, "sample rate must be a number, got 'fast'"),
        ((1.0, ["a", "a"], [[1.0, 2.0]]), {}, r"duplicate channel names \['a'\]"),
        ((1.0, ["a"], [[1.0, 2.0]]), {}, "samples have 2 columns but 1 channels"),
        ((1.0, ["a"], np.zeros((2, 2, 2))), {}, "samples must be 2-D"),
        ((1.0, ["a"], ["x", "y"]), {}, "samples are not numeric"),
        (
            (10.0, ["a"], [1.0, np.nan]),
            {},
            r"channel 'a' has a non-finite sample \(nan\) at "
            r"t = 0.1 s",
        ),
        ((1.0, ["a"], [1.0]), {"start_time": float("inf")}, "start time must be finite"),
        ((1.0, ["a"], [1.0]), {"start_time": "soon"}, "start time must be a number"),
    ],
)
def test_construction_errors(args, kw, match) -> None:
    with pytest.raises(SignalError, match=match):
        TimeHistory(*args, **kw)


def test_nonfinite_allowed_on_request() -> None:
    th = TimeHistory(1.0, ["a"], [1.0, np.nan], allow_nonfinite=True)
    assert np.isnan(th.samples[1, 0])
    with pytest.raises(SignalError, match="non-finite sample at t = 1 s"):
        th.validate()
    # replace() keeps a failing-sensor record storable
    assert np.isnan(th.replace(start_time=3.0).samples[1, 0])


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"name": ""}, "channel name must be a non-empty string"),
        ({"name": "  "}, "channel name must be a non-empty string"),
        ({"name": "x", "kind": "pressure"}, "kind 'pressure' is not one of lvdt, load"),
    ],
)
def test_channel_errors(kw, match) -> None:
    with pytest.raises(SignalError, match=match):
        Channel(**kw)


def test_channel_dict_round_trip_and_errors() -> None:
    c = Channel("middle_lvdt", "m", "lvdt", "middle deflection")
    assert Channel.from_dict(c.to_dict()) == c
    with pytest.raises(SignalError, match=r"unknown keys \['gain'\]"):
        Channel.from_dict({"name": "a", "gain": 2})
    with pytest.raises(SignalError, match="has no 'name'"):
        Channel.from_dict({"unit": "m"})


# --------------------------------------------------------------------------- access


def test_access_and_selection() -> None:
    th = _th()
    np.testing.assert_array_equal(th["b"], -np.arange(10))
    assert th.index("b") == 1 and "a" in th and "z" not in th
    assert th.channel("b").unit == "N"
    sel = th.select(["b", "a"])
    assert sel.names == ("b", "a")
    np.testing.assert_array_equal(sel.samples[:, 1], th["a"])
    with pytest.raises(SignalError, match="no channel 'z'; channels are a, b"):
        th["z"]
    with pytest.raises(SignalError, match="no channel 'z'"):
        th.select(["a", "z"])
    renamed = th.rename({"a": "middle_lvdt"})
    assert renamed.names == ("middle_lvdt", "b")
    assert renamed.channels[0].unit == "m"
    with pytest.raises(SignalError, match="no channel 'q'"):
        th.rename({"q": "r"})
    with pytest.raises(SignalError, match="duplicate channel names"):
        th.rename({"a": "b"})


def test_equality() -> None:
    assert _th() == _th()
    assert _th() != _th(rate=50.0)
    assert _th() != _th(start_time=1.0)
    assert _th() != _th().select(["a", "b"]).rename({"a": "c"})


def test_replace_rejects_unknown_fields() -> None:
    with pytest.raises(TypeError, match=r"unknown fields \['rate'\]"):
        _th().replace(rate=3)


# --------------------------------------------------------------------------- time operations


def test_slice_half_open_on_own_time_axis() -> None:
    th = _th(n=100, start_time=1.0)  # t = 1.00 ... 1.99
    s = th.slice(1.10, 1.20)
    assert s.n_samples == 10
    assert s.start_time == pytest.approx(1.10)
    np.testing.assert_array_equal(s["a"], np.arange(10, 20))
    assert th.slice(None, 1.05).n_samples == 5
    assert th.slice(1.95).n_samples == 5
    assert th.slice(5.0).n_samples == 0
    assert th.slice(1.5, 1.2).n_samples == 0


def test_concat() -> None:
    th = _th(n=4)
    joined = th.concat(th, th)
    assert joined.n_samples == 12
    np.testing.assert_array_equal(joined["a"][4:8], np.arange(4))
    with pytest.raises(SignalError, match="records at 100 Hz and 50 Hz"):
        th.concat(_th(n=4, rate=50.0))
    with pytest.raises(SignalError, match="different channels"):
        th.concat(th.rename({"a": "c"}))


def _tone_amplitude(th: TimeHistory, f_hz: float) -> float:
    x = th.samples[:, 0]
    t = np.arange(x.size) / th.sample_rate
    # least-squares amplitude of a sine + cosine at f_hz
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t)])
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return float(np.hypot(*coef))


def test_resample_keeps_a_tone_below_the_new_nyquist() -> None:
    t = np.arange(4000) / 1000.0
    th = TimeHistory(1000.0, ["x"], np.sin(2 * np.pi * 20.0 * t))
    down = th.resample(256.0)
    assert down.sample_rate == 256.0
    assert down.n_samples == 1024
    inner = down.slice(0.5, 3.5)  # away from the filter's edge transients
    assert _tone_amplitude(inner, 20.0) == pytest.approx(1.0, abs=0.01)


def test_resample_attenuates_a_tone_above_the_new_nyquist() -> None:
    # 300 Hz at 1000 Hz, resampled to 256 Hz (Nyquist 128 Hz): without an
    # anti-alias filter it would fold to |300 - 256| = 44 Hz at full amplitude.
    t = np.arange(4000) / 1000.0
    th = TimeHistory(1000.0, ["x"], np.sin(2 * np.pi * 300.0 * t))
    inner = th.resample(256.0).slice(0.5, 3.5)
    assert _tone_amplitude(inner, 44.0) < 0.01
    assert np.sqrt(np.mean(inner.samples**2)) < 0.01


def test_resample_up_and_errors() -> None:
    t = np.arange(1000) / 100.0
    th = TimeHistory(100.0, ["x"], np.sin(2 * np.pi * 2.0 * t))
    up = th.resample(400.0)
    assert up.n_samples == 4000
    np.testing.assert_allclose(up.samples[400:3600:4, 0], th.samples[100:900, 0], atol=1e-3)
    assert th.resample(100.0) == th
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(SignalError, match="target sample rate must be finite and > 0"):
            th.resample(bad)


# --------------------------------------------------------------------------- time column


def test_from_time_column() -> None:
    t = 5.0 + np.arange(50) * 0.002
    th = TimeHistory.from_time_column(t, ["x"], np.arange(50.0))
    assert th.sample_rate == pytest.approx(500.0)
    assert th.start_time == 5.0


@pytest.mark.parametrize(
    ("t", "n", "match"),
    [
        ([0.0], 1, "at least 2 samples"),
        ([0.0, np.nan, 2.0], 3, "non-finite values"),
        ([0.0, 1.0, 1.0, 2.0], 4, r"not strictly increasing at sample 2 \(t = 1 s after 1 s\)"),
        ([0.0, 1.0, 0.5], 3, "not strictly increasing at sample 2"),
        ([0.0, 1.0, 2.0, 3.5, 4.0], 5, "not uniformly sampled: step 1.5 s at sample 3"),
        ([0.0, 1.0, 2.0], 4, "the time column has 3 values but the samples have 4 rows"),
    ],
)
def test_from_time_column_errors(t, n, match) -> None:
    with pytest.raises(SignalError, match=match):
        TimeHistory.from_time_column(t, ["x"], np.zeros(n))


# --------------------------------------------------------------------------- statistics


def test_statistics_against_hand_values() -> None:
    x = np.array([1.0, 2.0, 3.0, 4.0])
    s = channel_statistics(x)
    assert s["max"] == 4.0 and s["min"] == 1.0 and s["mean"] == 2.5
    assert s["std"] == pytest.approx(np.sqrt(5.0 / 3.0))  # sample std, n - 1 (nCode)
    assert channel_statistics(x, ddof=0)["std"] == pytest.approx(np.sqrt(1.25))
    assert s["rms"] == pytest.approx(np.sqrt(30.0 / 4.0))
    with_nan = channel_statistics([1.0, np.nan, 3.0])
    assert with_nan["mean"] == 2.0
    assert all(np.isnan(v) for v in channel_statistics([np.nan]).values())
    assert np.isnan(channel_statistics([2.0])["std"])
    stats = _th().statistics()
    assert set(stats) == {"a", "b"} and stats["b"]["min"] == -9.0
