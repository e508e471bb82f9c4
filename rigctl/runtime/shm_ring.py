"""A single-producer, single-consumer ring of sample blocks and short
messages in shared memory, between the real-time process and its parent.

Layout of the segment (all fields 8-byte words)::

    header  int64[32]: magic, version, slots, rows, n_channels, n_actuators,
                       payload bytes per slot, ... ; the producer's count of
                       published slots (word 8) and of dropped blocks (word 9)
                       and the consumer's count of taken slots (word 16, on a
                       cache line of its own)
    slot i  int64[8] meta: kind, seq, n, status, phase, message length,
                           start time (float64 bits), spare
            payload: float64[rows, n_channels] values then
                     float64[rows, n_actuators] setpoints, or the bytes of a
                     message (at least :data:`MIN_MESSAGE_BYTES`)

Why lock-free: the producer is the real-time loop, which must never wait for
the consumer (a process at normal priority that may be descheduled for
hundreds of ms). Each side writes only its own counter. The producer fills
slot ``w % slots`` and then publishes it by storing ``w + 1``; it never
touches a slot the consumer has not released (``w - read < slots``), and
when the ring is full it drops the block and counts the drop instead of
waiting. The consumer copies slot ``r % slots`` out and then releases it by
storing ``r + 1``. Both counters only grow (64 bits: no wrap in practice).

Memory ordering: a counter is stored after the slot it publishes, by the
same thread, through numpy (separate C calls the compiler cannot reorder).
x86-64 keeps stores in program order as seen by the other CPUs (TSO), which
is what makes the publication safe; on a weakly ordered CPU (ARM) a store
barrier would be needed between the slot and the counter, which Python does
not expose. rigctl's real-time process therefore supports x86-64 rigs only
for now (the ring itself works anywhere the ordering holds).
"""

from __future__ import annotations

import contextlib
import sys
from multiprocessing import resource_tracker, shared_memory
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rigctl.runtime.blocks import SampleBlock

__all__ = ["BLOCK", "FINISH", "MESSAGE", "MIN_MESSAGE_BYTES", "PHASES", "ShmRing", "attach_segment"]

MAGIC = 0x5249_4743_5452_4C31  # "RIGCTRL1"
VERSION = 1
#: Slot kinds.
BLOCK, MESSAGE, FINISH = 1, 2, 3
#: The loop's phases, by the code a slot stores.
PHASES = ("ramp_in", "drive", "ramp_out", "trip_ramp")
_PHASE_CODE = {p: i for i, p in enumerate(PHASES)}
#: Room for one message in a slot (bytes): an event dict as JSON.
MIN_MESSAGE_BYTES = 4096
_HEADER_WORDS = 32
_META_WORDS = 8
# header words
_SLOTS, _ROWS, _NCH, _NACT, _PAYLOAD = 2, 3, 4, 5, 6
_WRITE, _DROPPED, _READ = 8, 9, 16


@contextlib.contextmanager
def _untracked():
    """Attach without registering with the resource tracker (Python < 3.13
    has no ``track=False``): the segment belongs to the creator, and a tracker
    of the attaching process would unlink it when that process exits."""
    register = resource_tracker.register
    resource_tracker.register = lambda name, rtype: None
    try:
        yield
    finally:
        resource_tracker.register = register


def attach_segment(name: str) -> shared_memory.SharedMemory:
    """The shared-memory segment another process created, attached without
    taking ownership: this process's resource tracker must not unlink it."""
    if sys.version_info >= (3, 13):
        return shared_memory.SharedMemory(name=name, track=False)
    with _untracked():
        return shared_memory.SharedMemory(name=name)


