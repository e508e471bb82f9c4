"""``rigctl convert`` and ``rigctl info``: time-history files of every format.

``convert IN OUT`` reads any supported file (MCAP, RPC III, CSV, ERD, chosen
by extension) and writes it in the format of OUT's extension, then reads the
result back and reports the largest difference per channel, so a lossy
conversion (RPC III int16 quantisation) shows its error. ``info FILE`` prints
the channels, units, kinds, rate, duration and per-channel statistics.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from rigctl.cli._common import add_json_option, emit_json
from rigctl.errors import FormatError
from rigctl.io import format_of, read_time_history, write_time_history
from rigctl.signals import TimeHistory

__all__ = ["describe", "register"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "convert",
        help="convert a time-history file between MCAP, RPC III, CSV and ERD",
        description="Convert a time-history file; formats follow the extensions "
        "(.mcap, .rsp/.drv/.tim, .csv, .erd).",
    )
    p.add_argument("input", metavar="IN", help="file to read")
    p.add_argument("output", metavar="OUT", help="file to write (overwritten)")
    p.add_argument(
        "--topic",
        help="MCAP input: the time-history topic to read (needed when the file has several)",
    )
    p.add_argument("--out-topic", help="MCAP output: topic to write (default /samples)")
    p.add_argument(
        "--data-type",
        choices=("int16", "float32"),
        help="RPC III output: int16 counts with a per-channel scale (default) or float32",
    )
    p.add_argument("--byteorder", choices=("little", "big"), help="RPC III output byte order")
    add_json_option(p)
    p.set_defaults(func=_convert)

    q = subparsers.add_parser(
        "info",
        help="topics, channels, rate, duration and statistics of a time-history file",
        description="Describe a time-history file: channels, units, kinds, sample rate, "
        "duration and per-channel max/min/mean/std/rms. For an MCAP file, every topic: "
        "each time history in full, the other topics by their kind and encoding.",
    )
    q.add_argument(
        "file", metavar="FILE", help="time-history file (.mcap, .rsp/.drv/.tim, .csv, .erd)"
    )
    q.add_argument(
        "--topic", help="MCAP: describe only this time-history topic (default: every topic)"
    )
    add_json_option(q)
    q.set_defaults(func=_info)


# --------------------------------------------------------------------------- convert


def _convert(args: argparse.Namespace) -> int:
    src, dst = Path(args.input), Path(args.output)
    fmt_in, fmt_out = format_of(src), format_of(dst)
    if src.resolve() == dst.resolve():
        raise FormatError(dst, "output is the input file; choose another name")
    th = read_time_history(src, topic=_mcap_topic(src, args.topic))
    opts: dict[str, Any] = {}
    if fmt_out == "rpc3":
        if args.data_type:
            opts["data_type"] = args.data_type
        if args.byteorder:
            opts["byteorder"] = args.byteorder
    elif args.data_type or args.byteorder:
        raise FormatError(dst, "--data-type and --byteorder apply to RPC III output only")
    if fmt_out == "mcap" and args.out_topic:
        opts["topic"] = args.out_topic
    elif args.out_topic:
        raise FormatError(dst, "--out-topic applies to MCAP output only")
    try:
        write_time_history(dst, th, **opts)
    except OSError as exc:
        raise FormatError(dst, f"cannot write: {exc.strerror or exc}") from None
    errors: dict[str, float] | None = None
    # A recording with NaN (a failed sensor) converts, but readers refuse NaN:
    # only finite data can be checked by reading back.
    if th.n_samples == 0 or np.isfinite(th.samples).all():
        errors = _differences(th, read_time_history(dst))
    result = {
        "input": str(src),
        "output": str(dst),
        "format_in": fmt_in,
        "format_out": fmt_out,
        "n_channels": th.n_channels,
        "n_samples": th.n_samples,
        "sample_rate": th.sample_rate,
        "max_abs_error": errors,
    }
    if args.json:
        emit_json(result)
        return 0
    print(
        f"{src} ({fmt_in}) -> {dst} ({fmt_out}): {th.n_channels} channels x "
        f"{th.n_samples} samples at {th.sample_rate:g} {_rate_unit(th)}"
    )
    if errors is None:
        print("not read back: the data hold non-finite samples")
    elif max(errors.values(), default=0.0) == 0.0:
        print("read back: identical")
    else:
        for name, err in errors.items():
            print(f"  {name:<28} max |error| {err:.3g} {th.channel(name).unit}")
    return 0


def _differences(a: TimeHistory, b: TimeHistory) -> dict[str, float]:
    if a.names != b.names or a.n_samples != b.n_samples:
        raise FormatError(
            b.metadata.get("source", "output"),
            f"read back {b.n_channels} channels x {b.n_samples} samples, wrote "
            f"{a.n_channels} x {a.n_samples}",
        )
    if a.n_samples == 0:
        return dict.fromkeys(a.names, 0.0)
    diff = np.abs(a.samples - b.samples).max(axis=0)
    return {n: float(d) for n, d in zip(a.names, diff, strict=True)}


# --------------------------------------------------------------------------- info


def _is_profile(th: TimeHistory) -> bool:
    return th.metadata.get("axis") == "distance"


def _rate_unit(th: TimeHistory) -> str:
    return "samples/m" if _is_profile(th) else "Hz"


def describe(path: str | Path, th: TimeHistory) -> dict[str, Any]:
    """The ``info`` summary of a time history read from ``path`` (JSON-able).

    For a road profile (``metadata["axis"] == "distance"``) the rate is in
    samples per metre and the duration is a length in metres.
    """
    stats = th.statistics()
    profile = _is_profile(th)
    return {
        "path": str(path),
        "format": format_of(path),
        "axis": "distance" if profile else "time",
        "sample_rate": th.sample_rate,
        "sample_rate_unit": _rate_unit(th),
        "n_samples": th.n_samples,
        "n_channels": th.n_channels,
        "start": th.start_time,
        "duration": th.duration,
        "duration_unit": "m" if profile else "s",
        "channels": [{**c.to_dict(), **stats[c.name]} for c in th.channels],
        "metadata": _plain(th.metadata),
    }


def _plain(obj: Any) -> Any:
    """Metadata as JSON types only (unknown objects become their text)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray | np.generic):
        return obj.tolist()
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    return str(obj)


