"""The supervisor's check of a whole block of cycles at once, for the
virtual-time loop: exactly the per-cycle checks of
:meth:`rigctl.runtime.safety.Supervisor.check` on the same float
operations, vectorised, so a block that passes leaves the supervisor's state
as the cycle-by-cycle calls would, and a block that might trip is replayed
cycle by cycle.

:class:`BlockCheck` is a base of :class:`~rigctl.runtime.safety.Supervisor`:
it reads and advances the limits and the per-cycle state the supervisor
sets up (declared below); :func:`running_extreme` is its sliding-window
minimum and maximum of the recent setpoints.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rigctl.runtime.motion import MotionFilter
from rigctl.runtime.trips import FAULT_MASK, HELD_BIT

__all__ = ["BlockCheck", "running_extreme"]


class BlockCheck:
    """:meth:`check_block`, the block form of the supervisor's per-cycle check."""

    # Limits (set once by Supervisor.__init__) ...
    _range_lo: np.ndarray
    _range_hi: np.ndarray
    _stuck_limit: int
    _pos_idx: np.ndarray
    _home: np.ndarray
    _stroke: np.ndarray
    _force_idx: np.ndarray
    _force_limit: np.ndarray
    _velocity_list: tuple[float, ...]
    _accel_list: tuple[float, ...]
    _tracking_m: float
    motion_filter: MotionFilter
    # ... and the per-cycle state (Supervisor.arm and check).
    _abort: tuple[str, str, dict[str, Any] | None] | None
    expect_active: bool
    _last_timestamp: float
    _last_fresh_s: float
    _prev_values: list[float]
    _sp_prev: list[float]
    _repeats: list[int]
    _est_x: list[float]
    _est_v: list[float]
    _est_a: list[float]
    _sp_cols: list[list[float]]
    _sp_head: int

    def check_block(
        self,
        values: np.ndarray,
        timestamps: np.ndarray,
        statuses: np.ndarray,
        setpoints: np.ndarray,
        now_s: float,
    ) -> bool:
        """Whether ``m`` consecutive cycles all pass :meth:`check` (virtual time).

        True: no cycle of the block would trip (nor an abort be pending), and
        the per-cycle state is now exactly what ``m`` calls of :meth:`check`
        would have left. False: the state is untouched and the caller must
        replay the block cycle by cycle with :meth:`check`, which then finds
        the trip at its cycle (the drive loop rewinds the simulated rig for
        that). False may also mean only "not certainly clear" (a frame
        without a new timestamp): the replay decides.

        Every test below is the per-cycle one on the same float operations,
        so the answer is exact; it allocates temporaries, so it is for the
        virtual-time loop, not the real-time one.

        Parameters
        ----------
        values : numpy.ndarray, shape (m, n_channels)
        timestamps : numpy.ndarray, shape (m,)
            Driver timestamps (s).
        statuses : numpy.ndarray of int, shape (m,)
        setpoints : numpy.ndarray, shape (m, n_actuators)
            Setpoints sent (m).
        now_s : float
            The loop clock's time at the last cycle of the block (s).
        """
        m = values.shape[0]
        if self._abort is not None or m == 0:
            return False
        st = int(np.bitwise_or.reduce(statuses))
        if st & FAULT_MASK or (st & HELD_BIT and self.expect_active):
            return False
        # Heartbeat: a block whose every frame is new cannot trip it, and the
        # last frame is then the fresh one. Anything else: let check() judge.
        if timestamps[0] == self._last_timestamp or not (timestamps[1:] != timestamps[:-1]).all():
            return False
        # NaN fails both comparisons, so this is the NaN and the range check.
        if not ((values >= self._range_lo) & (values <= self._range_hi)).all():
            return False
        # Stuck: the repeat count of check(), cycle by cycle, in closed form:
        # zero on a changed reading, +1 on a repeat while moving, held at rest.
        prev_values = np.vstack((self._prev_values, values[:-1]))
        same = values == prev_values
        prev_sp = np.vstack((self._sp_prev, setpoints[:-1]))
        moving = np.abs(setpoints - prev_sp).max(axis=1) > 1e-12
        counts = np.zeros((m + 1, values.shape[1]), dtype=np.int64)
        np.cumsum(same & moving[:, None], axis=0, out=counts[1:])
        last_change = np.maximum.accumulate(np.where(same, -1, np.arange(m)[:, None]), axis=0)
        repeats = (
            counts[1:]
            - np.take_along_axis(counts, last_change + 1, axis=0)
            + np.where(last_change < 0, self._repeats, 0)
        )
        if repeats.max() >= self._stuck_limit:
            return False
        pos = values[:, self._pos_idx]
        if (np.abs(pos - self._home) > self._stroke).any():
            return False
        # Velocity and acceleration: the estimator's recursion, in Python floats
        # like check() (a numpy filter would round differently).
        motion = []
        run = self.motion_filter.run
        for j, col in enumerate(pos.T.tolist()):
            state = run(
                col,
                (self._est_x[j], self._est_v[j], self._est_a[j]),
                self._velocity_list[j],
                self._accel_list[j],
            )
            if state is None:
                return False
            motion.append(state)
        if (np.abs(values[:, self._force_idx]) > self._force_limit).any():
            return False
        # Tracking: each cycle's window is its setpoint and the lag_n - 1 before.
        hist = np.array(self._sp_cols).T  # (lag_n, n_actuators), ring order
        lag_n, head = hist.shape[0], self._sp_head
        recent = np.vstack((hist[head:], hist[:head]))[1:]  # oldest first, oldest dropped
        joined = np.vstack((recent, setpoints))
        lo = running_extreme(joined, lag_n, np.minimum)
        hi = running_extreme(joined, lag_n, np.maximum)
        outside = np.maximum(lo - pos, pos - hi)
        if (outside > self._tracking_m).any():
            return False
        # Clear: leave the state as m calls of check() would.
        keep = min(m, lag_n)
        hist[(head + np.arange(m - keep, m)) % lag_n] = setpoints[m - keep :]
        self._sp_cols = hist.T.tolist()
        self._sp_head = (head + m) % lag_n
        self._sp_prev = setpoints[-1].tolist()
        self._prev_values = values[-1].tolist()
        self._repeats = repeats[-1].tolist()
        self._est_x = [s[0] for s in motion]
        self._est_v = [s[1] for s in motion]
        self._est_a = [s[2] for s in motion]
        self._last_timestamp = float(timestamps[-1])
        self._last_fresh_s = now_s
        return True


def running_extreme(x: np.ndarray, width: int, op: np.ufunc) -> np.ndarray:
    """``op`` (np.minimum or np.maximum) over every window of ``width``
    consecutive rows of ``x`` (n, k): row ``i`` of the result is over rows
    ``i .. i + width - 1``. Exact, and O(n) (van Herk / Gil-Werman: the
    rows in blocks of ``width``, a window is a block suffix joined to the
    next block's prefix), where a strided window view reduces ``n * width``
    values slowly."""
    n, k = x.shape
    m = n - width + 1
    nb = -(-n // width)
    padded = np.empty((nb * width, k))
    padded[:n] = x
    padded[n:] = x[-1]  # never inside a window: they end by row n - 1
    blocks = padded.reshape(nb, width, k)
    prefix = op.accumulate(blocks, axis=1).reshape(nb * width, k)
    suffix = op.accumulate(blocks[:, ::-1], axis=1)[:, ::-1].reshape(nb * width, k)
    return op(suffix[:m], prefix[width - 1 : width - 1 + m])
