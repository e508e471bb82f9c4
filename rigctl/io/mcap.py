"""MCAP, rigctl's own file format: recordings, targets, drives, FRFs, sessions.

A file holds any number of topics of two kinds:

- **time histories**, one Protobuf message ``rigctl.SampleBlock`` per block of
  samples (each channel a packed array of float64, bit-exact), with the sample
  rate, the channel descriptions (:meth:`rigctl.signals.Channel.to_dict`) and
  the time history's metadata in the MCAP channel's metadata;
- **records**, JSON objects with a JSON Schema (events, summaries, metrics);
- **arrays**, one Protobuf message ``rigctl.Float64Array`` per named float64
  array (the FRF of an identification).

Writing: :func:`write_mcap` (from memory) and the streaming
:class:`McapWriter` (what is written is handed to the operating system at
least every ``chunk_period_s`` of data or wall time, so a killed writer loses
at most that). Reading: :func:`read_time_history` (all blocks decoded in
bulk into one array), :func:`iter_blocks` (streaming, bounded memory),
:func:`read_records`, :func:`read_arrays`, :func:`list_topics`,
:func:`describe_topics`, :func:`read_metadata`. Repair: :func:`recover`.
Any file that is not a valid rigctl MCAP file raises
:class:`rigctl.errors.FormatError` naming the file and the problem. The
layout is documented in ``docs/formats.md``.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from io import BufferedReader
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from rigctl.errors import FormatError, InputError, SignalError
from rigctl.io._mcap_arrays import ARRAY_SCHEMA_NAME, decode_array
from rigctl.io._mcap_blocks import OutOfOrder, assemble, assemble_sorted, iter_runs
from rigctl.io._mcap_recover import RecoveryResult, recover
from rigctl.io._mcap_scan import ChannelRec, Corrupt, MessageRec, MetadataRec, scan
from rigctl.io._mcap_schema import (
    LAYOUT_KEY,
    WireError,
)
from rigctl.io._mcap_summary import FileTopics
from rigctl.io._mcap_write_all import write_mcap
from rigctl.io._mcap_writer import FILE_METADATA_NAME, McapWriter, TimeHistoryTopic
from rigctl.signals import Channel, TimeHistory

__all__ = [
    "McapWriter",
    "RecoveryResult",
    "StoredBlock",
    "TimeHistoryTopic",
    "TopicInfo",
    "describe_topics",
    "iter_blocks",
    "list_topics",
    "read_arrays",
    "read_metadata",
    "read_records",
    "read_time_history",
    "recover",
    "write_mcap",
]

# A gap this long (s) between stored blocks is not dropped blocks but a
# corrupt sample index; filling it with NaN would exhaust memory.
_MAX_GAP_S = 3600.0


@dataclass(frozen=True)
class TopicInfo:
    """What a topic holds (from :func:`describe_topics`).

    Attributes
    ----------
    topic : str
    kind : {"time_history", "records", "arrays", "other"}
        ``other``: a topic rigctl did not write (kept, not interpreted).
    schema_name, schema_encoding, message_encoding : str
    sample_rate : float or None
        Hz, time histories only.
    channels : tuple of Channel
        Time histories only.
    """

    topic: str
    kind: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    sample_rate: float | None = None
    channels: tuple[Channel, ...] = ()


@dataclass(frozen=True)
class StoredBlock:
    """One block of a time-history topic as stored (from :func:`iter_blocks`).

    Attributes
    ----------
    first_sample : int
        Index of the block's first sample in the record.
    start_time : float
        Time of that sample (s).
    samples : numpy.ndarray, shape (n, n_channels)
        float64.
    """

    first_sample: int
    start_time: float
    samples: np.ndarray


# -- opening and topics ---------------------------------------------------------------


@contextmanager
def _open(path: str | Path) -> Iterator[BufferedReader]:
    try:
        f = open(path, "rb")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise FormatError(path, f"cannot open: {exc.strerror or exc}") from None
    try:
        yield f
    finally:
        f.close()


def list_topics(path: str | Path) -> list[str]:
    """Names of all topics of a finished MCAP file, in the order declared.

    Raises
    ------
    FormatError
        When the file is not a finished MCAP file.
    """
    with _open(path) as f:
        return FileTopics(f, path).names()


def describe_topics(path: str | Path) -> list[TopicInfo]:
    """A :class:`TopicInfo` per topic of a finished MCAP file."""
    out = []
    with _open(path) as f:
        tp = FileTopics(f, path)
        for ch in tp.channels.values():
            schema = tp.schemas.get(ch.schema_id)
            info: dict[str, Any] = dict(
                topic=ch.topic,
                kind=tp.kind(ch),
                schema_name=schema.name if schema else "",
                schema_encoding=schema.encoding if schema else "",
                message_encoding=ch.message_encoding,
            )
            if info["kind"] == "time_history":
                _, rate, chans, _ = tp.time_history(ch.topic)
                info.update(sample_rate=rate, channels=chans)
            out.append(TopicInfo(**info))
    return out


# -- reading ---------------------------------------------------------------------------


def _messages(
    f: BinaryIO, path: str | Path, tp: FileTopics, channel_id: int
) -> Iterator[MessageRec]:
    """Messages of one channel in file order (strict: any damage is a FormatError)."""
    declared = tp.channels[channel_id]
    try:
        for rec in scan(f, stop=tp.data_end):
            if isinstance(rec, MessageRec):
                if rec.channel_id == channel_id:
                    yield rec
            elif isinstance(rec, ChannelRec) and rec.id == channel_id and rec != declared:
                raise Corrupt(
                    f"the data section and the summary disagree about topic {declared.topic!r}"
                )
    except Corrupt as exc:
        raise FormatError(path, exc.problem) from None


def iter_blocks(path: str | Path, topic: str | None = None) -> Iterator[StoredBlock]:
    """Stream the blocks of a time-history topic in file order, one chunk in
    memory at a time.

    Parameters
    ----------
    path : str or Path
    topic : str, optional
        Default: the file's only time-history topic.

    Yields
    ------
    StoredBlock

    Raises
    ------
    FormatError
        For a file or topic that cannot be read (raised while iterating).
    """
    with _open(path) as f:
        tp = FileTopics(f, path)
        ch, rate, chans, _ = tp.time_history(topic)
        for run in iter_runs(f, path, ch, rate=rate, chans=chans, data_end=tp.data_end):
            samples = run.samples()
            for i in range(len(run.first)):
                yield StoredBlock(int(run.first[i]), float(run.start[i]), samples[i])


def read_time_history(
    path: str | Path, topic: str | None = None, *, gaps: str = "nan"
) -> TimeHistory:
    """Read one time-history topic into a :class:`TimeHistory`.

    Parameters
    ----------
    path : str or Path
    topic : str, optional
        Default: the file's only time-history topic (an error lists them when
        there are several).
    gaps : {"nan", "error"}
        Blocks missing from a recording (dropped by a slow consumer) are filled
        with NaN and listed in ``metadata["gaps"]`` as ``[t_start, t_stop]``
        pairs (s), or refused.

    Returns
    -------
    TimeHistory
        Rate, channels, samples (bit-exact), start time and metadata as written.

    Raises
    ------
    FormatError
        When the file is not MCAP, unfinished, damaged, lacks the topic, the
        topic is not a rigctl time history, or blocks are inconsistent.
    """
    if gaps not in ("nan", "error"):
        raise InputError(f"gaps must be 'nan' or 'error', got {gaps!r}")
    with _open(path) as f:
        tp = FileTopics(f, path)
        ch, rate, chans, meta = tp.time_history(topic)
        runs = iter_runs(f, path, ch, rate=rate, chans=chans, data_end=tp.data_end)
        try:
            samples, t0, holes = assemble(
                runs, n_channels=len(chans), rate=rate, max_gap_s=_MAX_GAP_S, gaps=gaps,
                messages=tp.message_counts.get(ch.id, 0), max_samples=tp.data_end // 8,
                topic=ch.topic, path=path,
            )  # fmt: skip
        except OutOfOrder:
            runs.close()
            samples, t0, holes = assemble_sorted(
                f,
                path,
                ch,
                rate=rate,
                chans=chans,
                data_end=tp.data_end,
                gaps=gaps,
                max_gap_s=_MAX_GAP_S,
            )
    if holes:
        meta = {**meta, "gaps": holes}
    try:
        return TimeHistory(rate, chans, samples, meta, start_time=t0, allow_nonfinite=True)
    except SignalError as exc:
        raise FormatError(path, f"topic {ch.topic!r}: {exc}") from None


def read_records(path: str | Path, topic: str, *, missing_ok: bool = False) -> list[dict]:
    """The records (JSON objects) of a record topic, in log-time order
    (file order among equal times).

    Parameters
    ----------
    path : str or Path
    topic : str
        e.g. ``"/events"``.
    missing_ok : bool
        Return ``[]`` instead of raising when the file has no such topic.

    Raises
    ------
    FormatError
        When the file cannot be read, lacks the topic, or the topic is not JSON.
    """
    with _open(path) as f:
        tp = FileTopics(f, path)
        if missing_ok and topic not in tp.names():
            return []
        ch = tp.by_topic(topic)
        if ch.message_encoding != "json":
            raise FormatError(
                path, f"topic {topic!r} holds {ch.message_encoding!r} messages, not JSON records"
            )
        out: list[tuple[int, int, dict]] = []
        for i, msg in enumerate(_messages(f, path, tp, ch.id)):
            try:
                rec = json.loads(bytes(msg.data))
            except (UnicodeDecodeError, ValueError) as exc:
                raise FormatError(path, f"topic {topic!r}, record {i}: not JSON ({exc})") from None
            if not isinstance(rec, dict):
                raise FormatError(path, f"topic {topic!r}, record {i}: not a JSON object")
            out.append((msg.log_time, i, rec))
    out.sort(key=lambda r: (r[0], r[1]))
    return [r for _, _, r in out]


def read_arrays(path: str | Path, topic: str) -> dict[str, np.ndarray]:
    """The named arrays of an array topic (see :meth:`McapWriter.write_array`).

    Returns
    -------
    dict of str to numpy.ndarray
        float64 arrays of the stored shapes, in file order.

    Raises
    ------
    FormatError
        When the file cannot be read, lacks the topic, the topic is not an
        array topic, a message is malformed or a name appears twice.
    """
    with _open(path) as f:
        tp = FileTopics(f, path)
        ch = tp.by_topic(topic)
        schema = tp.schemas.get(ch.schema_id)
        if tp.kind(ch) != "arrays" or schema is None or schema.name != ARRAY_SCHEMA_NAME:
            raise FormatError(
                path,
                f"topic {topic!r} is not an array topic (layout "
                f"{ch.metadata.get(LAYOUT_KEY)!r}, schema {schema.name if schema else None!r})",
            )
        out: dict[str, np.ndarray] = {}
        for i, msg in enumerate(_messages(f, path, tp, ch.id)):
            try:
                name, array = decode_array(msg.data)
            except WireError as exc:
                raise FormatError(path, f"topic {topic!r}, array {i}: {exc}") from None
            if name in out:
                raise FormatError(path, f"topic {topic!r}: array {name!r} appears twice")
            out[name] = array
    return out


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The file-level metadata given to :func:`write_mcap` / :class:`McapWriter`."""
    out: dict[str, Any] = {}
    with _open(path) as f:
        tp = FileTopics(f, path)
        try:
            for rec in scan(f, stop=tp.data_end, chunks=False):
                if isinstance(rec, MetadataRec) and rec.name == FILE_METADATA_NAME:
                    for k, v in rec.metadata.items():
                        out[k] = json.loads(v)
        except Corrupt as exc:
            raise FormatError(path, exc.problem) from None
        except ValueError as exc:
            raise FormatError(path, f"file metadata is not JSON ({exc})") from None
    return out
