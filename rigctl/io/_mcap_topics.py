"""The topics of an open :class:`rigctl.io.mcap.McapWriter`: a time-history
topic places blocks on its sample grid and merges short ones into messages
(:class:`TimeHistoryTopic`); record and array topics only count their
messages (:class:`PlainTopic`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rigctl.errors import SignalError
from rigctl.io._mcap_schema import BlockCodec
from rigctl.signals import Channel

__all__ = ["PlainTopic", "TimeHistoryTopic"]

# How far a block start may be off the sample grid (in samples) before it is
# refused: float round-off of k / rate is many orders below this.
_GRID_TOLERANCE = 0.01

#: What a topic hands its finished messages to: ``emit(topic, start_time_s,
#: head, samples)``, the message being ``head`` followed by the bytes ``samples``.
Emit = Callable[["TimeHistoryTopic", float, bytes, Any], None]


@dataclass
class PlainTopic:
    """A record or array topic of an open writer."""

    kind: str  # "records" or "arrays"
    channel_id: int
    sequence: int = 0


@dataclass
class TimeHistoryTopic:
    """A time-history topic of an open :class:`McapWriter` (returned by
    :meth:`McapWriter.add_time_history_topic`).

    Blocks shorter than ``max_rows`` samples are copied into a buffer that the
    codec encodes without another copy, and leave as one message when it is
    full, when a block does not follow on, or when the writer hands over
    (:meth:`drain`).
    """

    topic: str
    channel_id: int
    sample_rate: float
    channels: tuple[Channel, ...]
    codec: BlockCodec
    #: Samples per message when short blocks are merged (None: no merging).
    max_rows: int | None = None
    t0: float | None = None
    next_sample: int = 0
    blocks: int = 0
    messages: int = 0
    samples: int = 0
    pend_n: int = 0
    pend_t: float = 0.0
    pend_first: int = 0

    def __post_init__(self) -> None:
        self.n_channels = len(self.channels)
        self._rows: np.ndarray | None = None
        self._bytes: memoryview | None = None
        self._row_bytes = 8 * self.n_channels
        if self.max_rows is not None:
            self._rows = np.empty((self.max_rows, self.n_channels), "<f8")
            self._bytes = self._rows.data.cast("B")

    def place(self, t: float, n: int) -> int:
        """The index of the first sample of a block of ``n`` samples starting
        at ``t`` (s); the first block fixes the record's start.

        Raises
        ------
        SignalError
            For a start off the sample grid or before the previous block's end.
        """
        if self.t0 is None:
            self.t0, first = t, 0
        else:
            pos = (t - self.t0) * self.sample_rate
            first = round(pos)
            if abs(pos - first) > _GRID_TOLERANCE:
                raise SignalError(
                    f"topic {self.topic!r}: block start {t!r} s is not on the sample grid of a "
                    f"record starting at {self.t0!r} s at {self.sample_rate:g} Hz"
                )
            if first < self.next_sample:
                raise SignalError(
                    f"topic {self.topic!r}: block at {t!r} s overlaps the previous block, which "
                    f"ends at {self.t0 + self.next_sample / self.sample_rate!r} s"
                )
        self.blocks += 1
        self.samples += n
        self.next_sample = first + n
        return first

    def add(self, t: float, first: int, x: np.ndarray, emit: Emit) -> None:
        """Take a placed block ``x``, float64 of shape (n, n_channels); the
        messages it completes go to ``emit``. Called once per block."""
        n = len(x)
        waiting = self.pend_n
        rows = self.max_rows
        if waiting and (first != self.pend_first + waiting or rows is None or waiting + n > rows):
            self.drain(emit)
            waiting = 0
        if rows is None or (n >= rows and not waiting):
            values = x if x.flags.c_contiguous else np.ascontiguousarray(x)
            emit(self, t, self.codec.head(t, first, n), values.data.cast("B"))
            return
        if not waiting:
            self.pend_t, self.pend_first = t, first
        assert self._rows is not None and self._bytes is not None
        if x.flags.c_contiguous:  # a byte copy costs a third of numpy's for small blocks
            width = self._row_bytes
            self._bytes[waiting * width : (waiting + n) * width] = x.data.cast("B")
        else:
            self._rows[waiting : waiting + n] = x
        self.pend_n = waiting + n
        if self.pend_n == rows:
            self.drain(emit)

    def drain(self, emit: Emit) -> None:
        """Send the merged short blocks waiting, if any, as one message."""
        n = self.pend_n
        if n:
            assert self._bytes is not None
            values = self._bytes if n == self.max_rows else self._bytes[: n * self._row_bytes]
            emit(self, self.pend_t, self.codec.head(self.pend_t, self.pend_first, n), values)
            self.pend_n = 0
