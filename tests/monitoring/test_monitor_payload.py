"""The documented Zenoh payload format: byte layout, round trips, bad input,
the rig description and abort-request parsing (pure: no sessions)."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from rigctl.errors import FormatError
from rigctl.io.mcap import read_time_history, write_mcap
from rigctl.monitoring.payload import (
    SAMPLES_FORMAT,
    SampleHeader,
    decode_json,
    decode_samples,
    encode_json,
    encode_samples,
    rig_info,
)
from rigctl.signals import Channel, TimeHistory

CHANNELS = (
    Channel("middle_lvdt", "m", "lvdt", "middle deflection"),
    Channel("rear_load", "N", "load"),
    Channel("middle_drive", "m", "setpoint"),
)


def _payload(rows, seq=7, start=0.14, phase="drive", status=0, wall=1.7e9):
    head = SampleHeader("sim-rig", 1000.0, CHANNELS, run=2, run_id="abc")
    header = head.header_bytes(seq, start, len(rows), phase=phase, status=status, wall_time_s=wall)
    return encode_samples(header, rows)


def test_byte_layout_matches_the_documentation():
    rows = np.arange(12, dtype=float).reshape(4, 3) * 0.5 - 1.0
    buf = _payload(rows)
    # Decoded by hand from the documented layout, not with decode_samples.
    magic, n_head = struct.unpack_from("<4sI", buf, 0)
    assert magic == b"RGS1"
    header = json.loads(buf[8 : 8 + n_head].decode("utf-8"))
    assert header["format"] == SAMPLES_FORMAT
    assert (header["seq"], header["n_samples"], header["start_time_s"]) == (7, 4, 0.14)
    assert header["dtype"] == "<f8" and header["layout"] == "row-major"
    assert header["channels"] == [c.to_dict() for c in CHANNELS]
    assert len(buf) == 8 + n_head + 4 * 3 * 8
    # row 2, column 1 sits at offset (2 * 3 + 1) * 8 of the data: row-major
    (v,) = struct.unpack_from("<d", buf, 8 + n_head + (2 * 3 + 1) * 8)
    assert v == rows[2, 1]


def test_samples_round_trip_is_bit_exact_including_nan():
    rng = np.random.default_rng(3)
    rows = rng.normal(size=(20, 3)) * [0.01, 5e4, 0.02]
    rows[5, 0] = np.nan
    header, back = decode_samples(
        _payload(
            rows, seq=123456, start=12.345, phase="trip_ramp", status=5, wall=1797271851.2157018
        )
    )
    np.testing.assert_array_equal(back, rows)
    assert back.dtype == np.float64 and back.flags.writeable
    assert header["seq"] == 123456 and header["phase"] == "trip_ramp"
    assert header["status"] == 5 and header["wall_time_s"] == 1797271851.2157018
    assert header["run"] == 2 and header["run_id"] == "abc" and header["rig"] == "sim-rig"


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda b: b[:5], "shorter than the 8-byte prefix"),
        (lambda b: b"XXXX" + b[4:], "magic"),
        (lambda b: b[:4] + struct.pack("<I", 10**6) + b[8:], "runs past the end"),
        (lambda b: b[:-8], "data bytes, expected"),
        (lambda b: b[:4] + struct.pack("<I", 3) + b"{x}", "not a UTF-8 JSON object"),
        (lambda b: b[:4] + struct.pack("<I", 2) + b"[]", "expected a JSON object"),
        (lambda b: b[:4] + struct.pack("<I", 2) + b"{}", "missing keys"),
    ],
)
def test_bad_samples_payloads_are_refused_with_the_reason(mutate, match):
    good = _payload(np.zeros((2, 3)))
    with pytest.raises(FormatError, match=match):
        decode_samples(mutate(good))


def test_wrong_format_version_is_refused():
    body = json.dumps(
        {
            "format": "rigctl.samples/9",
            "seq": 0,
            "start_time_s": 0.0,
            "sample_rate_hz": 1000.0,
            "n_samples": 0,
            "channels": [],
        }
    ).encode()
    with pytest.raises(FormatError, match=r"rigctl\.samples/9"):
        decode_samples(struct.pack("<4sI", b"RGS1", len(body)) + body)


def test_json_payloads_are_strict_json():
    data = encode_json({"value": float("nan"), "arr": np.array([1.0, np.inf]), "n": np.int64(3)})
    assert json.loads(data) == {"value": None, "arr": [1.0, None], "n": 3}
    assert decode_json(data)["n"] == 3
    with pytest.raises(FormatError, match="state payload"):
        decode_json(b"\xff\xfe", "state payload")


def test_info_channels_are_the_mcap_channel_descriptions(rig_config, tmp_path):
    info = rig_info(rig_config, key_prefix="rigctl/sim-rig", version="9.9")
    # What an MCAP recording of the rig stores for its channels:
    chans = rig_config.measured_channels()
    p = tmp_path / "r.mcap"
    write_mcap(p, {"/samples": TimeHistory(1000.0, chans, np.zeros((3, len(chans))))})
    stored = [c.to_dict() for c in read_time_history(p, "/samples").channels]
    assert [{k: v for k, v in c.items() if k != "range"} for c in info["channels"]] == stored
    assert info["channels"][0]["range"] == [-0.2, 0.2]
    assert [c["name"] for c in info["setpoint_channels"]] == ["middle_drive", "rear_drive"]
    assert info["software"] == {"name": "rigctl", "version": "9.9"}
    assert info["sample_rate_hz"] == 1000.0 and info["block_period_s"] == 0.02
    mid = info["actuators"][0]
    assert (mid["stroke_m"], mid["velocity_m_s"], mid["acceleration_m_s2"], mid["force_n"]) == (
        0.1,
        1.0,
        60.0,
        250e3,
    )
    assert info["keys"]["cmd/abort"] == "rigctl/sim-rig/cmd/abort"
    json.loads(encode_json(info))  # publishable as strict JSON


def test_the_documented_info_fields(rig_config):
    """docs/monitoring.md 2.5: setpoint_channels are channel descriptions, and
    each actuator names its drive, position and force channels."""
    info = rig_info(rig_config, key_prefix="rigctl/sim-rig", version="9.9")
    assert info["setpoint_channels"][0] == {
        "name": "middle_drive",
        "unit": "m",
        "kind": "setpoint",
        "description": "middle actuator setpoint",
    }
    assert set(info["actuators"][0]) == {
        "name",
        "drive_channel",
        "position_channel",
        "force_channel",
        "home_m",
        "stroke_m",
        "velocity_m_s",
        "acceleration_m_s2",
        "force_n",
    }
    assert info["actuators"][1]["drive_channel"] == "rear_drive"
    assert 2000 < len(encode_json(info)) < 3500  # "about 2.7 kB"


@pytest.mark.parametrize("seq", [0, 12, 3110, 99_999])
def test_the_documented_block_sizes_of_the_default_rig(rig_config, seq):
    """docs/monitoring.md 2.1: on the default rig a header is 1317-1339 bytes
    and a full 20-row block 3085-3107 bytes (what a live run measured)."""
    import uuid

    cols = [*rig_config.measured_channels(), *rig_config.setpoint_channels()]
    head = SampleHeader(
        rig_config.name, rig_config.sample_rate_hz, cols, run=1, run_id=uuid.uuid4().hex
    )
    h = head.header_bytes(
        seq, seq * 0.02 + 1 / 3, 20, phase="ramp_in", status=0, wall_time_s=1797271851.2157123
    )
    buf = encode_samples(h, np.zeros((20, len(cols))))
    assert len(cols) == 11
    assert 1317 <= len(h) <= 1339
    assert 3085 <= len(buf) <= 3107
    assert len(buf) > 3072  # above Zenoh's default shared-memory threshold (docs 3)
