"""The topics of a finished rigctl MCAP file, from its footer and summary
section: :class:`FileTopics`, and the bounds-checked reading of the summary
(:func:`read_footer`, :func:`read_summary`) that it rests on.
"""

from __future__ import annotations

import json
import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from rigctl.errors import FormatError
from rigctl.io._mcap_arrays import LAYOUT_ARRAYS
from rigctl.io._mcap_scan import (
    MAGIC,
    OP_CHANNEL,
    OP_FOOTER,
    OP_SCHEMA,
    OP_STATISTICS,
    ChannelRec,
    Corrupt,
    ScanStats,
    SchemaRec,
    _Cursor,
    _iter_top,
    _parse,
    check_magic,
    scan,
)
from rigctl.io._mcap_schema import LAYOUT_KEY, LAYOUT_TIME_HISTORY_READ, SAMPLE_BLOCK_SCHEMA_NAME
from rigctl.signals import Channel

__all__ = ["FileTopics", "Summary", "read_footer", "read_summary"]

_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


def read_footer(f: BinaryIO) -> tuple[int, int] | None:
    """``(summary_start, footer_offset)`` of a finished file, or None when the
    file has no footer (unfinished, truncated)."""
    size = os.fstat(f.fileno()).st_size
    if size < 2 * len(MAGIC) + _FOOTER_LEN:
        return None
    f.seek(size - len(MAGIC) - _FOOTER_LEN)
    tail = f.read(len(MAGIC) + _FOOTER_LEN)
    if tail[-len(MAGIC) :] != MAGIC:
        return None
    opcode, length, summary_start, _offsets, _crc = struct.unpack_from("<BQQQI", tail, 0)
    if opcode != OP_FOOTER or length != 20:
        return None
    footer_offset = size - len(MAGIC) - _FOOTER_LEN
    if summary_start > footer_offset:
        raise Corrupt(f"footer points to a summary at byte {summary_start}, past the footer")
    return summary_start, footer_offset


@dataclass
class Summary:
    """What the summary section of a finished file says.

    Attributes
    ----------
    schemas, channels : dict of int to record
        Empty when the summary does not repeat them.
    message_counts : dict of int to int
        Messages per channel id (from the Statistics record; empty without one).
    """

    schemas: dict[int, SchemaRec]
    channels: dict[int, ChannelRec]
    message_counts: dict[int, int]


def read_summary(f: BinaryIO) -> Summary | None:
    """The summary section of a finished file, or None when the file has no
    footer or the footer names no summary."""
    footer = read_footer(f)
    if footer is None or footer[0] == 0:
        return None
    summary_start, footer_offset = footer
    out = Summary({}, {}, {})
    for offset, opcode, body, _ in _iter_top(f, summary_start, footer_offset, True, ScanStats()):
        try:
            if opcode in (OP_SCHEMA, OP_CHANNEL):
                rec = _parse(opcode, body)
                if isinstance(rec, SchemaRec):
                    out.schemas[rec.id] = rec
                elif isinstance(rec, ChannelRec):
                    out.channels[rec.id] = rec
            elif opcode == OP_STATISTICS:
                c = _Cursor(body, 42)  # message, schema ... chunk counts, start and end times
                size = c.u32()
                counts = _Cursor(body, c.pos, c.pos + size)
                c.take(size)
                while counts.pos < counts.end:
                    cid = counts.u16()
                    out.message_counts[cid] = counts.u64()
        except Corrupt as exc:
            raise Corrupt(f"summary: {exc.problem}", offset) from None
    return out


class FileTopics:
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
            self.message_counts = summary.message_counts if summary else {}
            # A summary may leave out the channels (they are optional there).
            if summary is None or not summary.channels:
                schemas: dict[int, SchemaRec] = {}
                channels: dict[int, ChannelRec] = {}
                for rec in scan(f, stop=footer[1]):
                    if isinstance(rec, SchemaRec):
                        schemas[rec.id] = rec
                    elif isinstance(rec, ChannelRec):
                        channels[rec.id] = rec
            else:
                schemas, channels = summary.schemas, summary.channels
        except Corrupt as exc:
            raise FormatError(path, exc.problem) from None
        self.schemas, self.channels = schemas, channels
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
        if layout in LAYOUT_TIME_HISTORY_READ and schema is not None:
            return "time_history"
        if layout == LAYOUT_ARRAYS and schema is not None:
            return "arrays"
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
        if layout not in LAYOUT_TIME_HISTORY_READ:
            raise FormatError(
                self.path,
                f"topic {ch.topic!r} has layout {layout!r}; this rigctl reads "
                f"{' and '.join(map(repr, LAYOUT_TIME_HISTORY_READ))}",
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