def _mcap_topic(path: str | Path, topic: str | None) -> str | None:
    """``topic``, or for an MCAP file with several time histories and no
    ``--topic`` an error that names the option (the reader's own message
    names its Python keyword)."""
    if topic is not None or format_of(path) != "mcap" or not Path(path).is_file():
        return topic
    from rigctl.io.mcap import describe_topics

    infos = describe_topics(path)
    series = [t.topic for t in infos if t.kind == "time_history"]
    if len(series) > 1:
        raise FormatError(
            path,
            f"has {len(series)} time-history topics ({', '.join(series)}); choose one with --topic",
        )
    return topic


def _mcap_info(path: str, only: str | None) -> dict[str, Any]:
    """``info`` of an MCAP file: every topic (or only ``only``), time
    histories described in full. With exactly one time history described,
    its fields are also at the top level (as for the other formats)."""
    from rigctl.io.mcap import describe_topics

    infos = describe_topics(path)
    if only is not None and only not in {t.topic for t in infos}:
        raise FormatError(
            path, f"no topic {only!r}; topics are {', '.join(t.topic for t in infos) or '(none)'}"
        )
    topics: list[dict[str, Any]] = []
    described = []
    for t in infos:
        if only is not None and t.topic != only:
            continue
        entry: dict[str, Any] = {
            "topic": t.topic,
            "kind": t.kind,
            "schema": t.schema_name,
            "schema_encoding": t.schema_encoding,
            "message_encoding": t.message_encoding,
        }
        if t.kind == "time_history":
            d = describe(path, read_time_history(path, topic=t.topic))
            entry.update({k: v for k, v in d.items() if k not in ("path", "format")})
            described.append(d)
        topics.append(entry)
    out: dict[str, Any] = {"path": str(path), "format": "mcap"}
    if len(described) == 1:
        out.update(described[0])
        out["topic"] = next(e["topic"] for e in topics if e["kind"] == "time_history")
    out["topics"] = topics
    return out


def _print_series(d: dict[str, Any], indent: str) -> None:
    length = "length" if d["axis"] == "distance" else "duration"
    unit = d["duration_unit"]
    print(
        f"{indent}{d['n_channels']} channels x {d['n_samples']} samples at "
        f"{d['sample_rate']:g} {d['sample_rate_unit']}, {length} {d['duration']:.6g} {unit}"
        + (f", starting at {d['start']:g} {unit}" if d["start"] else "")
    )
    header = f"{indent}{'channel':<26} {'unit':<7} {'kind':<9}" + "".join(
        f"{k:>12}" for k in ("max", "min", "mean", "std", "rms")
    )
    print(header)
    print(indent + "-" * (len(header) - len(indent)))
    for ch in d["channels"]:
        print(
            f"{indent}{ch['name']:<26} {ch['unit']:<7} {ch['kind']:<9}"
            + "".join(f"{_num(ch[k]):>12}" for k in ("max", "min", "mean", "std", "rms"))
        )


def _info(args: argparse.Namespace) -> int:
    if format_of(args.file) == "mcap" and Path(args.file).is_file():
        info = _mcap_info(args.file, args.topic)
    else:
        info = describe(args.file, read_time_history(args.file, topic=args.topic))
    if args.json:
        emit_json(info)
        return 0
    print(f"{info['path']} ({info['format']})")
    if "topics" not in info:
        _print_series(info, "  ")
        return 0
    for t in info["topics"]:
        if t["kind"] == "time_history":
            print(f"  topic {t['topic']}: time history")
            _print_series(t, "    ")
        else:
            what = "records" if t["kind"] == "records" else "not a rigctl topic"
            schema = f", schema {t['schema']!r}" if t["schema"] else ""
            print(f"  topic {t['topic']}: {what} ({t['message_encoding']}{schema})")
    return 0


def _num(x: float) -> str:
    return "nan" if not math.isfinite(x) else f"{x:.5g}"
