"""MCAP, rigctl's own file format: recordings, targets, drives, FRFs, sessions.

A file holds any number of topics of two kinds:

- **time histories**, one Protobuf message ``rigctl.SampleBlock`` per block of
  samples (each channel a packed array of float64, bit-exact), with the sample
  rate, the channel descriptions (:meth:`rigctl.signals.Channel.to_dict`) and
  the time history's metadata in the MCAP channel's metadata;
- **records**, JSON objects with a JSON Schema (events, summaries, metrics).

Writing: :func:`write_mcap` (from memory) and the streaming
:class:`McapWriter` (chunks closed at least every ``chunk_period_s`` of data
or wall time, so a killed writer loses at most the open chunk). Reading:
:func:`read_time_history`, :func:`iter_blocks` (streaming, bounded memory),
:func:`read_records`, :func:`list_topics`, :func:`describe_topics`,
:func:`read_metadata`. Repair: :func:`recover`. Any file that is not a valid
rigctl MCAP file raises :class:`rigctl.errors.FormatError` naming the file and
the problem. The layout is documented in ``docs/formats.md``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from rigctl.errors import FormatError, InputError, SignalError
from rigctl.io._mcap_recover import RecoveryResult, recover
from rigctl.io._mcap_scan import (
    ChannelRec,
    Corrupt,
    MessageRec,
    MetadataRec,
    SchemaRec,
    check_magic,
    read_footer,
    read_summary,
    scan,
)
from rigctl.io._mcap_schema import (
    LAYOUT_KEY,
    LAYOUT_TIME_HISTORY,
    SAMPLE_BLOCK_SCHEMA_NAME,
    BlockCodec,
    WireError,
    decode_sample_block,
)
from rigctl.io._mcap_writer import FILE_METADATA_NAME, McapWriter, TimeHistoryTopic, write_mcap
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
    kind : {"time_history", "records", "other"}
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
def _open(path: str | Path) -> Iterator[BinaryIO]:
    try:
        f = open(path, "rb")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise FormatError(path, f"cannot open: {exc.strerror or exc}") from None
    try:
        yield f
    finally:
        f.close()


class _Topics:
    """Schemas and channels of a finished file, and the end of its data section."""

    def __init__(self, f: BinaryIO, path: str | Path) -> None:
        self.path = path
        try:
            check_magic(f)
            footer = read_footer(f)
            if footer is None:
                raise Corrupt(
                    "no MCAP footer: the file is unfinished or truncated (a writer that was "
                    "killed?); `rigctl recover` rebuilds a readable file from it"
                )
            summary = read_summary(f)
            # A summary may leave out the channels (they are optional there).
            if summary is None or not summary[1]:
                schemas: dict[int, SchemaRec] = {}
                channels: dict[int, ChannelRec] = {}
                for rec in scan(f, stop=footer[1]):
                    if isinstance(rec, SchemaRec):
                        schemas[rec.id] = rec
                    elif isinstance(rec, ChannelRec):
                        channels[rec.id] = rec
                summary = (schemas, channels)
        except Corrupt as exc:
            raise FormatError(path, exc.problem) from None
        self.schemas, self.channels = summary
        self.data_end = footer[0] or footer[1]

    def names(self) -> list[str]:
        return [c.topic for c in self.channels.values()]

    def by_topic(self, topic: str) -> ChannelRec:
        for ch in self.channels.values():
            if ch.topic == topic:
                return ch
        raise FormatError(
            self.path, f"no topic {topic!r}; topics are {', '.join(self.names()) or '(none)'}"
        )

    def kind(self, ch: ChannelRec) -> str:
        layout = ch.metadata.get(LAYOUT_KEY)
        schema = self.schemas.get(ch.schema_id)
        if layout == LAYOUT_TIME_HISTORY and schema is not None:
            return "time_history"
        if ch.message_encoding == "json":
            return "records"
        return "other"

    def time_history(
        self, topic: str | None
    ) -> tuple[ChannelRec, float, tuple[Channel, ...], dict]:
        """The channel of a time-history topic and its rate, channels, metadata."""
        if topic is None:
            found = [c for c in self.channels.values() if self.kind(c) == "time_history"]
            if len(found) != 1:
                raise FormatError(
                    self.path,
                    f"has {len(found)} time-history topics "
                    f"({', '.join(c.topic for c in found) or 'none'}); name one with topic=... "
                    f"(all topics: {', '.join(self.names()) or '(none)'})",
                )
            ch = found[0]
        else:
            ch = self.by_topic(topic)
        schema = self.schemas.get(ch.schema_id)
        layout = ch.metadata.get(LAYOUT_KEY)
        if (
            schema is None
            or schema.name != SAMPLE_BLOCK_SCHEMA_NAME
            or schema.encoding != "protobuf"
            or ch.message_encoding != "protobuf"
        ):
            got = "no schema" if schema is None else f"schema {schema.name!r} ({schema.encoding})"
            raise FormatError(
                self.path,
                f"topic {ch.topic!r} is not a rigctl time history: it has {got} and message "
                f"encoding {ch.message_encoding!r}, expected {SAMPLE_BLOCK_SCHEMA_NAME!r} "
                "(protobuf)",
            )
        if layout != LAYOUT_TIME_HISTORY:
            raise FormatError(
                self.path,
                f"topic {ch.topic!r} has layout {layout!r}; this rigctl reads "
                f"{LAYOUT_TIME_HISTORY!r}",
            )
        try:
            rate = float(ch.metadata["sample_rate_hz"])
            if not math.isfinite(rate) or rate <= 0:
                raise ValueError(f"sample rate {rate!r} Hz is not finite and > 0")
            chans = tuple(Channel.from_dict(d) for d in json.loads(ch.metadata["channels"]))
            meta = json.loads(ch.metadata.get("metadata", "{}"))
            if not isinstance(meta, dict):
                raise ValueError("its metadata is not a JSON object")
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            raise FormatError(
                self.path, f"topic {ch.topic!r}: bad channel metadata ({type(exc).__name__}: {exc})"
            ) from None
        return ch, rate, chans, meta


def list_topics(path: str | Path) -> list[str]:
    """Names of all topics of a finished MCAP file, in the order declared.

    Raises
    ------
    FormatError
        When the file is not a finished MCAP file.
    """
    with _open(path) as f:
        return _Topics(f, path).names()


def describe_topics(path: str | Path) -> list[TopicInfo]:
    """A :class:`TopicInfo` per topic of a finished MCAP file."""
    out = []
    with _open(path) as f:
        tp = _Topics(f, path)
        for ch in tp.channels.values():
            schema = tp.schemas.get(ch.schema_id)
            info = dict(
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


def _messages(f: BinaryIO, path: str | Path, tp: _Topics, channel_id: int) -> Iterator[MessageRec]:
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


def _blocks(
    f: BinaryIO, path: str | Path, tp: _Topics, ch: ChannelRec, *, rate: float, chans: tuple
) -> Iterator[StoredBlock]:
    names = [c.name for c in chans]
    codec = BlockCodec(rate, names, [c.unit for c in chans])
    for i, msg in enumerate(_messages(f, path, tp, ch.id)):
        try:
            block = decode_sample_block(msg.data, codec)
        except WireError as exc:
            raise FormatError(path, f"topic {ch.topic!r}, block {i}: {exc}") from None
        if block.names != names:
            raise FormatError(
                path,
                f"topic {ch.topic!r}, block {i}: channels {block.names} differ from the "
                f"topic's {names}",
            )
        if block.sample_rate != rate:
            raise FormatError(
                path,
                f"topic {ch.topic!r}, block {i}: sample rate {block.sample_rate!r} Hz differs "
                f"from the topic's {rate!r} Hz",
            )
        yield StoredBlock(block.first_sample, block.start_time, block.samples)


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
        tp = _Topics(f, path)
        ch, rate, chans, _ = tp.time_history(topic)
        yield from _blocks(f, path, tp, ch, rate=rate, chans=chans)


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
        tp = _Topics(f, path)
        ch, rate, chans, meta = tp.time_history(topic)
        blocks = list(_blocks(f, path, tp, ch, rate=rate, chans=chans))
    blocks.sort(key=lambda b: b.first_sample)
    if not blocks:
        samples = np.zeros((0, len(chans)))
        t0 = 0.0
    else:
        # The record starts at its first stored block (sample 0 unless damage
        # cost the first chunk); its time is stored exactly in that block.
        t0 = blocks[0].start_time
        base = blocks[0].first_sample
        parts: list[np.ndarray] = []
        holes: list[list[float]] = []
        pos = blocks[0].first_sample
        for b in blocks:
            if b.first_sample < pos:
                raise FormatError(
                    path,
                    f"topic {ch.topic!r}: the block at sample {b.first_sample} overlaps the "
                    f"previous one, which ends at sample {pos}",
                )
            if b.first_sample > pos:
                if gaps == "error" or (b.first_sample - pos) / rate > _MAX_GAP_S:
                    raise FormatError(
                        path,
                        f"topic {ch.topic!r}: samples {pos} to {b.first_sample - 1} are missing "
                        f"({(b.first_sample - pos) / rate:.6g} s)",
                    )
                parts.append(np.full((b.first_sample - pos, len(chans)), np.nan))
                holes.append([t0 + (pos - base) / rate, t0 + (b.first_sample - base) / rate])
            parts.append(b.samples)
            pos = b.first_sample + b.samples.shape[0]
        samples = np.concatenate(parts, axis=0)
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
        tp = _Topics(f, path)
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


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The file-level metadata given to :func:`write_mcap` / :class:`McapWriter`."""
    out: dict[str, Any] = {}
    with _open(path) as f:
        tp = _Topics(f, path)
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
