"""RPC III reader and writer: the two real nCode files, hand-built files
(so the reader is not checked against its own writer), round trips and
malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rigctl.errors import FormatError
from rigctl.io import interval_text
from rigctl.io.rpc3 import (
    DEFAULT_INT_FULL_SCALE,
    read_rpc3,
    read_rpc3_header,
    write_rpc3,
)
from rigctl.signals import Channel, TimeHistory

PAVE = "belgian-pave-20kph-6ch.rsp"
TEST1 = "test1-5ch-250hz.rsp"


# --------------------------------------------------------------------------- builder


def header_bytes(records: list[tuple[str, str]], *, n_blocks: int | None = None) -> bytes:
    """Header blocks for ``records`` with FORMAT/NUM_HEADER_BLOCKS/NUM_PARAMS
    given explicitly by the caller as the first three records (values ``None``
    in NUM_* are filled in)."""
    blocks = n_blocks if n_blocks is not None else -(-len(records) // 4)
    recs = []
    for key, value in records:
        if key == "NUM_HEADER_BLOCKS" and value is None:
            value = str(blocks)
        if key == "NUM_PARAMS" and value is None:
            value = str(len(records))
        recs.append((key, value))
    out = bytearray(blocks * 512)
    for i, (key, value) in enumerate(recs):
        kb, vb = key.encode(), value.encode()
        out[i * 128 : i * 128 + len(kb)] = kb
        out[i * 128 + 32 : i * 128 + 32 + len(vb)] = vb
    return bytes(out)


def build_rpc3(
    path: Path,
    samples: np.ndarray,
    *,
    pts_per_frame: int,
    pts_per_group: int,
    scales: list[float] | None = None,
    fmt: str = "BINARY",
    float32: bool = False,
    extra: list[tuple[str, str]] | None = None,
    delta_t: str = "1.0E-002",
    pad_value: float = 0,
) -> Path:
    """A file holding ``samples`` (n, n_ch): counts if int16 (``samples`` are
    the counts), values if float32. The last group is filled with
    ``pad_value``."""
    n, n_ch = samples.shape
    assert n % pts_per_frame == 0
    frames = n // pts_per_frame
    n_groups = -(-n // pts_per_group)
    records = [
        ("FORMAT", fmt),
        ("NUM_HEADER_BLOCKS", None),
        ("NUM_PARAMS", None),
        ("CHANNELS", str(n_ch)),
        ("DELTA_T", delta_t),
        ("PTS_PER_FRAME", str(pts_per_frame)),
        ("PTS_PER_GROUP", str(pts_per_group)),
        ("FRAMES", str(frames)),
    ]
    if float32:
        records.append(("DATA_TYPE", "FLOATING_POINT"))
    for i in range(n_ch):
        records.append((f"DESC.CHAN_{i + 1}", f"ch{i + 1}"))
        records.append((f"UNITS.CHAN_{i + 1}", "m"))
        if scales is not None:
            records.append((f"SCALE.CHAN_{i + 1}", repr(scales[i])))
    records += extra or []
    padded = np.full((n_groups * pts_per_group, n_ch), pad_value, dtype=float)
    padded[:n] = samples
    bo = ">" if fmt == "BINARY_IEEE_BIG_END" else "<"
    dtype = np.dtype("f4" if float32 else "i2").newbyteorder(bo)
    # group by group, channel by channel inside a group: independent loops
    body = bytearray()
    for g in range(n_groups):
        for c in range(n_ch):
            seg = padded[g * pts_per_group : (g + 1) * pts_per_group, c]
            body += seg.astype(dtype).tobytes()
    path.write_bytes(header_bytes(records) + bytes(body))
    return path


# --------------------------------------------------------------------------- real files


def _print_precision(text: str) -> float:
    """Half a unit in the last digit of a printed number ("3.355023E-004" -> 5e-11)."""
    mantissa, _, exponent = text.upper().partition("E")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (int(exponent or 0) - decimals)


def _ncode_stats(header: dict[str, str], i: int) -> dict[str, float]:
    mx, mn, mean, std, rms = (float(v) for v in header[f"NCODE_STAT1_CHAN_{i}"].split(","))
    return {"max": mx, "min": mn, "mean": mean, "std": std, "rms": rms}


@pytest.mark.parametrize("name", [PAVE, TEST1])
def test_real_file_reproduces_ncode_statistics(rpc3_dir: Path, name: str) -> None:
    """The header statistics were computed by nCode from the unquantised data.

    Each stored sample differs from its original by at most half a count
    (scale/2), except at full scale: nCode maps max|x| to 32768 counts, which
    int16 clips to 32767, one count low. Hence, per channel with scale s and
    n samples: max/min within s; mean within s/2 + s/n; std and rms within
    rms(error) <= s/2 (+ the clipped sample). The header prints 8 significant
    digits (relative 5e-8), and SCALE itself is printed with 7 (half a unit
    ds in its last digit shifts a value of up to 32768 counts by 32768 ds):
    both are added to every bound. nCode's std is the sample std (n - 1), the
    default of TimeHistory.statistics().
    """
    path = rpc3_dir / name
    header = read_rpc3_header(path)
    th = read_rpc3(path)
    stats = th.statistics()
    n = th.n_samples
    for i, ch in enumerate(th.channels, start=1):
        s = float(header[f"SCALE.CHAN_{i}"])
        printed_scale = 32768 * _print_precision(header[f"SCALE.CHAN_{i}"])
        want = _ncode_stats(header, i)
        tol = {
            "max": s,
            "min": s,
            "mean": s / 2 + s / n,
            "std": s / 2 + s / np.sqrt(n),
            "rms": s / 2 + s / np.sqrt(n),
        }
        for key, expected in want.items():
            bound = tol[key] + 5e-8 * abs(expected) + printed_scale
            got = stats[ch.name][key]
            assert abs(got - expected) <= bound, (name, ch.name, key, got, expected, bound)


def test_ncode_std_is_not_the_population_std(rpc3_dir: Path) -> None:
    # With 2048 samples the n vs n-1 difference (68.939 vs 68.956 N) is more
    # than two counts: the test above could not pass with ddof=0.
    path = rpc3_dir / TEST1
    header = read_rpc3_header(path)
    th = read_rpc3(path)
    s = float(header["SCALE.CHAN_1"])
    want = _ncode_stats(header, 1)["std"]
    pop = th.statistics(ddof=0)[th.names[0]]["std"]
    assert abs(pop - want) > 2 * s


def test_belgian_pave_shape_rate_units(rpc3_dir: Path) -> None:
    th = read_rpc3(rpc3_dir / PAVE)
    assert th.samples.shape == (76_800, 6)
    assert th.sample_rate == 256.0
    assert th.duration == pytest.approx(300.0)
    assert {c.unit for c in th.channels} == {"g"}
    assert th.names[0] == "WFT1@LF_Z_Acceler.RN_1"
    assert th.channels[0].description == "WFT1@LF_Z_Acceler.RN_1"
    # 75 frames of 1024 in groups of 2048: the last group is half padding.
    assert int(th.metadata["rpc3"]["FRAMES"]) * 1024 % 2048 == 1024
    # Other header keys are kept.
    assert th.metadata["rpc3"]["DATE"] == "08:35:35 25-MAR-22"
    assert th.metadata["rpc3"]["TIME_TYPE"] == "RESPONSE"


def test_test1_file(rpc3_dir: Path) -> None:
    th = read_rpc3(rpc3_dir / TEST1)
    assert th.samples.shape == (2048, 5)
    assert th.sample_rate == 250.0
    assert [c.unit for c in th.channels] == ["N", "m/s^2", "N", "N", "mm"]
    assert th.names == ("FDO_54xLoc_sh", "ACC_76zGlob", "FFG_78zGlob", "FAD_7yknc", "D_23magLo")


def test_real_file_rewritten_keeps_samples_and_header_keys(rpc3_dir: Path, tmp_path: Path) -> None:
    src = read_rpc3(rpc3_dir / TEST1)
    header = read_rpc3_header(rpc3_dir / TEST1)
    out = tmp_path / "copy.rsp"
    write_rpc3(out, src)
    back = read_rpc3(out)
    assert back.names == src.names
    # Re-quantising at the new scale: within half a new count of the old values.
    new = read_rpc3_header(out)
    for i, name in enumerate(src.names, start=1):
        s_new = float(new[f"SCALE.CHAN_{i}"])
        assert np.abs(back[name] - src[name]).max() <= s_new / 2 * (1 + 1e-9)
    assert new["DATE"] == header["DATE"]
    # Statistics of the old data are not copied onto the new file.
    assert not any(k.startswith("NCODE_STAT") for k in new)


# --------------------------------------------------------------------------- hand-built files


@pytest.mark.parametrize("fmt", ["BINARY", "BINARY_IEEE_LITTLE_END", "BINARY_IEEE_BIG_END"])
def test_hand_built_int16_file_partial_last_group(tmp_path: Path, fmt: str) -> None:
    counts = np.arange(-30, 30, dtype=float).reshape(20, 3) * 100  # 20 samples, 3 channels
    scales = [0.5, 2.0, 1e-3]
    path = build_rpc3(
        tmp_path / "a.rsp",
        counts,
        pts_per_frame=4,
        pts_per_group=8,
        scales=scales,
        fmt=fmt,
        pad_value=12345,
    )
    th = read_rpc3(path)
    # 5 frames of 4 = 20 samples in 3 groups of 8: the padding (12345) is gone.
    assert th.samples.shape == (20, 3)
    np.testing.assert_array_equal(th.samples, counts * np.array(scales))
    assert th.sample_rate == 100.0
    assert th.names == ("ch1", "ch2", "ch3")


def test_hand_built_float32_file_big_endian(tmp_path: Path) -> None:
    x = np.linspace(-1.5, 2.5, 24).reshape(12, 2)
    path = build_rpc3(
        tmp_path / "f.rsp",
        x,
        pts_per_frame=3,
        pts_per_group=6,
        float32=True,
        fmt="BINARY_IEEE_BIG_END",
    )
    th = read_rpc3(path)
    np.testing.assert_array_equal(th.samples, x.astype(np.float32).astype(np.float64))


def test_data_type_absent_means_short_integer(tmp_path: Path) -> None:
    counts = np.array([[1.0], [-2.0], [3.0], [-4.0]])
    path = build_rpc3(tmp_path / "d.rsp", counts, pts_per_frame=2, pts_per_group=2, scales=[0.25])
    assert "DATA_TYPE" not in read_rpc3_header(path)
    np.testing.assert_array_equal(read_rpc3(path).samples, counts * 0.25)


def test_blank_or_repeated_descriptions_get_unique_names(tmp_path: Path) -> None:
    counts = np.zeros((2, 3))
    path = build_rpc3(
        tmp_path / "n.rsp", counts, pts_per_frame=2, pts_per_group=2, scales=[1.0, 1.0, 1.0]
    )
    # rename ch2 -> ch1 (a repeat) and blank ch3, in place
    raw = path.read_bytes().replace(b"ch2\0", b"ch1\0").replace(b"ch3\0", b"\0\0\0\0")
    path.write_bytes(raw)
    assert read_rpc3(path).names == ("ch1", "chan_2", "chan_3")


# --------------------------------------------------------------------------- round trips


def _history(n: int, n_ch: int = 3, rate: float = 512.0, seed: int = 0) -> TimeHistory:
    rng = np.random.default_rng(seed)
    x = (
        rng.normal(size=(n, n_ch)) * np.array([0.01, 2e4, 3.0])[:n_ch]
        + np.array([0.0, 5e4, -1.0])[:n_ch]
    )
    chans = [
        Channel("middle_lvdt", "m", "lvdt", "middle suspension deflection"),
        Channel("middle_load", "N", "load", ""),
        Channel("middle_accel", "m/s^2", "accel", "axle"),
    ][:n_ch]
    return TimeHistory(rate, chans, x)


@pytest.mark.parametrize("byteorder", ["little", "big"])
@pytest.mark.parametrize("n", [4096, 5000, 1023, 1])  # whole groups, partial group and frame
def test_int16_round_trip_within_half_a_count(tmp_path: Path, byteorder: str, n: int) -> None:
    th = _history(n)
    path = tmp_path / "r.rsp"
    write_rpc3(path, th, byteorder=byteorder)
    header = read_rpc3_header(path)
    back = read_rpc3(path)
    assert back.channels == th.channels
    assert back.sample_rate == th.sample_rate
    assert back.n_samples == n
    for i, name in enumerate(th.names, start=1):
        scale = float(header[f"SCALE.CHAN_{i}"])
        # max |x| maps to INT_FULL_SCALE
        assert scale == pytest.approx(np.abs(th[name]).max() / DEFAULT_INT_FULL_SCALE, rel=1e-15)
        assert np.abs(back[name] - th[name]).max() <= scale / 2
    assert header["FORMAT"] == (
        "BINARY_IEEE_LITTLE_END" if byteorder == "little" else "BINARY_IEEE_BIG_END"
    )


@pytest.mark.parametrize("byteorder", ["little", "big"])
def test_float32_round_trip_exact_to_float32(tmp_path: Path, byteorder: str) -> None:
    th = _history(3001, rate=1000.0)
    path = tmp_path / "r.drv"
    write_rpc3(path, th, data_type="float32", byteorder=byteorder)
    back = read_rpc3(path)
    np.testing.assert_array_equal(back.samples, th.samples.astype(np.float32).astype(float))
    assert read_rpc3_header(path)["TIME_TYPE"] == "DRIVE"


def test_round_trip_keeps_rate_start_and_layout_options(tmp_path: Path) -> None:
    th = _history(700, n_ch=2, rate=102.4).replace(start_time=12.5)
    path = tmp_path / "r.tim"
    write_rpc3(path, th, pts_per_frame=64, frames_per_group=3, int_full_scale=30000)
    header = read_rpc3_header(path)
    assert (header["PTS_PER_GROUP"], header["FRAMES"], header["INT_FULL_SCALE"]) == (
        "192",
        "11",
        "30000",
    )
    back = read_rpc3(path)
    assert back.sample_rate == 102.4
    assert back.start_time == 12.5
    assert back.n_samples == 700
    assert path.stat().st_size % 512 == 0


def test_constant_zero_channel(tmp_path: Path) -> None:
    th = TimeHistory(100.0, ["zero"], np.zeros(50))
    write_rpc3(tmp_path / "z.rsp", th)
    np.testing.assert_array_equal(read_rpc3(tmp_path / "z.rsp").samples, 0.0)


def test_interval_text_reads_back_exactly_where_possible() -> None:
    for r in (102.4, 256.0, 250.0, 1000.0, 2048.0, 1 / 0.0496465, 1 / 0.3):
        assert 1.0 / float(interval_text(r)) == r
    for r in np.random.default_rng(3).uniform(1.0, 5000.0, 300):
        back = 1.0 / float(interval_text(float(r)))
        assert abs(back - r) <= 2 * np.spacing(r)


def test_rate_without_exact_interval_round_trips(tmp_path: Path) -> None:
    rate = 4006.571051566778  # no float64 interval has this exact reciprocal
    assert 1.0 / float(interval_text(rate)) != rate
    th = TimeHistory(rate, ["a"], np.arange(10.0))
    write_rpc3(tmp_path / "r.rsp", th, data_type="float32")
    assert "RIGCTL_SAMPLE_RATE" in read_rpc3_header(tmp_path / "r.rsp")
    assert read_rpc3(tmp_path / "r.rsp").sample_rate == rate


# --------------------------------------------------------------------------- malformed


def _valid(tmp_path: Path) -> Path:
    return build_rpc3(
        tmp_path / "v.rsp", np.ones((4, 2)), pts_per_frame=2, pts_per_group=4, scales=[1.0, 1.0]
    )


def _edit(path: Path, key: str, value: str) -> Path:
    raw = bytearray(path.read_bytes())
    n = len(raw) // 128
    for i in range(n):
        if raw[i * 128 : i * 128 + 32].rstrip(b"\0") == key.encode():
            raw[i * 128 + 32 : i * 128 + 128] = value.encode().ljust(96, b"\0")
            path.write_bytes(bytes(raw))
            return path
    raise AssertionError(key)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("NUM_HEADER_BLOCKS", "two", "NUM_HEADER_BLOCKS = 'two' is not an integer"),
        ("NUM_HEADER_BLOCKS", "0", "NUM_HEADER_BLOCKS = 0 must be >= 1"),
        ("NUM_HEADER_BLOCKS", "50", "truncated inside the header"),
        ("NUM_PARAMS", "99", "NUM_PARAMS = 99 does not fit"),
        ("FORMAT", "ASCII", "ASCII RPC III files are not supported"),
        ("FORMAT", "VAX", "FORMAT = 'VAX' is not one of"),
        ("CHANNELS", "-1", "CHANNELS = -1 must be >= 1"),
        ("CHANNELS", "3", "truncated data"),
        ("DELTA_T", "0", "DELTA_T = '0' must be a positive time step"),
        ("DELTA_T", "nan", "DELTA_T = 'nan' is not finite"),
        ("PTS_PER_FRAME", "1.5", "PTS_PER_FRAME = '1.5' is not an integer"),
        ("FRAMES", "9", "truncated data: .* 9 frames"),
        ("SCALE.CHAN_2", "inf", "SCALE.CHAN_2 = 'inf' is not finite"),
    ],
)
def test_bad_header_values(tmp_path: Path, key: str, value: str, match: str) -> None:
    path = _edit(_valid(tmp_path), key, value)
    with pytest.raises(FormatError, match=match) as info:
        read_rpc3(path)
    assert str(path) in str(info.value)


def test_wrong_magic(tmp_path: Path) -> None:
    path = tmp_path / "x.rsp"
    path.write_bytes(b"PK\x03\x04" + bytes(1000))
    with pytest.raises(FormatError, match="not an RPC III file: header record 1"):
        read_rpc3(path)


def test_truncated_below_one_block(tmp_path: Path) -> None:
    path = tmp_path / "t.rsp"
    path.write_bytes(_valid(tmp_path).read_bytes()[:300])
    with pytest.raises(FormatError, match="truncated: 300 bytes"):
        read_rpc3(path)


def test_truncated_data(tmp_path: Path, rpc3_dir: Path) -> None:
    path = tmp_path / "t.rsp"
    path.write_bytes((rpc3_dir / TEST1).read_bytes()[:-100])
    with pytest.raises(FormatError, match="truncated data: 20380 bytes"):
        read_rpc3(path)


def test_missing_key_and_scale(tmp_path: Path) -> None:
    path = _valid(tmp_path)
    raw = path.read_bytes().replace(b"FRAMES\0", b"FRAMEZ\0")
    path.write_bytes(raw)
    with pytest.raises(FormatError, match="the header has no FRAMES key"):
        read_rpc3(path)
    path2 = build_rpc3(tmp_path / "s.rsp", np.ones((2, 1)), pts_per_frame=2, pts_per_group=2)
    with pytest.raises(FormatError, match=r"no SCALE\.CHAN_1 for integer data"):
        read_rpc3(path2)


def test_duplicate_key(tmp_path: Path) -> None:
    path = _valid(tmp_path)
    path.write_bytes(path.read_bytes().replace(b"UNITS.CHAN_2", b"UNITS.CHAN_1"))
    with pytest.raises(FormatError, match=r"header key 'UNITS\.CHAN_1' appears twice"):
        read_rpc3(path)


def test_nan_in_float_data(tmp_path: Path) -> None:
    x = np.array([[1.0, 2.0], [np.nan, 4.0]])
    path = build_rpc3(tmp_path / "nan.rsp", x, pts_per_frame=2, pts_per_group=2, float32=True)
    with pytest.raises(FormatError, match=r"channel 1 \('ch1'\) has a non-finite sample"):
        read_rpc3(path)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="file not found"):
        read_rpc3(tmp_path / "none.rsp")
    with pytest.raises(FormatError, match="is a directory"):
        read_rpc3(tmp_path)


def test_writer_refuses_what_rpc3_cannot_hold(tmp_path: Path) -> None:
    nan = TimeHistory(10.0, ["a"], [1.0, np.nan], allow_nonfinite=True)
    with pytest.raises(FormatError, match="'a' has a non-finite sample at index 1"):
        write_rpc3(tmp_path / "a.rsp", nan)
    long = TimeHistory(10.0, ["x" * 97], [1.0, 2.0])
    with pytest.raises(FormatError, match=r"DESC\.CHAN_1' is 97 characters, RPC III allows 96"):
        write_rpc3(tmp_path / "b.rsp", long)
    uni = TimeHistory(10.0, [Channel("a", "\u2103")], [1.0, 2.0])
    with pytest.raises(FormatError, match=r"UNITS\.CHAN_1' has characters RPC III cannot hold"):
        write_rpc3(tmp_path / "c.rsp", uni)
    ok = TimeHistory(10.0, ["a"], [1.0, 2.0])
    with pytest.raises(FormatError, match="data_type 'int32'"):
        write_rpc3(tmp_path / "d.rsp", ok, data_type="int32")  # type: ignore[arg-type]
    with pytest.raises(FormatError, match="int_full_scale 40000"):
        write_rpc3(tmp_path / "d.rsp", ok, int_full_scale=40000)
    with pytest.raises(FormatError, match="cannot write"):
        write_rpc3(tmp_path / "missing" / "d.rsp", ok)


def test_partition_keys_follow_the_new_channel_count(rpc3_dir: Path, tmp_path: Path) -> None:
    two = read_rpc3(rpc3_dir / TEST1).select(["ACC_76zGlob", "D_23magLo"])
    write_rpc3(tmp_path / "two.rsp", two)
    header = read_rpc3_header(tmp_path / "two.rsp")
    assert (header["CHANNELS"], header["PART.NCHAN_1"]) == ("2", "2")
    assert header["OPERATION"] == "nCode File Creation"  # carried over


def test_empty_file_and_absurd_group_size(tmp_path: Path) -> None:
    path = tmp_path / "empty.rsp"
    write_rpc3(path, TimeHistory(10.0, ["a", "b"], np.zeros((0, 2))))
    assert read_rpc3(path).samples.shape == (0, 2)
    # FRAMES = 0 with a group of 1e20 points: nothing to read, nothing to allocate
    edited = _edit(path, "PTS_PER_GROUP", "99999999999999999999")
    assert read_rpc3(edited).n_samples == 0
