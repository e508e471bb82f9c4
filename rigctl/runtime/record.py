"""Streaming MCAP recording of a run: a :class:`~rigctl.runtime.loop.BlockConsumer`
that writes every measured channel and the setpoints to ``"/samples"``, the
loop's events (trips, aborts, phase changes) to ``"/events"`` and the run
summary to ``"/summary"``, through :class:`rigctl.io.mcap.McapWriter`.

The writer closes a chunk at least every ``recording.chunk_period_s``
(<= 1 s) of data time or of wall time (the idle worker polls it), so a
process killed with SIGKILL loses at most the open chunk and
``rigctl recover`` restores the rest. The loop is never held up by the disk:
a slow disk fills the consumer's queue and blocks are dropped (counted in the
summary), leaving a gap on the ``/samples`` sample grid rather than a shifted
record.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rigctl.runtime.loop import BlockConsumer, RunInfo, SampleBlock

if TYPE_CHECKING:
    from rigctl.io.mcap import McapWriter

__all__ = ["EVENTS_TOPIC", "SAMPLES_TOPIC", "SUMMARY_TOPIC", "McapRecorder"]

SAMPLES_TOPIC = "/samples"
EVENTS_TOPIC = "/events"
SUMMARY_TOPIC = "/summary"


class McapRecorder(BlockConsumer):
    """Record a run to an MCAP file.

    Parameters
    ----------
    path : str or Path
        The file to create (overwritten).
    chunk_period_s : float
        Longest time (s) between chunk flushes, 0 < period <= 1.
    capacity : int
        Blocks the loop may queue before blocks are dropped.
    metadata : dict, optional
        File-level metadata (the drive's source, the command line...), merged
        with the run's (rig name, sample rate, drive start time).
    """

    name = "recorder"

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_period_s: float = 0.5,
        capacity: int = 256,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(capacity=capacity)
        self.path = Path(path)
        self.chunk_period_s = float(chunk_period_s)
        self.metadata = dict(metadata or {})
        self.samples_written = 0
        self.events_written = 0
        self._writer: McapWriter | None = None
        self._rows: np.ndarray | None = None
        self._n_channels = 0

    def on_start(self, info: RunInfo) -> None:
        from rigctl.io.mcap import McapWriter

        meta = {
            "rig": info.rig_name,
            "sample_rate_hz": info.sample_rate,
            **info.metadata,
            **self.metadata,
        }
        self._writer = McapWriter(self.path, meta, chunk_period_s=self.chunk_period_s)
        channels = (*info.channels, *info.setpoint_channels)
        self._writer.add_time_history_topic(SAMPLES_TOPIC, info.sample_rate, channels, meta)
        self._writer.add_record_topic(EVENTS_TOPIC)
        self._n_channels = len(info.channels)
        # One reused buffer for [values | setpoints]: the worker does not allocate per block.
        self._rows = np.zeros((info.block_rows, len(channels)))
        self.samples_written = self.events_written = 0

    def handle_block(self, block: SampleBlock) -> None:
        assert self._writer is not None and self._rows is not None
        n, m = block.n, self._n_channels
        rows = self._rows[:n]
        rows[:, :m] = block.values
        rows[:, m:] = block.setpoints
        self._writer.write_block(SAMPLES_TOPIC, block.start_time, rows)
        self.samples_written += n

    def handle_event(self, event: dict[str, Any]) -> None:
        assert self._writer is not None
        self._writer.write_record(EVENTS_TOPIC, event, log_time_s=event.get("time_s"))
        self.events_written += 1

    def on_idle(self) -> None:
        if self._writer is not None:
            self._writer.poll()

    def on_finish(self, summary: dict[str, Any]) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        try:
            if self.error is None:
                record = {
                    **summary,
                    "recorded_samples": self.samples_written,
                    "recorder_dropped_blocks": self.dropped,
                }
                writer.write_record(SUMMARY_TOPIC, record)
        finally:
            writer.close()