class ShmRing:
    """One direction of traffic: sample blocks and messages (bytes).

    Make it with :meth:`create` on one side (the owner, who unlinks it) and
    :meth:`attach` by name on the other. One process produces
    (:meth:`push_block`, :meth:`push_message`, :meth:`push_finish`), the other
    consumes (:meth:`pop`); neither ever waits for the other.

    Parameters
    ----------
    shm : multiprocessing.shared_memory.SharedMemory
    owner : bool
        True on the creating side: :meth:`close` also unlinks the segment.
    """

    def __init__(self, shm: shared_memory.SharedMemory, owner: bool) -> None:
        self.shm = shm
        self.owner = owner
        self._hdr = np.ndarray((_HEADER_WORDS,), np.int64, shm.buf, 0)
        hdr = self._hdr
        if int(hdr[0]) != MAGIC or int(hdr[1]) != VERSION:
            raise ValueError(f"shared memory {shm.name!r} is not a rigctl ring (version {VERSION})")
        self.slots = int(hdr[_SLOTS])
        self.rows, self.n_channels, self.n_actuators = (
            int(hdr[_ROWS]),
            int(hdr[_NCH]),
            int(hdr[_NACT]),
        )
        self.payload_bytes = int(hdr[_PAYLOAD])
        slot_bytes = 8 * _META_WORDS + self.payload_bytes
        base = 8 * _HEADER_WORDS
        # Views of every slot made once: the real-time side allocates only the
        # small slice objects of a copy.
        self._meta, self._start, self._values, self._setpoints, self._bytes = [], [], [], [], []
        for i in range(self.slots):
            off = base + i * slot_bytes
            self._meta.append(np.ndarray((_META_WORDS,), np.int64, shm.buf, off))
            self._start.append(np.ndarray((1,), np.float64, shm.buf, off + 8 * 6))
            data = off + 8 * _META_WORDS
            self._values.append(np.ndarray((self.rows, self.n_channels), np.float64, shm.buf, data))
            self._setpoints.append(
                np.ndarray(
                    (self.rows, self.n_actuators),
                    np.float64,
                    shm.buf,
                    data + 8 * self.rows * self.n_channels,
                )
            )
            self._bytes.append(np.ndarray((self.payload_bytes,), np.uint8, shm.buf, data))
        self._w = int(hdr[_WRITE])  # the producer's own count
        self._r = int(hdr[_READ])  # the consumer's own count

    # -- making and closing ---------------------------------------------------------

    @classmethod
    def create(
        cls,
        slots: int,
        rows: int,
        n_channels: int,
        n_actuators: int,
        *,
        message_bytes: int = MIN_MESSAGE_BYTES,
    ) -> ShmRing:
        """A new segment with ``slots`` slots of ``rows`` x channels blocks.

        Raises
        ------
        ValueError
            Fewer than 2 slots or a negative size.
        """
        if slots < 2:
            raise ValueError(f"a ring needs at least 2 slots, got {slots}")
        if rows < 0 or n_channels < 0 or n_actuators < 0:
            raise ValueError("ring block shape must be non-negative")
        payload = max(8 * rows * (n_channels + n_actuators), int(message_bytes))
        payload = -(-payload // 64) * 64  # whole cache lines
        size = 8 * _HEADER_WORDS + slots * (8 * _META_WORDS + payload)
        shm = shared_memory.SharedMemory(create=True, size=size)
        hdr = np.ndarray((_HEADER_WORDS,), np.int64, shm.buf, 0)
        hdr[:] = 0
        hdr[_SLOTS], hdr[_ROWS], hdr[_NCH], hdr[_NACT], hdr[_PAYLOAD] = (
            slots,
            rows,
            n_channels,
            n_actuators,
            payload,
        )
        hdr[1] = VERSION
        hdr[0] = MAGIC
        del hdr
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> ShmRing:
        """The ring another process created, by its shared-memory name."""
        return cls(attach_segment(name), owner=False)

    @property
    def name(self) -> str:
        return self.shm.name

    def close(self) -> None:
        """Drop the views, close the mapping; the owner also unlinks it."""
        self._hdr = None  # type: ignore[assignment]
        self._meta = self._start = self._values = self._setpoints = self._bytes = []
        with contextlib.suppress(BufferError):
            self.shm.close()
        if self.owner:
            with contextlib.suppress(FileNotFoundError):
                self.shm.unlink()

    # -- both sides -----------------------------------------------------------------

    @property
    def dropped(self) -> int:
        """Blocks the producer dropped because the ring was full."""
        return int(self._hdr[_DROPPED])

    @property
    def published(self) -> int:
        """Slots the producer has published so far."""
        return int(self._hdr[_WRITE])

    def pending(self) -> int:
        """Slots published and not yet taken by the consumer."""
        return int(self._hdr[_WRITE]) - int(self._hdr[_READ])

    # -- producer -------------------------------------------------------------------

    def _free_slot(self) -> int:
        """Index of the next slot to fill, or -1 when the ring is full."""
        w = self._w
        if w - int(self._hdr[_READ]) >= self.slots:
            return -1
        return w % self.slots

    def _publish(self) -> None:
        self._w += 1
        self._hdr[_WRITE] = self._w  # after the slot: see "Memory ordering"

    def push_block(self, block: SampleBlock) -> bool:
        """Copy ``block`` into the next slot; never waits.

        Returns
        -------
        bool
            False when the ring was full: the block is dropped and counted.
        """
        s = self._free_slot()
        if s < 0:
            self._hdr[_DROPPED] += 1
            return False
        n = block.n
        self._values[s][:n] = block._values[:n]
        self._setpoints[s][:n] = block._setpoints[:n]
        meta = self._meta[s]
        meta[0] = BLOCK
        meta[1] = block.seq
        meta[2] = n
        meta[3] = int(block.status)
        meta[4] = _PHASE_CODE[block.phase]
        self._start[s][0] = block.start_time
        self._publish()
        return True

    def push_message(self, data: bytes, kind: int = MESSAGE) -> bool:
        """Copy ``data`` (at most :attr:`payload_bytes`) into the next slot.

        Returns
        -------
        bool
            False when the ring was full (nothing is counted: the caller
            keeps the message and tries again).

        Raises
        ------
        ValueError
            ``data`` does not fit in a slot.
        """
        n = len(data)
        if n > self.payload_bytes:
            raise ValueError(f"message of {n} bytes does not fit a {self.payload_bytes}-byte slot")
        s = self._free_slot()
        if s < 0:
            return False
        self._bytes[s][:n] = np.frombuffer(data, np.uint8)
        meta = self._meta[s]
        meta[0] = kind
        meta[5] = n
        self._publish()
        return True

    def push_finish(self) -> bool:
        """Mark the end of a run (after its last block); False when full."""
        return self.push_message(b"", FINISH)

    # -- consumer -------------------------------------------------------------------

    def pop(self, block: SampleBlock) -> tuple[int, bytes | None]:
        """Take the oldest slot, if any.

        Parameters
        ----------
        block : SampleBlock
            Receives a block slot (its arrays must hold :attr:`rows` rows).

        Returns
        -------
        kind : int
            0 when the ring is empty, else :data:`BLOCK` (``block`` filled),
            :data:`MESSAGE` or :data:`FINISH`.
        data : bytes or None
            A message's bytes.
        """
        r = self._r
        if r >= int(self._hdr[_WRITE]):
            return 0, None
        s = r % self.slots
        meta = self._meta[s]
        kind = int(meta[0])
        data = None
        if kind == BLOCK:
            n = int(meta[2])
            np.copyto(block._values[:n], self._values[s][:n])
            np.copyto(block._setpoints[:n], self._setpoints[s][:n])
            block.n = n
            block.seq = int(meta[1])
            block.status = int(meta[3])
            block.phase = PHASES[int(meta[4])]
            block.start_time = float(self._start[s][0])
        else:
            data = self._bytes[s][: int(meta[5])].tobytes()
        self._r = r + 1
        self._hdr[_READ] = self._r  # releases the slot to the producer
        return kind, data
