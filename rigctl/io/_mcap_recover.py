"""Recovery of broken MCAP files: :func:`recover` (``rigctl recover``).

A writer killed mid-recording leaves a header, complete chunks, maybe a
partial chunk, and no summary or footer. :func:`recover` walks the data
section with the bounds-checked scanner of :mod:`rigctl.io._mcap_scan`, drops
what is cut off or fails its CRC, and writes everything else to a new,
valid file through the ``mcap`` package's writer.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rigctl.errors import FormatError, InputError
from rigctl.io._mcap_scan import (
    ChannelRec,
    Corrupt,
    MessageRec,
    MetadataRec,
    ScanStats,
    SchemaRec,
    check_magic,
    scan,
)

__all__ = ["RecoveryResult", "recover"]


@dataclass
class RecoveryResult:
    """Counts from :func:`recover`.

    Attributes
    ----------
    messages : int
        Messages written to the repaired file.
    chunks, bad_chunks : int
        Complete chunks read; chunks dropped because they were damaged.
    topics : dict of str to int
        Messages per topic.
    complete : bool
        The source had a complete data section (it only needed a summary).
    problems : list of str
        What was wrong (a truncation, a CRC mismatch...).
    """

    source: str
    destination: str
    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    metadata_records: int = 0
    skipped_messages: int = 0
    topics: dict[str, int] = field(default_factory=dict)
    complete: bool = False
    problems: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def recover(src: str | Path, dst: str | Path) -> RecoveryResult:
    """Rebuild a valid MCAP file from a broken one (no summary or footer,
    truncated mid-chunk, damaged chunks).

    Every complete, undamaged chunk's messages (and the schemas, channels and
    metadata records before the damage) are copied to ``dst``; a chunk cut off
    by the end of the file or failing its CRC is dropped.

    Returns
    -------
    RecoveryResult

    Raises
    ------
    FormatError
        When ``src`` is not MCAP, or not one message could be recovered (then
        ``dst`` is not left behind).
    InputError
        When ``dst`` is ``src``.
    """
    from mcap.writer import CompressionType, Writer

    src_p, dst_p = Path(src), Path(dst)
    if src_p.resolve() == dst_p.resolve():
        raise InputError(f"recover: the output {dst} must not be the broken file itself")
    result = RecoveryResult(str(src), str(dst))
    stats = ScanStats()
    try:
        f = open(src_p, "rb")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise FormatError(src, f"cannot open: {exc.strerror or exc}") from None
    with f:
        try:
            check_magic(f)
        except Corrupt as exc:
            raise FormatError(src, exc.problem) from None
        try:
            out = open(dst_p, "wb")  # noqa: SIM115 (closed below)
        except OSError as exc:
            raise FormatError(dst, f"cannot create: {exc.strerror or exc}") from None
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, tuple[int, str]] = {}
        writer = Writer(out, compression=CompressionType.NONE)
        writer.start(library="rigctl recover")
        try:
            for rec in scan(f, strict=False, stats=stats):
                if isinstance(rec, SchemaRec) and rec.id not in schema_ids:
                    schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, ChannelRec) and rec.id not in channel_ids:
                    if rec.schema_id and rec.schema_id not in schema_ids:
                        stats.problems.append(f"channel {rec.topic!r} names a missing schema")
                        continue
                    new = writer.register_channel(
                        rec.topic,
                        rec.message_encoding,
                        schema_ids.get(rec.schema_id, 0),
                        rec.metadata,
                    )
                    channel_ids[rec.id] = (new, rec.topic)
                elif isinstance(rec, MessageRec):
                    target = channel_ids.get(rec.channel_id)
                    if target is None:
                        result.skipped_messages += 1
                        continue
                    writer.add_message(
                        target[0], rec.log_time, bytes(rec.data), rec.publish_time, rec.sequence
                    )
                    result.messages += 1
                    result.topics[target[1]] = result.topics.get(target[1], 0) + 1
                elif isinstance(rec, MetadataRec):
                    writer.add_metadata(rec.name, rec.metadata)
                    result.metadata_records += 1
        except Corrupt as exc:
            stats.problems.append(exc.problem)
        try:
            writer.finish()
        finally:
            out.close()
    result.chunks, result.bad_chunks = stats.chunks, stats.bad_chunks
    result.complete = stats.reached_data_end
    result.problems = stats.problems
    if result.messages == 0:
        dst_p.unlink(missing_ok=True)
        why = "; ".join(stats.problems) or "the file holds no messages"
        raise FormatError(src, f"nothing recoverable ({why})")
    return result
