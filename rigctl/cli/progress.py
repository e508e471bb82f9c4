"""The terminal's progress view of a run: one line, redrawn, with the
time played and left and the live RMS of the LVDT and load channels."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from rigctl.runtime.loop import BlockConsumer, RunInfo

if TYPE_CHECKING:
    from rigctl.runtime.loop import SampleBlock


__all__ = ["ProgressDisplay"]


class ProgressDisplay(BlockConsumer):
    """One status line for long runs: time played, time left and the live RMS
    (last second) of the LVDT and load channels, rewritten in place.

    Parameters
    ----------
    stream : file
        Where to write (a terminal).
    interval_s : float
        Wall time between updates (s).
    """

    name = "progress"

    def __init__(self, stream: TextIO | None = None, interval_s: float = 0.5) -> None:
        # In virtual time the loop hands over blocks in bursts (speculative
        # blocks of up to 0.5 s): room for 5 s of 20 ms blocks keeps a short
        # run's display complete; a longer burst drops blocks (counted) and the
        # RMS is then over the last second of what arrived.
        super().__init__(capacity=256)
        self.stream = stream or sys.stdout
        self.interval_s = float(interval_s)
        self._last = 0.0
        self.lines = 0

    def on_start(self, info: RunInfo) -> None:
        self._fs = info.sample_rate
        self._drive_start = float(info.metadata.get("drive_start_s", 0.0))
        self._duration = float(info.metadata.get("drive_duration_s", 0.0))
        self._main = [i for i, c in enumerate(info.channels) if c.kind in ("lvdt", "load")]
        self._labels = [(info.channels[i].name, info.channels[i].unit) for i in self._main]
        n = max(1, round(self._fs))
        self._sq = np.zeros((n, len(self._main)))  # ring of squares over the last second
        self._head = 0
        self._filled = 0
        self._phase = ""
        self._played = 0.0

    def handle_block(self, block: SampleBlock) -> None:
        sq = block.values[:, self._main] ** 2
        m = self._sq.shape[0]
        # the mean over the ring does not depend on its order: write the
        # block's squares at the head, wrapping, without a per-row loop
        if sq.shape[0] >= m:
            self._sq[:] = sq[-m:]
            self._head = 0
        else:
            idx = (self._head + np.arange(sq.shape[0])) % m
            self._sq[idx] = sq
            self._head = (self._head + sq.shape[0]) % m
        self._filled = min(m, self._filled + block.n)
        self._phase = block.phase
        end = block.start_time + block.n / self._fs
        self._played = min(max(0.0, end - self._drive_start), self._duration)
        now = time.monotonic()
        if now - self._last >= self.interval_s:
            self._last = now
            self._show()

    def _show(self, final: bool = False) -> None:
        rms = np.sqrt(self._sq[: self._filled].mean(axis=0)) if self._filled else []
        parts = [
            f"{name} {v:.3g} {unit}" for (name, unit), v in zip(self._labels, rms, strict=False)
        ]
        left = max(0.0, self._duration - self._played)
        line = (
            f"\r{self._phase:<9} {self._played:7.1f} s played, {left:7.1f} s left | rms "
            + ", ".join(parts)
        )
        self.stream.write(line + ("\n" if final else ""))
        self.stream.flush()
        self.lines += 1

    def on_finish(self, summary: dict[str, Any]) -> None:
        if self._filled:
            self._show(final=True)
