"""The rig's DBC and its compiled codec: resolutions the sim needs, round
trips, clamping without wrap-around, invalid readings, bad files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can.codec import RigCanCodec
from drivers.can.settings import DEFAULT_DBC, CanSettings
from rigctl.config import CONFIG_DIR, load_rig_config
from rigctl.errors import ConfigError

DBC = DEFAULT_DBC


@pytest.fixture(scope="module")
def rig():
    return load_rig_config(env={})


@pytest.fixture(scope="module")
def codec(rig):
    return RigCanCodec(
        DBC, [c.name for c in rig.channels], [a.drive_channel for a in rig.actuators]
    )


def _signal(codec, name):
    for f in codec.feedback:
        for idx, sig in f.slots:
            if sig.name == name:
                return idx, sig
    raise AssertionError(name)


def test_default_settings_find_the_shipped_dbc():
    assert CanSettings().dbc_path() == DBC
    assert DBC.is_file()
    assert DBC.parent.name == "can" and DBC.parent.parent.name == "drivers"
    assert CanSettings(dbc="/tmp/x.dbc").dbc_path().as_posix() == "/tmp/x.dbc"
    assert CanSettings(dbc="can/mine.dbc").dbc_path() == CONFIG_DIR / "can" / "mine.dbc"


@pytest.mark.parametrize(
    ("channel", "max_lsb", "span"),
    [
        ("front_lvdt", 1e-5, 0.2),
        ("middle_lvdt", 1e-5, 0.2),
        ("middle_load", 50.0, 5e5),
        ("rear_actuator", 1e-5, 0.15),
        ("middle_accel", 0.05, 500.0),
    ],
)
def test_resolutions_cover_the_sim_signals(codec, channel, max_lsb, span):
    _, sig = _signal(codec, channel)
    assert abs(sig.scale) <= max_lsb
    assert sig.minimum <= -span and sig.maximum >= span
    # The bit field holds the whole physical range.
    assert sig.raw_min * sig.scale <= sig.minimum and sig.raw_max * sig.scale >= sig.maximum


def test_layout_is_classic_can_with_every_channel_once(codec, rig):
    assert all(m.length <= 8 for m in codec.db.messages)
    placed = sorted(idx for f in codec.feedback for idx, _ in f.slots)
    assert placed == list(range(len(rig.channels)))
    assert len(codec.feedback) == 3  # 9 channels of 16 bits, 3 per frame with a counter
    assert set(codec.rig_to_controller_ids).isdisjoint(codec.controller_to_rig_ids)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(-0.19, 0.19), min_size=3, max_size=3),
    st.lists(st.floats(-4.9e5, 4.9e5), min_size=2, max_size=2),
    st.lists(st.floats(-0.149, 0.149), min_size=2, max_size=2),
    st.lists(st.floats(-490.0, 490.0), min_size=2, max_size=2),
    st.integers(0, 255),
)
def test_feedback_round_trip_within_half_a_step(lvdt, load, act, acc, counter):
    rig = load_rig_config(env={})
    codec = RigCanCodec(
        DBC, [c.name for c in rig.channels], [a.drive_channel for a in rig.actuators]
    )
    values = np.array([*lvdt, *load, *act, *acc])
    out = np.full(values.size, np.nan)
    for (fid, data), f in zip(codec.encode_feedback(values, counter), codec.feedback, strict=True):
        assert fid == f.frame_id and len(data) == 8
        got_counter, bad, invalid = codec.decode_feedback(f, data, out)
        assert (got_counter, bad, invalid) == (counter, 0, 0)
    steps = np.array([abs(_signal(codec, c.name)[1].scale) for c in rig.channels])
    assert np.all(np.abs(out - values) <= 0.5 * steps * (1 + 1e-9))


def test_setpoints_are_clamped_never_wrapped(codec):
    out = np.zeros(2)
    data, clamped = codec.encode_setpoints(np.array([0.2, -0.31]), 7, active=True)
    assert clamped == 0b11
    counter, active, reset = codec.decode_setpoints(data, out)
    assert (counter, active, reset) == (7, True, False)
    np.testing.assert_allclose(out, [0.15, -0.15], atol=1e-12)
    data, clamped = codec.encode_setpoints(
        np.array([0.0123, -0.0456]), 300, active=False, reset_request=True
    )
    assert clamped == 0
    counter, active, reset = codec.decode_setpoints(data, out)
    assert (counter, active, reset) == (300 & 0xFF, False, True)
    np.testing.assert_allclose(out, [0.0123, -0.0456], atol=2.5e-6)


def test_nan_setpoint_is_flagged(codec):
    _, clamped = codec.encode_setpoints(np.array([math.nan, 0.0]), 1, active=True)
    assert clamped == 0b01


def test_measurement_beyond_the_field_saturates_and_decodes_out_of_range(codec, rig):
    values = np.zeros(len(rig.channels))
    idx, sig = _signal(codec, "middle_lvdt")
    values[idx] = 1.0  # far beyond +/-0.2 m and beyond the 16-bit field
    out = np.zeros_like(values)
    for (_fid, data), f in zip(codec.encode_feedback(values, 0), codec.feedback, strict=True):
        _, bad, _ = codec.decode_feedback(f, data, out)
        if any(i == idx for i, _ in f.slots):
            assert bad != 0
    assert out[idx] == pytest.approx(sig.raw_max * sig.scale)  # positive: saturated, not wrapped
    assert out[idx] > 0.3


def test_nan_reading_travels_as_the_invalid_code(codec, rig):
    values = np.zeros(len(rig.channels))
    idx, _ = _signal(codec, "rear_load")
    values[idx] = math.nan
    out = np.zeros_like(values)
    masks = [
        codec.decode_feedback(f, data, out)[2]
        for (_fid, data), f in zip(codec.encode_feedback(values, 0), codec.feedback, strict=True)
    ]
    assert math.isnan(out[idx]) and sum(1 for m in masks if m) == 1
    assert np.isfinite(np.delete(out, idx)).all()


def test_state_and_heartbeat_round_trip(codec):
    data = codec.encode_state(
        rig_state=2, status=0x45, fault_code=1, sample_index=70000, setpoint_counter=9, counter=255
    )
    st_ = codec.decode_state(data)
    assert st_ == {
        "rig_state": 2,
        "status": 0x45,
        "fault_code": 1,
        "sample_index": 70000 % 65536,
        "setpoint_counter": 9,
        "counter": 255,
    }
    assert codec.fault_code_name(1) == "abort"
    assert codec.decode_heartbeat(
        codec.encode_heartbeat(rig=True, state=1, counter=258), rig=True
    ) == (1, 2)
    code = codec.abort_reason_code("operator")
    assert codec.decode_abort(codec.encode_abort(code, 3)) == (code, 3)
    assert codec.abort_reason_name(code) == "operator"


def test_missing_dbc_file(tmp_path, rig):
    with pytest.raises(ConfigError, match=r"nope\.dbc: DBC file not found"):
        RigCanCodec(tmp_path / "nope.dbc", ["front_lvdt"], ["middle_drive"])


def test_garbage_dbc(tmp_path):
    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ this is not a dbc {{{\n")
    with pytest.raises(ConfigError, match=r"bad\.dbc: not a valid DBC file"):
        RigCanCodec(bad, ["front_lvdt"], ["middle_drive"])


def test_dbc_without_a_protocol_message(tmp_path):
    text = DBC.read_text().replace("RigState", "SomethingElse")
    p = tmp_path / "nostate.dbc"
    p.write_text(text)
    with pytest.raises(ConfigError, match=r"needs message 'RigState'"):
        RigCanCodec(p, ["front_lvdt"], ["middle_drive", "rear_drive"])


def test_channel_not_in_the_dbc(rig):
    with pytest.raises(ConfigError, match=r"'body_pitch' is in no rig feedback frame"):
        RigCanCodec(DBC, ["front_lvdt", "body_pitch"], ["middle_drive", "rear_drive"])


def test_setpoint_signal_missing():
    with pytest.raises(ConfigError, match=r"RigSetpoint lacks signal\(s\) third_drive"):
        RigCanCodec(DBC, ["front_lvdt"], ["middle_drive", "third_drive"])


def test_example_rig_file_builds_a_can_driver():
    from drivers.base import create_driver

    rig = load_rig_config(CONFIG_DIR / "can" / "example-socketcan.toml", env={})
    drv = create_driver(rig)
    assert drv.driver_name == "can"
    assert drv.can_settings.interface == "socketcan" and drv.can_settings.channel == "can0"
    assert drv.codec.path == DBC
    assert drv.heartbeat_timeout_s == rig.safety.heartbeat_timeout_s
    drv.close()


def test_channel_address_names_its_dbc_signal():
    from drivers.can import CanDriver
    from rigctl.config import ChannelConfig

    rig = load_rig_config(env={}, overrides={"driver.name": "can"})
    rig.channels[0] = ChannelConfig(
        name="nose_lvdt", address="front_lvdt", unit="m", kind="lvdt", range=(-0.2, 0.2)
    )
    drv = CanDriver(rig)
    frame = drv.codec.feedback[0]
    assert frame.name == "RigFeedback1"
    assert (frame.slots[0][0], frame.slots[0][1].name) == (0, "front_lvdt")
    assert drv.describe()["channels"][0]["name"] == "nose_lvdt"
    drv.close()
