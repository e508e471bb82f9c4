"""A seeded mutation fuzzer over every reader and the configuration, run
through every CLI entry point that reads a file.

Each case takes a valid input (an MCAP drive or target, the real RPC III
files of the shared test data and one written here, CSV, ERD, the rig TOML),
applies one to three mutations (bit flips, byte extremes, truncation,
duplication or deletion of a slice, random insertions, RPC III header
values, numeric extremes in text) and runs ``rigctl.cli.main`` in-process.
Every run must end with exit 0 or 2 (``play`` and ``iterate`` may also end
with 1 for a run that tripped or did not converge, stated in their JSON
result), with no traceback, within a time bound, and a failed ``convert``,
``recover`` or ``target from-road`` must leave no output file.

``FUZZ_CASES`` scales the number of cases (default 1: about 30 s), and
``FUZZ_SEED`` picks another seed (not ``RIGCTL_*`` names: those are
configuration overrides). Failing inputs are kept under
pytest's temporary directory and named in the failure message.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import random
import re
import shutil
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from rigctl.cli import main
from rigctl.io.csv import write_csv
from rigctl.io.erd import write_erd
from rigctl.io.mcap import write_mcap
from rigctl.io.rpc3 import write_rpc3
from rigctl.signals import Channel, TimeHistory
from tests.conftest import SHARED_DATA

SEED = int(os.environ.get("FUZZ_SEED", "20261216"))
SCALE = float(os.environ.get("FUZZ_CASES", "1"))
#: Longest one in-process CLI call may take (s) before it counts as a hang.
CALL_TIMEOUT_S = 60.0
pytestmark = pytest.mark.timeout(int(600 * max(SCALE, 1)))

#: Numbers that broke or could break a reader or a model: huge, tiny,
#: non-finite, integer edges, more digits than int() accepts.
EXTREMES = [
    "0",
    "-0",
    "-1",
    "1e308",
    "-1e308",
    "1e-320",
    "nan",
    "inf",
    "-inf",
    "2147483647",
    "-2147483648",
    "4294967296",
    "3e9",
    "1e40",
    "18446744073709551616",
    "9" * 400,
    "1e7",
    "0.5",
    "1e-9",
    "",
]
#: Plausible numbers too, so that some mutated inputs get past validation and
#: reach the code behind it.
PLAUSIBLE = ["1", "2", "3", "10", "100", "0.001", "0.05", "250", "1000", "1e3", "12345"]
_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


class FuzzTimeout(BaseException):
    """A CLI call ran past CALL_TIMEOUT_S (BaseException: nothing may catch it)."""


# ------------------------------------------------------------------------ mutations


def _flip_bits(b: bytearray, rng: random.Random) -> str:
    for _ in range(rng.randint(1, 8)):
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
    return "flip-bits"


def _set_bytes(b: bytearray, rng: random.Random) -> str:
    for _ in range(rng.randint(1, 4)):
        b[rng.randrange(len(b))] = rng.choice([0x00, 0xFF, 0x7F, 0x80, rng.randrange(256)])
    return "set-bytes"


def _truncate(b: bytearray, rng: random.Random) -> str:
    del b[rng.randrange(len(b) + 1) :]
    return "truncate"


def _duplicate(b: bytearray, rng: random.Random) -> str:
    i = rng.randrange(len(b))
    j = min(len(b), i + rng.randint(1, 4096))
    b[j:j] = b[i:j]
    return "duplicate"


def _delete(b: bytearray, rng: random.Random) -> str:
    i = rng.randrange(len(b))
    del b[i : i + rng.randint(1, 512)]
    return "delete"


def _insert(b: bytearray, rng: random.Random) -> str:
    i = rng.randrange(len(b) + 1)
    b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
    return "insert"


def _numeric_extreme(b: bytearray, rng: random.Random) -> str:
    spans = [m.span() for m in _NUMBER.finditer(b)]
    if not spans:
        return _flip_bits(b, rng)
    i, j = rng.choice(spans)
    value = rng.choice(EXTREMES if rng.random() < 0.6 else PLAUSIBLE)
    b[i:j] = value.encode()
    return f"number->{value[:12]}"


def _rpc3_header_value(b: bytearray, rng: random.Random) -> str:
    # RPC III: 128-byte records, a 32-byte key and a 96-byte value.
    n = min(len(b) // 128, 64)
    if n == 0:
        return _flip_bits(b, rng)
    rec = rng.randrange(n)
    key = bytes(b[rec * 128 : rec * 128 + 32]).rstrip(b"\0").decode("latin-1")
    value = rng.choice(
        [*EXTREMES, "abc", "ASCII", "BINARY", "FLOATING_POINT", "SHORT_INTEGER", "\u00e9"]
    )
    b[rec * 128 + 32 : rec * 128 + 128] = value.encode()[:96].ljust(96, b"\0")
    return f"{key}={value[:12]}"


def _text_lines(b: bytearray, rng: random.Random) -> str:
    lines = bytes(b).split(b"\n")
    i = rng.randrange(len(lines))
    op = rng.choice(["delete", "duplicate", "swap"])
    if op == "delete":
        del lines[i]
    elif op == "duplicate":
        lines.insert(i, lines[i])
    else:
        j = rng.randrange(len(lines))
        lines[i], lines[j] = lines[j], lines[i]
    b[:] = b"\n".join(lines)
    return f"line-{op}"


def _mcap_content(b: bytearray, rng: random.Random) -> str:
    """Re-write an MCAP file with odd but well-formed content (CRCs stay
    valid, so the mutation reaches the code behind the reader)."""
    import tempfile

    from rigctl.io.mcap import describe_topics, read_metadata, read_records
    from rigctl.io.mcap import read_time_history as read_topic

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "in.mcap"
        src.write_bytes(bytes(b))
        try:
            topics = describe_topics(src)
            histories = {
                t.topic: read_topic(src, t.topic) for t in topics if t.kind == "time_history"
            }
            records = {t.topic: read_records(src, t.topic) for t in topics if t.kind == "records"}
            meta = read_metadata(src)
        except Exception:
            return _flip_bits(b, rng)  # already broken: fall back to bytes
        topic = rng.choice(sorted(histories))
        th = histories[topic]
        x = np.array(th.samples)
        op = rng.choice(["scale", "spike", "truncate", "rate", "start", "rename", "offset"])
        rate, start, chans = th.sample_rate, th.start_time, list(th.channels)
        if op == "scale" and x.size:
            x[:, rng.randrange(x.shape[1])] *= rng.choice([0.0, -1.0, 10.0, 1e3, 1e-3])
        elif op == "spike" and x.size:
            x[rng.randrange(x.shape[0]), rng.randrange(x.shape[1])] = rng.choice([1e3, -1.0])
        elif op == "truncate":
            x = x[: rng.choice([0, 1, 2, 10, max(1, x.shape[0] // 2)])]
        elif op == "rate":
            rate = rng.choice([500.0, 999.5, 2000.0, 1e-3])
        elif op == "start":
            start = rng.choice([-1.0, 1e6, 1e9])
        elif op == "rename" and chans:
            i = rng.randrange(len(chans))
            chans[i] = Channel(chans[i].name + "_x", chans[i].unit, chans[i].kind)
        elif op == "offset" and x.size:
            x += rng.choice([0.05, -0.2, 1.0])
        try:
            histories[topic] = TimeHistory(rate, chans, x, th.metadata, start_time=start)
            dst = Path(tmp) / "out.mcap"
            write_mcap(dst, histories, records, metadata=meta)
        except Exception:
            return _flip_bits(b, rng)
        b[:] = dst.read_bytes()
    return f"mcap-{op}:{topic}"


BINARY_OPS = [_flip_bits, _set_bytes, _truncate, _duplicate, _delete, _insert, _numeric_extreme]
TEXT_OPS = [_numeric_extreme] * 4 + [_text_lines, _truncate, _flip_bits, _insert]
RPC3_OPS = [*BINARY_OPS, _rpc3_header_value, _rpc3_header_value]
MCAP_OPS = [*BINARY_OPS, _mcap_content, _mcap_content, _mcap_content]


def mutate(data: bytes, ops: list[Callable], rng: random.Random) -> tuple[bytes, list[str]]:
    b = bytearray(data)
    done = []
    for _ in range(rng.choice((1, 1, 1, 2, 2, 3))):
        if not b:
            break
        done.append(rng.choice(ops)(b, rng))
    return bytes(b), done


# ------------------------------------------------------------------------ inputs

FS = 1000.0
QUICK_RIG = """\
name = "fuzz-rig"
sample_rate_hz = 1000.0
[driver.settings]
seed = 1
nonlinear = false
[monitoring]
enabled = false
block_period_s = 0.02
[safety]
ramp_velocity_fraction = 0.2
ramp_min_time_s = 0.2
tracking_error_m = 0.01
stuck_samples = 200
heartbeat_timeout_s = 0.05
[iteration]
max_iterations = 1
tolerance_pct = 3.0
[iteration.identify]
duration_s = 8.0
segment_s = 1.0
"""


def _drive(n: int = 400) -> TimeHistory:
    t = np.arange(n) / FS
    x = 0.003 * np.sin(2 * np.pi * 3.0 * t) * np.sin(np.pi * t / t[-1]) ** 2
    return TimeHistory(
        FS,
        [Channel("middle_drive", "m", "setpoint"), Channel("rear_drive", "m", "setpoint")],
        np.c_[x, -x],
        {"source": "fuzz"},
    )


@dataclass(frozen=True)
class Inputs:
    folder: Path
    files: dict[str, Path]


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Inputs:
    with pytest.MonkeyPatch.context() as mp:
        for key in [k for k in os.environ if k.startswith("RIGCTL_")]:
            mp.delenv(key)
        return _make_inputs(tmp_path_factory.mktemp("fuzz-inputs"))


def _make_inputs(d: Path) -> Inputs:
    files: dict[str, Path] = {}
    rig = d / "rig.toml"
    rig.write_text(QUICK_RIG)
    files["rig.toml"] = rig
    # The shipped rig file names its vehicle file relative to itself: make the
    # path absolute, since the mutated copies live elsewhere.
    config_dir = Path(__file__).resolve().parents[2] / "config"
    shipped = (config_dir / "rig.toml").read_text()
    assert '"vehicles/' in shipped
    files["shipped-rig.toml"] = d / "shipped-rig.toml"
    files["shipped-rig.toml"].write_text(shipped.replace('"vehicles/', f'"{config_dir}/vehicles/'))
    drive = _drive()
    for ext in ("mcap", "rsp", "csv"):
        p = d / f"drive.{ext}"
        if ext == "mcap":
            write_mcap(p, {"/drive": drive})
        elif ext == "rsp":
            write_rpc3(p, drive)
        else:
            write_csv(p, drive)
        files[f"drive.{ext}"] = p
    road = TimeHistory(
        20.0,
        [Channel("road", "m", "road")],
        0.01 * np.sin(np.linspace(0, 60, 600)),
        {"axis": "distance"},
    )
    files["road.erd"] = d / "road.erd"
    write_erd(files["road.erd"], road)
    for real in ("test1-5ch-250hz.rsp",):
        src = SHARED_DATA / "rpc3" / real
        if src.is_file():
            files[real] = src
    frf, target, session = d / "frf.mcap", d / "target.mcap", d / "session"
    quiet = io.StringIO()
    with contextlib.redirect_stdout(quiet), contextlib.redirect_stderr(quiet):
        assert (
            main(["identify", "--config", str(rig), "-o", str(frf), "--json", "--no-monitor"]) == 0
        ), quiet.getvalue()
        assert (
            main(
                [
                    "target",
                    "from-road",
                    "iso8608:C",
                    "--speed-kmh",
                    "85",
                    "--length-m",
                    "60",
                    "--settle-s",
                    "1",
                    "--taper-s",
                    "0.5",
                    "--wavelength-m",
                    "1.5,50",
                    "-o",
                    str(target),
                    "--json",
                ]
            )
            == 0
        ), quiet.getvalue()
        assert main(
            [
                "iterate",
                str(target),
                "--frf",
                str(frf),
                "--config",
                str(rig),
                "--session",
                str(session),
                "--no-monitor",
                "--json",
            ]
        ) in (0, 1)
        rec = d / "recording.mcap"
        assert (
            main(
                [
                    "play",
                    str(files["drive.mcap"]),
                    "--config",
                    str(rig),
                    "-o",
                    str(rec),
                    "--no-monitor",
                    "--json",
                ]
            )
            == 0
        ), quiet.getvalue()
    files.update({"frf.mcap": frf, "target.mcap": target, "recording.mcap": rec})
    return Inputs(d, files | {"session": session})


# ------------------------------------------------------------------------ entry points


@dataclass(frozen=True)
class Entry:
    """One CLI entry point fed one kind of mutated input."""

    name: str
    source: str  # key of Inputs.files
    suffix: str  # extension of the mutated file
    ops: list[Callable]
    argv: Callable[[Path, Path, Inputs], list[str]]  # (mutated, out, inputs) -> argv
    cases: int  # cases at FUZZ_CASES = 1
    ran_codes: tuple[int, ...] = (0, 2)
    writes_output: bool = False


def _cfg(inp: Inputs) -> list[str]:
    return ["--config", str(inp.files["rig.toml"])]


ENTRIES = [
    Entry("info-mcap", "drive.mcap", ".mcap", MCAP_OPS, lambda m, o, i: ["info", str(m)], 30),
    Entry("info-rpc3", "drive.rsp", ".rsp", RPC3_OPS, lambda m, o, i: ["info", str(m)], 30),
    Entry(
        "info-rpc3-real",
        "test1-5ch-250hz.rsp",
        ".rsp",
        RPC3_OPS,
        lambda m, o, i: ["info", "--json", str(m)],
        30,
    ),
    Entry("info-csv", "drive.csv", ".csv", TEXT_OPS, lambda m, o, i: ["info", str(m)], 30),
    Entry("info-erd", "road.erd", ".erd", TEXT_OPS, lambda m, o, i: ["info", str(m)], 30),
    Entry(
        "convert-rpc3-mcap",
        "drive.rsp",
        ".rsp",
        RPC3_OPS,
        lambda m, o, i: ["convert", str(m), str(o.with_suffix(".mcap"))],
        30,
        writes_output=True,
    ),
    Entry(
        "convert-real-rpc3-mcap",
        "test1-5ch-250hz.rsp",
        ".rsp",
        RPC3_OPS,
        lambda m, o, i: ["convert", str(m), str(o.with_suffix(".mcap"))],
        20,
        writes_output=True,
    ),
    Entry(
        "convert-mcap-rpc3",
        "drive.mcap",
        ".mcap",
        MCAP_OPS,
        lambda m, o, i: ["convert", str(m), str(o.with_suffix(".rsp"))],
        25,
        writes_output=True,
    ),
    Entry(
        "convert-csv-mcap",
        "drive.csv",
        ".csv",
        TEXT_OPS,
        lambda m, o, i: ["convert", str(m), str(o.with_suffix(".mcap"))],
        25,
        writes_output=True,
    ),
    Entry(
        "convert-erd-csv",
        "road.erd",
        ".erd",
        TEXT_OPS,
        lambda m, o, i: ["convert", str(m), str(o.with_suffix(".csv"))],
        20,
        writes_output=True,
    ),
    Entry(
        "config-check",
        "rig.toml",
        ".toml",
        TEXT_OPS,
        lambda m, o, i: ["config", "check", str(m)],
        40,
    ),
    Entry(
        "config-check-shipped",
        "shipped-rig.toml",
        ".toml",
        TEXT_OPS,
        lambda m, o, i: ["config", "check", "--json", str(m)],
        30,
    ),
    Entry(
        "config-show",
        "rig.toml",
        ".toml",
        TEXT_OPS,
        lambda m, o, i: ["config", "show", "--config", str(m)],
        15,
    ),
    Entry(
        "play-drive-mcap",
        "drive.mcap",
        ".mcap",
        MCAP_OPS,
        lambda m, o, i: ["play", str(m), *_cfg(i), "--no-monitor", "--json"],
        8,
        (0, 1, 2),
    ),
    Entry(
        "play-drive-csv",
        "drive.csv",
        ".csv",
        TEXT_OPS,
        lambda m, o, i: ["play", str(m), *_cfg(i), "--no-monitor", "--json"],
        8,
        (0, 1, 2),
    ),
    Entry(
        "play-drive-rpc3",
        "drive.rsp",
        ".rsp",
        RPC3_OPS,
        lambda m, o, i: ["play", str(m), *_cfg(i), "--no-monitor", "--json"],
        8,
        (0, 1, 2),
    ),
    Entry(
        "play-config",
        "rig.toml",
        ".toml",
        TEXT_OPS,
        lambda m, o, i: [
            "play",
            str(i.files["drive.mcap"]),
            "--config",
            str(m),
            "--no-monitor",
            "--json",
        ],
        12,
        (0, 1, 2),
    ),
    Entry(
        "iterate-target",
        "target.mcap",
        ".mcap",
        MCAP_OPS,
        lambda m, o, i: [
            "iterate",
            str(m),
            "--frf",
            str(i.files["frf.mcap"]),
            *_cfg(i),
            "--session",
            str(o.with_suffix("")),
            "--no-monitor",
            "--json",
        ],
        6,
        (0, 1, 2),
    ),
    Entry(
        "iterate-frf",
        "frf.mcap",
        ".mcap",
        MCAP_OPS,
        lambda m, o, i: [
            "iterate",
            str(i.files["target.mcap"]),
            "--frf",
            str(m),
            *_cfg(i),
            "--session",
            str(o.with_suffix("")),
            "--no-monitor",
            "--json",
        ],
        6,
        (0, 1, 2),
    ),
    Entry(
        "target-from-road",
        "road.erd",
        ".erd",
        TEXT_OPS,
        lambda m, o, i: [
            "target",
            "from-road",
            str(m),
            "--speed-kmh",
            "60",
            "-o",
            str(o.with_suffix(".mcap")),
            "--json",
        ],
        15,
        writes_output=True,
    ),
    Entry(
        "recover",
        "recording.mcap",
        ".mcap",
        BINARY_OPS,
        lambda m, o, i: ["recover", str(m), "-o", str(o.with_suffix(".mcap")), "--json"],
        30,
    ),
    Entry(
        "report-metrics",
        "session",
        ".json",
        TEXT_OPS,
        lambda m, o, i: ["report", str(m), "-o", str(o.with_suffix(".html")), "--json"],
        3,
    ),
]


# ------------------------------------------------------------------------ the harness


@contextlib.contextmanager
def _time_bound(seconds: float):
    def expire(signum, frame):
        raise FuzzTimeout(f"no answer within {seconds:g} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _mutated_session(inp: Inputs, folder: Path, rng: random.Random) -> tuple[Path, list[str]]:
    """A copy of the iteration session with one of its files mutated."""
    dst = folder / "session"
    shutil.copytree(inp.files["session"], dst)
    files = sorted(p for p in dst.rglob("*") if p.is_file() and p.suffix in (".json", ".mcap"))
    victim = rng.choice(files)
    ops = TEXT_OPS if victim.suffix == ".json" else BINARY_OPS
    data, done = mutate(victim.read_bytes(), ops, rng)
    victim.write_bytes(data)
    return dst, [f"{victim.relative_to(dst)}: {'+'.join(done)}"]


def _run_case(entry: Entry, inp: Inputs, case: int, work: Path) -> dict | None:
    """Run one case; a dict describing the failure, or None when it behaved."""
    rng = random.Random(f"{SEED}:{entry.name}:{case}")
    folder = work / f"{entry.name}-{case}"
    folder.mkdir()
    if entry.source == "session":
        mutated, done = _mutated_session(inp, folder, rng)
    else:
        data, done = mutate(inp.files[entry.source].read_bytes(), entry.ops, rng)
        mutated = folder / f"input{entry.suffix}"
        mutated.write_bytes(data)
    out = folder / "out"
    argv = entry.argv(mutated, out, inp)
    stdout, stderr = io.StringIO(), io.StringIO()
    t0 = time.monotonic()
    problem = None
    code = None
    try:
        with (
            _time_bound(CALL_TIMEOUT_S),
            contextlib.redirect_stdout(stdout),
            contextlib.redirect_stderr(stderr),
        ):
            code = main(argv)
    except FuzzTimeout as exc:
        problem = f"hang: {exc}"
    except SystemExit as exc:  # argparse: usage errors exit 2
        code = exc.code
    except BaseException as exc:  # the very thing the fuzzer hunts
        problem = f"uncaught {type(exc).__name__}: {exc}"[:500]
    elapsed = time.monotonic() - t0
    err = stderr.getvalue()
    if problem is None and "Traceback" in err:
        problem = "traceback on stderr"
    if problem is None and code not in entry.ran_codes:
        problem = f"exit code {code}"
    if problem is None and code == 1:
        problem = _check_exit_1(entry, stdout.getvalue())
    if problem is None and code == 2 and entry.writes_output:
        left = [p.name for p in folder.iterdir() if p.name.startswith("out")]
        if left:
            problem = f"exit 2 but output left behind: {left}"
    if problem is None:
        shutil.rmtree(folder, ignore_errors=True)
        return {"entry": entry.name, "code": code, "elapsed": elapsed, "problem": None}
    return {
        "entry": entry.name,
        "code": code,
        "elapsed": elapsed,
        "problem": problem,
        "case": case,
        "mutations": done,
        "argv": argv,
        "stderr": err[-2000:],
    }


def _check_exit_1(entry: Entry, out: str) -> str | None:
    """Exit 1 is a run's own verdict (tripped, not converged), stated in its JSON."""
    try:
        result = json.loads(out.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return "exit 1 without a JSON result"
    if entry.name.startswith("play") and result.get("tripped"):
        return None
    if entry.name.startswith("iterate") and result.get("converged") is False:
        return None
    return f"exit 1 but the result says neither tripped nor not converged: {out[-300:]}"


def test_every_cli_entry_point_survives_mutated_inputs(inputs, tmp_path, monkeypatch):
    for key in [k for k in os.environ if k.startswith("RIGCTL_")]:
        monkeypatch.delenv(key)
    results = []
    for entry in ENTRIES:
        if entry.source not in inputs.files:
            continue  # the shared RPC III file is absent (an installed package)
        for case in range(max(1, round(entry.cases * SCALE))):
            results.append(_run_case(entry, inputs, case, tmp_path))
    failures = [r for r in results if r["problem"]]
    summary = {}
    for r in results:
        s = summary.setdefault(r["entry"], {"cases": 0, "codes": {}, "max_s": 0.0})
        s["cases"] += 1
        s["codes"][r["code"]] = s["codes"].get(r["code"], 0) + 1
        s["max_s"] = max(s["max_s"], round(r["elapsed"], 2))
    print(f"\nfuzz seed {SEED}, {len(results)} cases:")
    for name, s in summary.items():
        print(
            f"  {name:24s} {s['cases']:4d} cases, exit codes {s['codes']}, "
            f"slowest {s['max_s']:.2f} s"
        )
    assert not failures, json.dumps(failures, indent=1, default=str)
    # The fuzzer must reach past the readers: some cases run to the end.
    codes = {r["code"] for r in results}
    assert 0 in codes and 2 in codes
