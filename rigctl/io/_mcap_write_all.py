"""Writing a whole rigctl MCAP file from memory: :func:`write_mcap`.

Targets, drives, FRFs and the files of an iteration session are computed in
memory and written at once (their callers write to a temporary name and
rename, so a crash never leaves half a file under the final name); this goes
through :class:`rigctl.io._mcap_writer.McapWriter` without the hand-over
period, so chunks are closed by size only.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

from rigctl.errors import InputError
from rigctl.io._mcap_writer import DEFAULT_BLOCK_PERIOD_S, McapWriter
from rigctl.signals import TimeHistory

__all__ = ["write_mcap"]


def write_mcap(
    path: str | Path,
    histories: Mapping[str, TimeHistory],
    records: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
    metadata: Mapping[str, Any] | None = None,
    *,
    arrays: Mapping[str, Mapping[str, Any]] | None = None,
    block_samples: int | None = None,
    compression: str = "none",
) -> None:
    """Write time histories, records and arrays held in memory to one MCAP file.

    Parameters
    ----------
    path : str or Path
        File to create.
    histories : mapping of topic to TimeHistory
        e.g. ``{"/target": target, "/drive": drive}``.
    records : mapping of topic to list of dict, optional
        e.g. ``{"/events": [...], "/metadata": [{...}]}``.
    metadata : mapping, optional
        File-level metadata (see :class:`McapWriter`).
    arrays : mapping of topic to (mapping of name to array), optional
        Named float64 arrays (see :meth:`McapWriter.write_array`), e.g.
        ``{"/frf/arrays": {"freq_hz": f, "H": h}}``.
    block_samples : int, optional
        Samples per message; default 0.1 s worth.
    compression : {"none", "zstd", "lz4"}
        Chunk compression.

    Notes
    -----
    Arrays come first (they have no time); then the blocks of all topics and
    the records in time order, so the chunks of the file follow the time
    axis as viewers expect.
    """
    for topic, th in histories.items():
        if not isinstance(th, TimeHistory):
            raise InputError(f"histories[{topic!r}] must be a TimeHistory, got {type(th)}")
    if block_samples is not None and (not isinstance(block_samples, int) or block_samples < 1):
        raise InputError(f"block_samples must be a positive integer, got {block_samples!r}")
    with McapWriter(path, metadata, None, compression=compression, block_period_s=None) as w:
        for topic, named in (arrays or {}).items():
            w.add_array_topic(topic)
            for name, values in named.items():
                w.write_array(topic, name, values, 0.0)
        # (time, order, action) so that equal times keep declaration order.
        plan: list[tuple[float, int, Callable[[], None]]] = []
        for topic, th in histories.items():
            h = w.add_time_history_topic(topic, th.sample_rate, th.channels, th.metadata)
            step = block_samples or max(1, round(DEFAULT_BLOCK_PERIOD_S * th.sample_rate))
            for i in range(0, th.n_samples, step):
                t = th.start_time + i / th.sample_rate if i else th.start_time
                block = th.samples[i : i + step]
                plan.append((t, len(plan), partial(w.write_block, h, t, block)))
        for topic, recs in (records or {}).items():
            w.add_record_topic(topic)
            for rec in recs:
                when = rec.get("time_s") if isinstance(rec, Mapping) else None
                key = when if isinstance(when, int | float) and math.isfinite(when) else 0.0
                plan.append((float(key), len(plan), partial(w.write_record, topic, rec, key)))
        plan.sort(key=lambda p: (p[0], p[1]))
        for _, _, act in plan:
            act()
